//! DenseFusion's per-point pose estimator, which the three-stream pose
//! network extends: its config, module, outputs and decoding.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::{Device, Int, Tensor};
use posekit_nn::blocks::{DenseFusionFeat, DenseFusionFeatConfig};
use posekit_nn::config::{ConfigError, ensure};
use posekit_nn::conv::{Conv1d, Conv1dConfig};
use posekit_nn::losses::quaternion_to_rotation;

use super::color_stream::{ColorStream, ColorStreamConfig};
use super::heads::{HEAD_OUTPUTS, check_objects, class_slice};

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

/// Checkpoints in DenseFusion's own layout (its authors' released
/// `pose_model_*.pth`, `PoseNet.state_dict()`) load into an estimator built
/// with the [`ColorStreamVariant::Released`](super::ColorStreamVariant::Released)
/// stream as they are; see [`super::released_estimator_remap`]. The per-point
/// fusion and the heads have DenseFusion's names.
impl posekit_nn::weights::TorchWeights for DenseFusionPoseNet {
    fn torch_layout() -> posekit_nn::weights::TorchLayout {
        posekit_nn::weights::TorchLayout {
            remap: super::released::released_estimator_remap(),
            contiguous_indices: false,
        }
    }
}
