//! The network: its config, its module and `forward`.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};
use posekit_nn::ConfigError;
use posekit_nn::backbones::{Vgg, VggConfig, VggDepth};
use posekit_nn::blocks::{ConvNormAct, ConvNormActConfig, ResizeMode, resize};
use posekit_nn::ops::max_pool2d;

/// How the fused 1/32 map becomes the FC heads' input.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum FeaturePool {
    /// Adaptive average pooling to a `rows × cols` grid, flattened.
    Average,
    /// Max pooling over windows of `⌊H/rows⌋ × ⌊W/cols⌋`, then adaptive
    /// average pooling of that onto the grid: a true max per cell when the
    /// map's sides are multiples of the grid's (`[1, 1]` is global max
    /// pooling), a blend otherwise.
    Max,
}

/// The FC topology of the pose heads (the multi-task VGG paper: the paper's
/// "two FC layers have dimensions 2048" reads three ways).
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum HeadLayout {
    /// (a) Two heads, each `FC(2048) → FC(3 | 4)`.
    Separate,
    /// (b) Two heads, each `FC(2048) → FC(2048) → FC(3 | 4)`.
    SeparateDeep,
    /// (c) A shared `FC(2048) → FC(2048)` trunk, then `FC(3)` and `FC(4)`.
    SharedTrunk,
}

/// How the target object's mask enters the network.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum MaskInput {
    /// The paper's mask branch (11×11, 7×7, 3×3 convolutions to 1/32),
    /// concatenated with the image features.
    Branch,
    /// No mask branch: the normalised image is multiplied by the mask
    /// before the VGG trunk, so outside the mask it is 0 (the ImageNet mean
    /// colour). The ablation "without the mask branch": the object still
    /// has to be singled out in a frame with several.
    MaskedImage,
}

/// Configuration of [`MultiTaskVgg`].
#[derive(Config, Debug)]
pub struct MultiTaskVggConfig {
    /// Widths of the VGG16 trunk divided by this. \[PAPER\] 1 (ImageNet
    /// VGG16, loadable from torchvision's `vgg16` with
    /// [`posekit_nn::weights::TorchWeights`]); CPU configs use 4 or 8.
    #[config(default = 1)]
    pub vgg_width_divisor: usize,
    /// Batch norm after every trunk convolution. \[EXT\]: VGG16 has none
    /// (and the paper loads ImageNet weights); on for training from
    /// scratch.
    #[config(default = false)]
    pub vgg_batch_norm: bool,
    /// How the mask enters. \[PAPER\] the mask branch.
    #[config(default = "MaskInput::Branch")]
    pub mask_input: MaskInput,
    /// Output channels of the three mask convolutions. \[MISSING\]; posekit's
    ///  suggestion 64/128/256.
    #[config(default = "[64, 128, 256]")]
    pub mask_widths: [usize; 3],
    /// Strides of the 11×11, 7×7 and 3×3 mask convolutions (padding
    /// `k / 2`). \[IMPL-CHOICE\] spec: 4, 4, 2, which reach 1/32 with the
    /// three convolutions alone.
    #[config(default = "[4, 4, 2]")]
    pub mask_strides: [usize; 3],
    /// Batch norm in the mask branch, fusion and decoder convolutions.
    /// \[MISSING\] in the paper (a Keras model of the time has none); on
    /// for training from scratch.
    #[config(default = false)]
    pub batch_norm: bool,
    /// Widths of the 3×3 convolutions after the concatenation.
    /// \[IMPL-CHOICE\] spec: one or more; one of 512.
    #[config(default = "vec![512]")]
    pub fusion_widths: Vec<usize>,
    /// Pooling before the FC heads. \[VAGUE\]; spec: global average.
    #[config(default = "FeaturePool::Average")]
    pub pool: FeaturePool,
    /// Grid `[rows, cols]` of the pooling. \[VAGUE\]; spec: `[1, 1]`
    /// (global). A finer grid keeps where the object is, which the
    /// translation head needs (the image is not cropped).
    #[config(default = "[1, 1]")]
    pub pool_grid: [usize; 2],
    /// Width of the FC layers. \[PAPER\] 2048.
    #[config(default = 2048)]
    pub fc_width: usize,
    /// FC topology. \[VAGUE\]; spec: separate heads, (a).
    #[config(default = "HeadLayout::Separate")]
    pub head_layout: HeadLayout,
    /// The mask decoder (the auxiliary output). \[PAPER\] on.
    #[config(default = true)]
    pub decoder: bool,
    /// Widths of the decoder's five ×2 stages (nearest upsampling to the
    /// next VGG block's size, then a 3×3 convolution). \[MISSING\];
    /// posekit: VGG16's widths in reverse, 512, 256, 128, 64, 32.
    #[config(default = "[512, 256, 128, 64, 32]")]
    pub decoder_widths: [usize; 5],
}

impl MultiTaskVggConfig {
    /// Checks the configuration: every width, stride and grid side
    /// positive, the VGG divisor in 1..=64 and leaving every width positive.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.mask_widths.iter().all(|&w| w > 0)
            && self.fusion_widths.iter().all(|&w| w > 0)
            && self.decoder_widths.iter().all(|&w| w > 0)
            && self.fc_width > 0)
        {
            return Err(ConfigError::new("widths", "widths must be positive"));
        }
        if !self.mask_strides.iter().all(|&s| s > 0) {
            return Err(ConfigError::new(
                "mask_strides",
                "mask_strides must be positive",
            ));
        }
        if !self.pool_grid.iter().all(|&g| g > 0) {
            return Err(ConfigError::new("pool_grid", "pool_grid must be positive"));
        }
        if !(1..=64).contains(&self.vgg_width_divisor) {
            return Err(ConfigError::new(
                "vgg_width_divisor",
                format!(
                    "vgg_width_divisor {} must be in 1..=64",
                    self.vgg_width_divisor
                ),
            ));
        }
        Ok(())
    }

    fn vgg(&self) -> VggConfig {
        VggConfig::new()
            .with_depth(VggDepth::Vgg16)
            .with_width_divisor(self.vgg_width_divisor)
            .with_batch_norm(self.vgg_batch_norm)
    }

    /// Channels of the fused map the heads and the decoder read.
    pub fn fused_channels(&self) -> usize {
        match self.fusion_widths.last() {
            Some(&w) => w,
            None => self.concat_channels(),
        }
    }

    fn concat_channels(&self) -> usize {
        let image = self.vgg().out_channels();
        match self.mask_input {
            MaskInput::Branch => image + self.mask_widths[2],
            MaskInput::MaskedImage => image,
        }
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> MultiTaskVgg {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("MultiTaskVgg"));
        let vgg = self.vgg();
        let cna = |cin: usize, cout: usize, k: usize, stride: usize| {
            ConvNormActConfig::new(cin, cout)
                .with_kernel_size(k)
                .with_stride(stride)
                .with_norm(self.batch_norm)
                .init(device)
        };
        let mask_branch = match self.mask_input {
            MaskInput::Branch => {
                let mut c = 1;
                [11, 7, 3]
                    .into_iter()
                    .zip(self.mask_widths)
                    .zip(self.mask_strides)
                    .map(|((k, w), s)| {
                        let conv = cna(c, w, k, s);
                        c = w;
                        conv
                    })
                    .collect()
            }
            MaskInput::MaskedImage => Vec::new(),
        };
        // 3×3 stride-1 convolutions of `widths` in a row from `c_in`.
        let chain = |c_in: usize, widths: &[usize]| -> Vec<ConvNormAct> {
            let mut c = c_in;
            widths
                .iter()
                .map(|&w| {
                    let conv = cna(c, w, 3, 1);
                    c = w;
                    conv
                })
                .collect()
        };
        let fusion = chain(self.concat_channels(), &self.fusion_widths);
        let fused = self.fused_channels();
        let flat = fused * self.pool_grid[0] * self.pool_grid[1];
        let lin = |i: usize, o: usize| LinearConfig::new(i, o).init(device);
        let f = self.fc_width;
        let (trunk, t_hidden, q_hidden, t_out, q_out) = match self.head_layout {
            HeadLayout::Separate => (
                Vec::new(),
                vec![lin(flat, f)],
                vec![lin(flat, f)],
                lin(f, 3),
                lin(f, 4),
            ),
            HeadLayout::SeparateDeep => (
                Vec::new(),
                vec![lin(flat, f), lin(f, f)],
                vec![lin(flat, f), lin(f, f)],
                lin(f, 3),
                lin(f, 4),
            ),
            HeadLayout::SharedTrunk => (
                vec![lin(flat, f), lin(f, f)],
                Vec::new(),
                Vec::new(),
                lin(f, 3),
                lin(f, 4),
            ),
        };
        let (decoder, mask_out) = if self.decoder {
            (
                chain(fused, &self.decoder_widths),
                Some(
                    ConvNormActConfig::new(self.decoder_widths[4], 1)
                        .with_kernel_size(1)
                        .with_norm(false)
                        .with_activation(posekit_nn::blocks::Activation::Identity)
                        .init(device),
                ),
            )
        } else {
            (Vec::new(), None)
        };
        MultiTaskVgg {
            vgg: vgg.init(device),
            mask_branch,
            fusion,
            trunk,
            t_hidden,
            q_hidden,
            t_out,
            q_out,
            decoder,
            mask_out,
            pool: self.pool,
            pool_grid: self.pool_grid,
        }
    }
}

/// The multi-task pose network. Built by [`MultiTaskVggConfig::init`].
///
/// # Shapes
/// - rgb `[B, 3, H, W]` (normalised as the trunk's weights expect:
///   torchvision's ImageNet mean and std), mask `[B, 1, H, W]` (0/1), with
///   `H, W ≥ 32`
/// - translation `[B, 3]`, quaternion `[B, 4]` (`[w, x, y, z]`, not
///   normalised), mask logits `[B, 1, H, W]`
/// - at 480×640 and full width the image and mask features are
///   `[B, 512, 15, 20]`
#[derive(Module, Debug)]
pub struct MultiTaskVgg {
    /// The VGG16 convolutions (headless).
    pub vgg: Vgg,
    /// The mask branch's three convolutions (empty with
    /// [`MaskInput::MaskedImage`]).
    pub mask_branch: Vec<ConvNormAct>,
    /// Convolutions after the concatenation.
    pub fusion: Vec<ConvNormAct>,
    /// The shared FC trunk of [`HeadLayout::SharedTrunk`] (else empty).
    pub trunk: Vec<Linear>,
    /// Hidden FC layers of the translation head.
    pub t_hidden: Vec<Linear>,
    /// Hidden FC layers of the rotation head.
    pub q_hidden: Vec<Linear>,
    /// `FC(3)`.
    pub t_out: Linear,
    /// `FC(4)`.
    pub q_out: Linear,
    /// The decoder's five stages (empty without the decoder).
    pub decoder: Vec<ConvNormAct>,
    /// The decoder's `1×1` output convolution.
    pub mask_out: Option<ConvNormAct>,
    #[module(skip)]
    pool: FeaturePool,
    #[module(skip)]
    pool_grid: [usize; 2],
}

/// What [`MultiTaskVgg::forward`] returns.
#[derive(Debug, Clone)]
pub struct MultiTaskVggOutput {
    /// Translation, object origin in the camera frame (the labels' unit:
    /// metres), `[B, 3]`.
    pub translation: Tensor<2>,
    /// Quaternion `[w, x, y, z]` as regressed (normalise before use),
    /// `[B, 4]`.
    pub quaternion: Tensor<2>,
    /// Object-mask logits (before the sigmoid), `[B, 1, H, W]`; `None`
    /// without the decoder.
    pub mask_logits: Option<Tensor<4>>,
}

fn fc_stack(layers: &[Linear], mut x: Tensor<2>) -> Tensor<2> {
    for l in layers {
        x = relu(l.forward(x));
    }
    x
}

impl MultiTaskVgg {
    fn pooled(&self, x: Tensor<4>) -> Tensor<2> {
        let [b, c, h, w] = x.dims();
        let [gr, gc] = self.pool_grid;
        let p = match self.pool {
            FeaturePool::Average => adaptive_avg_pool2d(x, [gr, gc]),
            FeaturePool::Max => {
                let (kh, kw) = ((h / gr).max(1), (w / gc).max(1));
                let x = max_pool2d(x, MaxPoolOptions::new([kh, kw]).with_stride([kh, kw]));
                adaptive_avg_pool2d(x, [gr, gc])
            }
        };
        p.reshape([b, c * gr * gc])
    }

    /// Pose and mask of the objects singled out by `mask`.
    ///
    /// # Panics
    /// When the two inputs differ in batch or spatial size (a caller's
    /// bug), or an input side is below 32.
    pub fn forward(&self, rgb: Tensor<4>, mask: Tensor<4>) -> MultiTaskVggOutput {
        let [b, _, h, w] = rgb.dims();
        assert_eq!(
            mask.dims(),
            [b, 1, h, w],
            "MultiTaskVgg: the mask must be [B, 1, H, W] like the image"
        );
        assert!(h >= 32 && w >= 32, "MultiTaskVgg: inputs must be ≥ 32×32");
        let image_in = if self.mask_branch.is_empty() {
            rgb * mask.clone()
        } else {
            rgb
        };
        let feats = self.vgg.forward(image_in);
        let sizes = [
            feats.conv4.dims(),
            feats.conv3.dims(),
            feats.conv2.dims(),
            feats.conv1.dims(),
        ]
        .map(|d| [d[2], d[3]]);
        let size5 = {
            let d = feats.conv5.dims();
            [d[2], d[3]]
        };
        let pool5 = max_pool2d(feats.conv5, MaxPoolOptions::new([2, 2]));
        let [_, _, fh, fw] = pool5.dims();
        let mut x = if self.mask_branch.is_empty() {
            pool5
        } else {
            let mut m = mask;
            for conv in &self.mask_branch {
                m = conv.forward(m);
            }
            // At sizes that are multiples of 32 the branch lands on the
            // trunk's 1/32 grid exactly; otherwise it is pooled onto it.
            let [_, _, mh, mw] = m.dims();
            if (mh, mw) != (fh, fw) {
                m = adaptive_avg_pool2d(m, [fh, fw]);
            }
            Tensor::cat(vec![pool5, m], 1)
        };
        for conv in &self.fusion {
            x = conv.forward(x);
        }
        let mask_logits = self.mask_out.as_ref().map(|out| {
            let mut d = x.clone();
            for (stage, size) in self.decoder.iter().zip([size5].iter().chain(&sizes)) {
                d = stage.forward(resize(d, *size, ResizeMode::Nearest));
            }
            out.forward(d)
        });
        let v = self.pooled(x);
        let shared = fc_stack(&self.trunk, v);
        let translation = self.t_out.forward(fc_stack(&self.t_hidden, shared.clone()));
        let quaternion = self.q_out.forward(fc_stack(&self.q_hidden, shared));
        MultiTaskVggOutput {
            translation,
            quaternion,
            mask_logits,
        }
    }
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
