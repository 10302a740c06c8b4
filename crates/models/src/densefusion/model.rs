//! DenseFusion: its configs, modules and `forward`.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{PRelu, PReluConfig};
use burn::tensor::activation::{log_softmax, relu, sigmoid};
use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_nn::backbones::{ResNet, ResNetConfig, ResNetDepth};
use posekit_nn::blocks::conv_norm_act::conv_same;
use posekit_nn::blocks::{
    ChannelDropout, DenseFusionFeat, DenseFusionFeatConfig, Ppm, PpmConfig, ResizeMode, Rrb,
    RrbConfig, resize,
};
use posekit_nn::config::{ConfigError, ensure};
use posekit_nn::conv::{Conv1d, Conv1dConfig, Conv2d, Conv2dConfig};
use posekit_nn::losses::quaternion_to_rotation;

use super::heads::{HEAD_OUTPUTS, check_objects, class_slice};
use super::refiner::PoseRefineNet;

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
            ColorStreamVariant::PlainDenseFusion => self.psp_channels,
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
        Ok(())
    }

    /// Builds the stream (backbone with torchvision's initialisation).
    pub fn init(&self, device: &Device) -> ColorStream {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("ColorStream"));
        let backbone = ResNetConfig::new(self.depth)
            .with_replace_stride_with_dilation(self.dilation)
            .with_in_channels(self.in_channels);
        let [_, c3, c4, c5] = backbone.stage_channels();
        let rrbs = match self.variant {
            ColorStreamVariant::RrbFusion => [c3, c4, c5, self.psp_channels]
                .into_iter()
                .map(|c| RrbConfig::new(c, self.rrb_channels).init(device))
                .collect(),
            ColorStreamVariant::PlainDenseFusion => Vec::new(),
        };
        let [w1, w2, w3] = self.decoder_widths;
        let up = |i: usize, o: usize| PspUpsample {
            conv: conv_same(i, o, 3, device),
            prelu: PReluConfig::new().init(device),
        };
        ColorStream {
            feats: backbone.init(device),
            psp: PpmConfig::new(c5, self.psp_channels).init(device),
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
}

impl PspUpsample {
    /// # Shapes
    /// - input `[B, C_in, h, w]`, output `[B, C_out, size[0], size[1]]`
    pub fn forward(&self, x: Tensor<4>, size: [usize; 2]) -> Tensor<4> {
        self.prelu
            .forward(self.conv.forward(resize(x, size, ResizeMode::Bilinear)))
    }
}

/// The colour stream. Built by [`ColorStreamConfig::init`].
#[derive(Module, Debug)]
pub struct ColorStream {
    /// Dilated ResNet (output stride 8 by default).
    pub feats: ResNet,
    /// Pyramid pooling over `layer4`.
    pub psp: Ppm,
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
        let f = self.feats.forward(x);
        let psp = self.psp.forward(f.c5.clone()); // [B, psp, h/8, w/8]
        let fused = if self.rrbs.is_empty() {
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
        };
        let [_, _, fh, fw] = fused.dims();
        let x = self.drop_1.forward(fused);
        let x = self.drop_2.forward(self.up_1.forward(x, [2 * fh, 2 * fw]));
        let x = self.drop_2.forward(self.up_2.forward(x, [4 * fh, 4 * fw]));
        let x = self.final_conv.forward(self.up_3.forward(x, [h, w]));
        if self.log_softmax {
            log_softmax(x, 1)
        } else {
            x
        }
    }
}

/// Configuration of [`DenseFusionPoseNet`].
#[derive(Config, Debug)]
pub struct DenseFusionPoseNetConfig {
    /// Object classes `K` (one head slice each). \[DF\] 21 on YCB-Video.
    pub num_objects: usize,
    /// The colour stream.
    #[config(default = "ColorStreamConfig::new()")]
    pub color: ColorStreamConfig,
    /// The per-point fusion; its `emb_channels` must equal the colour
    /// stream's `embedding_dim`. \[DF\] widths (1408 fused channels).
    #[config(default = "DenseFusionFeatConfig::new()")]
    pub fusion: DenseFusionFeatConfig,
    /// Hidden widths of each head. \[DF\] 640, 256, 128.
    #[config(default = "[640, 256, 128]")]
    pub head_widths: [usize; 3],
    /// How the points enter the geometry stream. `None` (DenseFusion):
    /// camera-frame metres as they are. `Some(s)`: centred on the sample's
    /// own mean point and divided by `s` metres, so that the object's shape
    /// (a few centimetres) and not its distance (most of each coordinate)
    /// spans the stream's input. The translation hypotheses stay
    /// `point + offset` in the camera frame either way. \[EXT\]
    #[config(default = "None")]
    pub centred_point_scale_m: Option<f64>,
}

impl DenseFusionPoseNetConfig {
    /// # Errors
    /// On no objects, a zero head width, or embedding widths that differ
    /// between the colour stream and the fusion.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.num_objects > 0,
            "num_objects",
            "num_objects must be positive",
        )?;
        ensure(
            self.head_widths.iter().all(|&w| w > 0),
            "head_widths",
            "head widths must be positive",
        )?;
        ensure(
            self.fusion.emb_channels == self.color.embedding_dim,
            "fusion.emb_channels",
            "fusion.emb_channels must equal color.embedding_dim",
        )?;
        ensure(
            self.centred_point_scale_m
                .is_none_or(|s| s.is_finite() && s > 0.0),
            "centred_point_scale_m",
            "centred_point_scale_m must be positive",
        )?;
        Ok(())
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> DenseFusionPoseNet {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("DenseFusionPoseNet"));
        let c = |i, o| Conv1dConfig::new(i, o, 1).init(device);
        let [h1, h2, h3] = self.head_widths;
        let fused = self.fusion.out_channels();
        let k = self.num_objects;
        let [qr, qt, qc] = HEAD_OUTPUTS;
        DenseFusionPoseNet {
            cnn: self.color.init(device),
            feat: self.fusion.init(device),
            conv1_r: c(fused, h1),
            conv1_t: c(fused, h1),
            conv1_c: c(fused, h1),
            conv2_r: c(h1, h2),
            conv2_t: c(h1, h2),
            conv2_c: c(h1, h2),
            conv3_r: c(h2, h3),
            conv3_t: c(h2, h3),
            conv3_c: c(h2, h3),
            conv4_r: c(h3, qr * k),
            conv4_t: c(h3, qt * k),
            conv4_c: c(h3, qc * k),
            num_objects: k,
            centred_point_scale_m: self.centred_point_scale_m,
        }
    }
}

/// DenseFusion's pose estimator (`PoseNet`). Field names follow the
/// reference so its weights map one to one.
#[derive(Module, Debug)]
pub struct DenseFusionPoseNet {
    /// Colour stream.
    pub cnn: ColorStream,
    /// Dense per-point fusion.
    pub feat: DenseFusionFeat,
    /// Rotation head, layer 1.
    pub conv1_r: Conv1d,
    /// Translation head, layer 1.
    pub conv1_t: Conv1d,
    /// Confidence head, layer 1.
    pub conv1_c: Conv1d,
    /// Rotation head, layer 2.
    pub conv2_r: Conv1d,
    /// Translation head, layer 2.
    pub conv2_t: Conv1d,
    /// Confidence head, layer 2.
    pub conv2_c: Conv1d,
    /// Rotation head, layer 3.
    pub conv3_r: Conv1d,
    /// Translation head, layer 3.
    pub conv3_t: Conv1d,
    /// Confidence head, layer 3.
    pub conv3_c: Conv1d,
    /// Rotation head output, 4 per class.
    pub conv4_r: Conv1d,
    /// Translation head output, 3 per class.
    pub conv4_t: Conv1d,
    /// Confidence head output, 1 per class.
    pub conv4_c: Conv1d,
    /// `K`.
    #[module(skip)]
    pub num_objects: usize,
    /// [`DenseFusionPoseNetConfig::centred_point_scale_m`].
    #[module(skip)]
    pub centred_point_scale_m: Option<f64>,
}

/// What [`DenseFusionPoseNet::forward`] returns, per chosen point.
#[derive(Debug, Clone)]
pub struct PoseNetOutput {
    /// Raw quaternions `[w, x, y, z]` (not normalised), `[B, N, 4]`.
    pub rotation_quat: Tensor<3>,
    /// Translation offsets from each point, metres, `[B, N, 3]`: the
    /// point's translation hypothesis is `point + offset`.
    pub translation_offset: Tensor<3>,
    /// Confidence in `(0, 1)`, `[B, N]`.
    pub confidence: Tensor<2>,
    /// The colour embeddings of the chosen pixels, `[B, E, N]` (the
    /// refiner's input, detached there).
    pub color_embedding: Tensor<3>,
}

impl DenseFusionPoseNet {
    /// Per-point pose hypotheses.
    ///
    /// `choose` holds, per sample, the flat pixel index (`y·W + x` in the
    /// crop) of each of the `N` points; `obj` the class index (`< K`) of
    /// each sample. The data pipeline guarantees both ranges.
    ///
    /// # Shapes
    /// - `image` `[B, 3, H, W]`, `points` `[B, N, 3]` (metres, camera frame),
    ///   `choose` `[B, N]`, `obj` `[B]`
    /// - output: see [`PoseNetOutput`]
    ///
    /// # Panics
    /// When the batch sizes or point counts of the inputs differ.
    pub fn forward(
        &self,
        image: Tensor<4>,
        points: Tensor<3>,
        choose: Tensor<2, Int>,
        obj: Tensor<1, Int>,
    ) -> PoseNetOutput {
        let [b, n, pc] = points.dims();
        assert_eq!(pc, 3, "DenseFusionPoseNet: points must be [B, N, 3]");
        assert_eq!(
            image.dims()[0],
            b,
            "DenseFusionPoseNet: image and points batches differ"
        );
        assert_eq!(
            choose.dims(),
            [b, n],
            "DenseFusionPoseNet: choose must be [B, N]"
        );
        check_objects("DenseFusionPoseNet", &obj, b);
        let emb = gather_pixels(self.cnn.forward(image), &choose); // [B, E, N]
        let geometry = match self.centred_point_scale_m {
            Some(s) => (points.clone() - points.mean_dim(1)).div_scalar(s),
            None => points,
        };
        let x = self
            .feat
            .forward(geometry.swap_dims(1, 2), emb.clone())
            .fused; // [B, 1408, N]
        self.heads(x, &obj, emb)
    }

    /// The quaternion, translation-offset and confidence heads on fused
    /// per-point features `[B, F, N]`, class `obj[b]`'s slice of each;
    /// `color_embedding` is passed through to the output.
    pub fn heads(
        &self,
        x: Tensor<3>,
        obj: &Tensor<1, Int>,
        color_embedding: Tensor<3>,
    ) -> PoseNetOutput {
        let [b, _, n] = x.dims();
        let head = |l: [&Conv1d; 4]| {
            let y = relu(l[0].forward(x.clone()));
            let y = relu(l[1].forward(y));
            l[3].forward(relu(l[2].forward(y)))
        };
        let r = head([&self.conv1_r, &self.conv2_r, &self.conv3_r, &self.conv4_r]);
        let t = head([&self.conv1_t, &self.conv2_t, &self.conv3_t, &self.conv4_t]);
        let c = sigmoid(head([
            &self.conv1_c,
            &self.conv2_c,
            &self.conv3_c,
            &self.conv4_c,
        ]));
        let [qr, qt, qc] = HEAD_OUTPUTS;
        PoseNetOutput {
            rotation_quat: class_slice(r, obj, qr).swap_dims(1, 2),
            translation_offset: class_slice(t, obj, qt).swap_dims(1, 2),
            confidence: class_slice(c, obj, qc).reshape([b, n]),
            color_embedding,
        }
    }
}

/// The features of the chosen pixels: `[B, E, H, W]` and flat indices
/// `[B, N]` (`y·W + x`) → `[B, E, N]`.
pub fn gather_pixels(map: Tensor<4>, choose: &Tensor<2, Int>) -> Tensor<3> {
    let [b, e, h, w] = map.dims();
    let n = choose.dims()[1];
    let idx = choose.clone().reshape([b, 1, n]).expand([b, e, n]);
    map.reshape([b, e, h * w]).gather(2, idx)
}

/// The most confident hypothesis of each sample (DenseFusion's inference).
#[derive(Debug, Clone)]
pub struct BestHypotheses {
    /// Unit quaternions `[w, x, y, z]`, `[B, 4]`.
    pub quaternion: Tensor<2>,
    /// Rotations, `[B, 3, 3]`.
    pub rotation: Tensor<3>,
    /// Translations `point + offset`, metres, `[B, 3]`.
    pub translation: Tensor<2>,
    /// Their confidences, `[B]`.
    pub confidence: Tensor<1>,
    /// `[B]` point index of each.
    pub index: Tensor<1, Int>,
}

/// Picks, per sample, the hypothesis with the highest confidence.
///
/// # Shapes
/// - `out` from [`DenseFusionPoseNet::forward`] with `points` `[B, N, 3]`
pub fn best_hypotheses(out: &PoseNetOutput, points: Tensor<3>) -> BestHypotheses {
    let [b, n] = out.confidence.dims();
    let index = out.confidence.clone().argmax(1); // [B, 1]
    let pick = |x: Tensor<3>, c: usize| {
        x.gather(1, index.clone().reshape([b, 1, 1]).expand([b, 1, c]))
            .reshape([b, c])
    };
    let q = pick(out.rotation_quat.clone(), 4);
    let norm = q.clone().square().sum_dim(1).sqrt().clamp_min(1e-12);
    let quaternion = q / norm;
    let translation = pick(points + out.translation_offset.clone(), 3);
    debug_assert_eq!(out.rotation_quat.dims(), [b, n, 4]);
    BestHypotheses {
        rotation: quaternion_to_rotation(quaternion.clone()),
        quaternion,
        translation,
        confidence: out.confidence.clone().gather(1, index.clone()).reshape([b]),
        index: index.reshape([b]),
    }
}

/// The estimator and the refiner as one module (one checkpoint). The
/// refiner trains in its own phase (see posekit-train's DenseFusion task).
#[derive(Module, Debug)]
pub struct DenseFusion {
    /// The per-point pose estimator.
    pub estimator: DenseFusionPoseNet,
    /// The iterative refiner.
    pub refiner: PoseRefineNet,
}

impl DenseFusion {
    /// Pairs an estimator with a refiner.
    ///
    /// # Panics
    /// When they were built for different object counts.
    pub fn new(estimator: DenseFusionPoseNet, refiner: PoseRefineNet) -> Self {
        assert_eq!(
            estimator.num_objects, refiner.num_objects,
            "DenseFusion: the estimator and the refiner must have the same object count"
        );
        Self { estimator, refiner }
    }
}

/// The inputs of a per-point pose estimator for one batch of crops.
#[derive(Debug, Clone)]
pub struct DensePoseInput {
    /// ImageNet-normalised crops `[B, 3, H, W]`.
    pub image: Tensor<4>,
    /// The object's mask in each crop, 1 inside and 0 outside,
    /// `[B, 1, H, W]`; only networks with [`DensePoseModel::uses_mask`]
    /// read it.
    pub mask: Option<Tensor<4>>,
    /// Chosen points, camera frame, metres, `[B, N, 3]`.
    pub points: Tensor<3>,
    /// Their crop pixel indices `[B, N]`.
    pub choose: Tensor<2, Int>,
    /// Class index of each sample `[B]`.
    pub obj: Tensor<1, Int>,
}

impl DensePoseInput {
    /// The same batch as plain (non-recording) tensors.
    pub fn inner(&self) -> Self {
        Self {
            image: self.image.clone().inner(),
            mask: self.mask.clone().map(Tensor::inner),
            points: self.points.clone().inner(),
            choose: self.choose.clone().inner(),
            obj: self.obj.clone().inner(),
        }
    }
}

/// A network that trains and runs on DenseFusion's schedule: a per-point
/// estimator with DenseFusion's outputs (a quaternion, a translation
/// offset and a confidence per point) and DenseFusion's refiner.
/// Implemented by [`DenseFusion`] (the UAV-system paper) and the three-stream CBAM pose
/// network ([`crate::three_stream_pose::ThreeStreamPose`]).
pub trait DensePoseModel: Module {
    /// Whether the estimator reads [`DensePoseInput::mask`].
    fn uses_mask(&self) -> bool;

    /// Per-point hypotheses.
    ///
    /// # Panics
    /// On inconsistent shapes, or a missing mask for a network that reads
    /// it (a caller's bug: the data pipeline builds the batch).
    fn hypotheses(&self, input: DensePoseInput) -> PoseNetOutput;

    /// The iterative refiner.
    fn refiner(&self) -> &PoseRefineNet;
}

impl DensePoseModel for DenseFusion {
    fn uses_mask(&self) -> bool {
        false
    }

    fn hypotheses(&self, input: DensePoseInput) -> PoseNetOutput {
        self.estimator
            .forward(input.image, input.points, input.choose, input.obj)
    }

    fn refiner(&self) -> &PoseRefineNet {
        &self.refiner
    }
}

/// Object class indices as a tensor (helper for callers holding `usize`s).
pub fn object_indices(obj: &[usize], device: &Device) -> Tensor<1, Int> {
    Tensor::from_data(
        TensorData::new(obj.iter().map(|&o| o as i64).collect(), [obj.len()]),
        device,
    )
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
