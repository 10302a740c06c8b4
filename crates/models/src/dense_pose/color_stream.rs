//! The colour stream of the networks on DenseFusion's scheme: a ResNet-18
//! PSPNet (PPM, RRBs, a bilinear decoder) to per-pixel embeddings.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{PRelu, PReluConfig};
use burn::tensor::activation::log_softmax;
use burn::tensor::{Device, Tensor};
use posekit_nn::backbones::{ResNet, ResNetConfig, ResNetDepth};
use posekit_nn::blocks::conv_norm_act::conv_same;
use posekit_nn::blocks::{ChannelDropout, Ppm, PpmConfig, ResizeMode, Rrb, RrbConfig, resize};
use posekit_nn::config::{ConfigError, ensure};
use posekit_nn::conv::{Conv2d, Conv2dConfig};

use super::released::{ReleasedPsp, ReleasedResNet, ReleasedTrunk};

/// Which colour stream [`ColorStream`] builds.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ColorStreamVariant {
    /// The paper's stream: RRBs on `layer2`, `layer3`, `layer4` and the PPM,
    /// concatenated (\[PAPER\] the RRBs and the fusion; \[VAGUE\] the fusion
    /// operator, posekit's suggestion: concatenation).
    RrbFusion,
    /// DenseFusion's stream: the PPM output alone goes to the decoder
    /// (\[DF\]; the paper's baseline).
    PlainDenseFusion,
    /// DenseFusion's released network layer for layer, so that its
    /// authors' checkpoints load (`DenseFusionPoseNet`'s
    /// [`TorchWeights`](posekit_nn::weights::TorchWeights)): its ResNet-18
    /// without batch norm, its PSP module, and upsamplings that double the
    /// size with aligned corners. `depth` and `dilation` do not apply (the
    /// backbone is that ResNet-18 at output stride 8); crops should be
    /// multiples of 8, as DenseFusion's are (others are resized at the
    /// end).
    Released,
}

/// Configuration of [`ColorStream`].
#[derive(Config, Debug)]
pub struct ColorStreamConfig {
    /// The stream's form. Default: the paper's.
    #[config(default = "ColorStreamVariant::RrbFusion")]
    pub variant: ColorStreamVariant,
    /// Backbone depth. \[PAPER\] ResNet-18.
    #[config(default = "ResNetDepth::R18")]
    pub depth: ResNetDepth,
    /// Input channels: 3 for colour; 1 for the three-stream pose network's
    /// mask stream (\[PAPER\] "a similar PSPNet … the network input
    /// consisted of a single channel").
    #[config(default = 3)]
    pub in_channels: usize,
    /// Dilation in place of the stride of `layer2`, `layer3`, `layer4`
    /// (torchvision's `replace_stride_with_dilation`). \[DF\]
    /// `[false, true, true]`: output stride 8, where `layer2`, `layer3` and
    /// `layer4` share one resolution. With less dilation (cheaper, for CPU
    /// runs) the RRB outputs are upsampled to `layer2`'s resolution before
    /// the fusion.
    #[config(default = "[false, true, true]")]
    pub dilation: [bool; 3],
    /// PPM output channels. \[DF\] 1024.
    #[config(default = 1024)]
    pub psp_channels: usize,
    /// Output channels of each RRB. \[VAGUE\]; posekit takes 256, so the
    /// four concatenated RRBs give 1024 channels, the width DenseFusion's
    /// decoder takes.
    #[config(default = 256)]
    pub rrb_channels: usize,
    /// Widths of the three upsampling stages. \[DF\] 256, 64, 64.
    #[config(default = "[256, 64, 64]")]
    pub decoder_widths: [usize; 3],
    /// Channels of the per-pixel colour embedding. \[DF\] 32.
    #[config(default = 32)]
    pub embedding_dim: usize,
    /// Channel dropout after the PPM (or the fusion). \[DF\] 0.3.
    #[config(default = 0.3)]
    pub psp_dropout: f64,
    /// Channel dropout after the first two upsampling stages. \[DF\] 0.15.
    #[config(default = 0.15)]
    pub decoder_dropout: f64,
    /// Log-softmax over the embedding channels, as DenseFusion's `final`
    /// layer does (\[DF\]; `false` leaves the 1×1 convolution's output).
    #[config(default = true)]
    pub log_softmax: bool,
}

impl ColorStreamConfig {
    /// Channels entering the decoder: 4 RRB outputs, or the PPM's.
    pub fn fused_channels(&self) -> usize {
        match self.variant {
            ColorStreamVariant::RrbFusion => 4 * self.rrb_channels,
            ColorStreamVariant::PlainDenseFusion | ColorStreamVariant::Released => {
                self.psp_channels
            }
        }
    }

    /// # Errors
    /// On a zero width or a dropout outside `[0, 1)`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.psp_channels > 0
                && self.in_channels > 0
                && self.rrb_channels > 0
                && self.embedding_dim > 0
                && self.decoder_widths.iter().all(|&w| w > 0),
            "widths",
            "widths must be positive",
        )?;
        ensure(
            (0.0..1.0).contains(&self.psp_dropout) && (0.0..1.0).contains(&self.decoder_dropout),
            "dropout",
            "dropout must be in [0, 1)",
        )?;
        ensure(
            self.variant != ColorStreamVariant::Released || self.depth == ResNetDepth::R18,
            "depth",
            "the released DenseFusion stream is a ResNet-18",
        )?;
        Ok(())
    }

    /// Builds the stream (backbone with torchvision's initialisation).
    pub fn init(&self, device: &Device) -> ColorStream {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("ColorStream"));
        let released = self.variant == ColorStreamVariant::Released;
        let backbone = ResNetConfig::new(self.depth)
            .with_replace_stride_with_dilation(self.dilation)
            .with_in_channels(self.in_channels);
        let [_, c3, c4, c5] = backbone.stage_channels();
        let rrbs = match self.variant {
            ColorStreamVariant::RrbFusion => [c3, c4, c5, self.psp_channels]
                .into_iter()
                .map(|c| RrbConfig::new(c, self.rrb_channels).init(device))
                .collect(),
            ColorStreamVariant::PlainDenseFusion | ColorStreamVariant::Released => Vec::new(),
        };
        let [w1, w2, w3] = self.decoder_widths;
        let mode = if released {
            ResizeMode::BilinearAlignCorners
        } else {
            ResizeMode::Bilinear
        };
        let up = |i: usize, o: usize| PspUpsample {
            conv: conv_same(i, o, 3, device),
            prelu: PReluConfig::new().init(device),
            mode,
        };
        let (feats, psp, released) = if released {
            let trunk = ReleasedTrunk {
                feats: ReleasedResNet::new(self.in_channels, device),
                psp: ReleasedPsp::new(c5, self.psp_channels, device),
            };
            (None, None, Some(trunk))
        } else {
            let ppm = PpmConfig::new(c5, self.psp_channels).init(device);
            (Some(backbone.init(device)), Some(ppm), None)
        };
        ColorStream {
            feats,
            psp,
            released,
            rrbs,
            drop_1: ChannelDropout::new(self.psp_dropout),
            up_1: up(self.fused_channels(), w1),
            up_2: up(w1, w2),
            up_3: up(w2, w3),
            drop_2: ChannelDropout::new(self.decoder_dropout),
            final_conv: Conv2dConfig::new([w3, self.embedding_dim], [1, 1]).init(device),
            log_softmax: self.log_softmax,
        }
    }
}

/// DenseFusion's `PSPUpsample`: resize, 3×3 convolution, PReLU.
#[derive(Module, Debug)]
pub struct PspUpsample {
    /// 3×3 convolution with bias.
    pub conv: Conv2d,
    /// Parametric ReLU (one slope, torch's default 0.25).
    pub prelu: PRelu,
    /// The resize: bilinear (posekit's streams) or with aligned corners
    /// (DenseFusion's released one).
    #[module(skip)]
    pub mode: ResizeMode,
}

impl PspUpsample {
    /// # Shapes
    /// - input `[B, C_in, h, w]`, output `[B, C_out, size[0], size[1]]`
    pub fn forward(&self, x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
        self.prelu
            .forward(self.conv.forward(resize(x, size, self.mode)))
    }
}

/// The colour stream. Built by [`ColorStreamConfig::init`].
#[derive(Module, Debug)]
pub struct ColorStream {
    /// Dilated ResNet (output stride 8 by default); `None` in the released
    /// DenseFusion stream.
    pub feats: Option<ResNet>,
    /// Pyramid pooling over `layer4`; `None` in the released stream.
    pub psp: Option<Ppm>,
    /// DenseFusion's released backbone and PSP module, in place of `feats`
    /// and `psp` (the [`ColorStreamVariant::Released`] stream).
    pub released: Option<ReleasedTrunk>,
    /// RRBs on `layer2`, `layer3`, `layer4`, PPM; empty in the plain
    /// DenseFusion variant.
    pub rrbs: Vec<Rrb>,
    /// Dropout after the PPM / fusion.
    pub drop_1: ChannelDropout,
    /// Upsampling to stride 4.
    pub up_1: PspUpsample,
    /// Upsampling to stride 2.
    pub up_2: PspUpsample,
    /// Upsampling to the input size.
    pub up_3: PspUpsample,
    /// Dropout after `up_1` and `up_2`.
    pub drop_2: ChannelDropout,
    /// 1×1 projection to the embedding (DenseFusion's `final`).
    pub final_conv: Conv2d,
    /// Log-softmax over the embedding channels.
    #[module(skip)]
    pub log_softmax: bool,
}

impl ColorStream {
    /// Per-pixel colour embeddings of a batch of crops.
    ///
    /// # Shapes
    /// - input `[B, in_channels, H, W]` (ImageNet-normalised RGB, or a
    ///   mask), `H, W ≥ 8`
    /// - output `[B, embedding_dim, H, W]`
    ///
    /// # Panics
    /// On crops smaller than 8 pixels (a caller's bug: the data pipeline
    /// sizes crops).
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        assert!(
            h >= 8 && w >= 8,
            "ColorStream: crops must be at least 8×8, got {h}×{w}"
        );
        let fused = match (&self.feats, &self.psp, &self.released) {
            (_, _, Some(trunk)) => trunk.psp.forward(trunk.feats.forward(x)),
            (Some(feats), Some(ppm), None) => {
                let f = feats.forward(x);
                let psp = ppm.forward(f.c5.clone()); // [B, psp, h/8, w/8]
                if self.rrbs.is_empty() {
                    psp
                } else {
                    let [_, _, h3, w3] = f.c3.dims();
                    let maps = [f.c3, f.c4, f.c5, psp];
                    Tensor::cat(
                        self.rrbs
                            .iter()
                            .zip(maps)
                            .map(|(rrb, m)| resize(rrb.forward(m), [h3, w3], ResizeMode::Bilinear))
                            .collect(),
                        1,
                    ) // [B, 4·rrb, h/8, w/8]
                }
            }
            _ => unreachable!("ColorStreamConfig::init builds a backbone and its pyramid"),
        };
        let [_, _, fh, fw] = fused.dims();
        let x = self.drop_1.forward(fused);
        let x = self.drop_2.forward(self.up_1.forward(x, [2 * fh, 2 * fw]));
        let x = self.drop_2.forward(self.up_2.forward(x, [4 * fh, 4 * fw]));
        // DenseFusion's released stream doubles the size three times; a
        // crop that is not a multiple of 8 is matched at the end.
        let last = match self.released {
            Some(_) => [8 * fh, 8 * fw],
            None => [h, w],
        };
        let x = resize(self.up_3.forward(x, last), [h, w], ResizeMode::Bilinear);
        let x = self.final_conv.forward(x);
        if self.log_softmax {
            log_softmax(x, 1)
        } else {
            x
        }
    }
}
