//! DenseFusion's iterative refiner: from the estimator's pose and the
//! points in its frame, a residual pose per iteration.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Int, Tensor};
use posekit_nn::blocks::{DenseFusionFeatConfig, DenseFusionRefineFeat};
use posekit_nn::losses::{inverse_transform_points, quaternion_to_rotation};

use super::heads::{HEAD_OUTPUTS, check_objects, class_slice};
use posekit_nn::config::{ConfigError, ensure};

/// Configuration of [`PoseRefineNet`].
#[derive(Config, Debug)]
pub struct PoseRefineNetConfig {
    /// Object classes `K`.
    pub num_objects: usize,
    /// Feature widths. \[DF\] (384 per point, a 1024-d global vector).
    #[config(default = "DenseFusionFeatConfig::new()")]
    pub feat: DenseFusionFeatConfig,
    /// Hidden widths of the two heads. \[DF\] 512, 128.
    #[config(default = "[512, 128]")]
    pub head_widths: [usize; 2],
    /// The unit of the refiner's point input and translation output:
    /// `None` (DenseFusion) metres; `Some(s)`: the re-framed cloud enters
    /// divided by `s` metres and the translation correction comes out in
    /// units of `s`, so that centimetre-sized clouds and corrections span
    /// the network's range. \[EXT\]
    #[config(default = "None")]
    pub point_scale_m: Option<f64>,
}

impl PoseRefineNetConfig {
    /// # Errors
    /// On no objects or a zero head width.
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
            self.point_scale_m.is_none_or(|s| s.is_finite() && s > 0.0),
            "point_scale_m",
            "point_scale_m must be positive",
        )?;
        Ok(())
    }

    /// Builds the refiner.
    pub fn init(&self, device: &Device) -> PoseRefineNet {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("PoseRefineNet"));
        let l = |i, o| LinearConfig::new(i, o).init(device);
        let [h1, h2] = self.head_widths;
        let g = self.feat.global_width;
        let k = self.num_objects;
        PoseRefineNet {
            feat: self.feat.init_refiner(device),
            conv1_r: l(g, h1),
            conv1_t: l(g, h1),
            conv2_r: l(h1, h2),
            conv2_t: l(h1, h2),
            conv3_r: l(h2, HEAD_OUTPUTS[0] * k),
            conv3_t: l(h2, HEAD_OUTPUTS[1] * k),
            num_objects: k,
            point_scale_m: self.point_scale_m,
        }
    }
}

/// DenseFusion's iterative refiner (`PoseRefineNet`). Field names follow
/// the reference (its "conv" heads are linear layers).
#[derive(Module, Debug)]
pub struct PoseRefineNet {
    /// Point and colour features to one global vector.
    pub feat: DenseFusionRefineFeat,
    /// Rotation head, layer 1.
    pub conv1_r: Linear,
    /// Translation head, layer 1.
    pub conv1_t: Linear,
    /// Rotation head, layer 2.
    pub conv2_r: Linear,
    /// Translation head, layer 2.
    pub conv2_t: Linear,
    /// Rotation output, 4 per class.
    pub conv3_r: Linear,
    /// Translation output, 3 per class.
    pub conv3_t: Linear,
    /// `K`.
    #[module(skip)]
    pub num_objects: usize,
    /// [`PoseRefineNetConfig::point_scale_m`].
    #[module(skip)]
    pub point_scale_m: Option<f64>,
}

/// One correction of [`PoseRefineNet::forward`].
#[derive(Debug, Clone)]
pub struct PoseRefineOutput {
    /// Raw quaternion of the correction `[w, x, y, z]`, `[B, 4]`.
    pub rotation_quat: Tensor<2>,
    /// Translation of the correction (in the estimate's frame), `[B, 3]`.
    pub translation: Tensor<2>,
}

/// A batch of poses: object → camera.
#[derive(Debug, Clone)]
pub struct PoseBatch {
    /// Rotations `[B, 3, 3]`.
    pub rotation: Tensor<3>,
    /// Translations, metres, `[B, 3]`.
    pub translation: Tensor<2>,
}

impl PoseRefineNet {
    /// One pose correction per sample.
    ///
    /// # Shapes
    /// - `points` `[B, N, 3]`: the observed cloud in the current estimate's
    ///   frame, `Rᵀ(p − t)`; `embedding` `[B, E, N]`; `obj` `[B]`
    /// - output: see [`PoseRefineOutput`]
    pub fn forward(
        &self,
        points: Tensor<3>,
        embedding: Tensor<3>,
        obj: Tensor<1, Int>,
    ) -> PoseRefineOutput {
        let [b, _, pc] = points.dims();
        assert_eq!(pc, 3, "PoseRefineNet: points must be [B, N, 3]");
        check_objects("PoseRefineNet", &obj, b);
        let points = match self.point_scale_m {
            Some(s) => points.div_scalar(s),
            None => points,
        };
        let g = self.feat.forward(points.swap_dims(1, 2), embedding); // [B, 1024]
        let r = self.conv3_r.forward(relu(
            self.conv2_r.forward(relu(self.conv1_r.forward(g.clone()))),
        ));
        let t = self
            .conv3_t
            .forward(relu(self.conv2_t.forward(relu(self.conv1_t.forward(g)))));
        let k = self.num_objects;
        let pick = |x: Tensor<2>, per: usize| {
            class_slice(x.reshape([b, per * k, 1]), &obj, per).reshape([b, per])
        };
        let translation = pick(t, HEAD_OUTPUTS[1]);
        PoseRefineOutput {
            rotation_quat: pick(r, HEAD_OUTPUTS[0]),
            translation: match self.point_scale_m {
                Some(s) => translation.mul_scalar(s),
                None => translation,
            },
        }
    }

    /// Runs `iterations` refinement steps from `start`: each re-frames the
    /// cloud in the current estimate, predicts a correction `T_Δ` and
    /// composes `T ← T · T_Δ` (`R ← R R_Δ`, `t ← R t_Δ + t`). The embedding
    /// is detached (no gradient into the estimator, \[DF\]).
    ///
    /// # Shapes
    /// - `points` `[B, N, 3]` (camera frame), `embedding` `[B, E, N]`,
    ///   `obj` `[B]`; poses `[B, 3, 3]` / `[B, 3]`
    pub fn refine(
        &self,
        points: Tensor<3>,
        embedding: Tensor<3>,
        obj: Tensor<1, Int>,
        start: PoseBatch,
        iterations: usize,
    ) -> PoseBatch {
        let embedding = embedding.detach();
        let mut pose = start;
        for _ in 0..iterations {
            let framed = inverse_transform_points(
                pose.rotation.clone(),
                pose.translation.clone(),
                points.clone(),
            );
            let delta = self.forward(framed, embedding.clone(), obj.clone());
            pose = compose(
                &pose,
                quaternion_to_rotation(delta.rotation_quat),
                delta.translation,
            );
        }
        pose
    }
}

/// `T · T_Δ`: `R R_Δ`, `R t_Δ + t`.
fn compose(pose: &PoseBatch, rotation: Tensor<3>, translation: Tensor<2>) -> PoseBatch {
    let b = translation.dims()[0];
    let moved = pose
        .rotation
        .clone()
        .matmul(translation.reshape([b, 3, 1]))
        .reshape([b, 3]);
    PoseBatch {
        rotation: pose.rotation.clone().matmul(rotation),
        translation: moved + pose.translation.clone(),
    }
}

/// DenseFusion's released refiner checkpoints (`pose_refine_model_*.pth`,
/// `PoseRefineNet.state_dict()`) load as they are: the refiner has
/// DenseFusion's names and shapes.
impl posekit_nn::weights::TorchWeights for PoseRefineNet {
    fn torch_layout() -> posekit_nn::weights::TorchLayout {
        posekit_nn::weights::TorchLayout::default()
    }
}
