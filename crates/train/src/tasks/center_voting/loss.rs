use burn::tensor::activation::softmax;
use burn::tensor::{Int, Tensor, TensorData};
use posekit_models::{CenterVoting, CenterVotingOutput};
use posekit_nn::losses::{CrossEntropy2dConfig, cross_entropy_2d, shape_match_loss, smooth_l1};
use serde::{Deserialize, Serialize};

use super::data::CenterBatch;
use crate::error::TrainError;
use crate::tasks::common::{LossTermGradient, term_gradients};

/// Which rotation loss `L_R` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationLoss {
    /// PoseCNN's shape-match loss (PLoss, SLoss for symmetric objects)
    /// on the aggregated pose of each instance. \[PAPER\] the main results.
    ShapeMatch,
    /// QLoss, `log(ε + 1 − |q̂·q|)` per foreground pixel. \[PAPER\] the
    /// alternative.
    QLoss,
}

/// The weights and choices of Eq. (6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CenterLossConfig {
    /// α, the cross-entropy's weight. \[PAPER\] 1.
    pub alpha: f64,
    /// β, L_T's weight. \[PAPER\] 1.
    pub beta: f64,
    /// γ, L_R's weight; `None`: the paper's for the chosen loss (100 for
    /// the shape-match loss, 1 for QLoss). \[PAPER\]
    pub gamma: Option<f64>,
    /// L_R. \[PAPER\] shape match (the main results).
    pub rotation: RotationLoss,
    /// Keep the translation in the shape-match loss (\[PAPER\] on; off is
    /// PoseCNN's rotation-only loss, the paper's Table 4 ablation).
    pub with_translation: bool,
    /// λ_z, the depth term's weight inside L_T. \[GAP\]; spec: 1.
    pub lambda_depth: f64,
    /// Smooth-L1 β of L_T. \[GAP\]; spec: 1.
    pub smooth_l1_beta: f64,
    /// QLoss ε. \[PAPER\] written "e^-4", read as 1e-4.
    pub q_loss_eps: f64,
    /// Let the aggregation weights (class probabilities) pass gradient to
    /// the segmentation head. \[GAP\]; posekit: configurable, off.
    pub weights_gradient: bool,
    /// Epochs over which γ ramps up linearly from 0 (epoch `e`, 0-based,
    /// trains with `γ·min(1, e / gamma_warmup_epochs)`), so that the
    /// classes converge before the pose term, whose gradient on the shared
    /// map is many times the cross-entropy's, joins. \[GAP\]; the paper: 0
    /// (γ from the start).
    pub gamma_warmup_epochs: usize,
}

impl Default for CenterLossConfig {
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 1.0,
            gamma: None,
            rotation: RotationLoss::ShapeMatch,
            with_translation: true,
            lambda_depth: 1.0,
            smooth_l1_beta: 1.0,
            q_loss_eps: 1e-4,
            weights_gradient: false,
            gamma_warmup_epochs: 0,
        }
    }
}

impl CenterLossConfig {
    /// γ after the paper's default for the chosen loss.
    pub fn gamma(&self) -> f64 {
        self.gamma.unwrap_or(match self.rotation {
            RotationLoss::ShapeMatch => 100.0,
            RotationLoss::QLoss => 1.0,
        })
    }

    /// This configuration with γ as epoch `epochs_done` (0-based) trains
    /// with it ([`Self::gamma_warmup_epochs`]).
    pub fn at_epoch(&self, epochs_done: usize) -> Self {
        let ramp = if self.gamma_warmup_epochs == 0 {
            1.0
        } else {
            (epochs_done as f64 / self.gamma_warmup_epochs as f64).min(1.0)
        };
        Self {
            gamma: Some(self.gamma() * ramp),
            ..*self
        }
    }
}

/// A training batch's targets for [`center_loss`] (built on the device).
#[derive(Debug, Clone)]
pub struct CenterTargets {
    /// Class of every pixel `[B, H, W]`.
    pub labels: Tensor<3, Int>,
    /// Foreground `[B, 1, H, W]` (0/1).
    pub mask: Tensor<4>,
    /// For each pixel, its class's channels in the directions head
    /// `[B, 2, H, W]` (0 on the background and class-agnostic).
    pub direction_channels: Tensor<4, Int>,
    /// Its class's depth channel `[B, 1, H, W]`.
    pub depth_channel: Tensor<4, Int>,
    /// Its class's quaternion channels `[B, 4, H, W]`.
    pub quaternion_channels: Tensor<4, Int>,
    /// Unit direction to the instance's centre `[B, 2, H, W]`.
    pub directions: Tensor<4>,
    /// The instance's centre depth, metres `[B, 1, H, W]` (0 on the
    /// background).
    pub depth: Tensor<4>,
    /// The instance's unit quaternion `[B, 4, H, W]`.
    pub quaternions: Tensor<4>,
    /// The instances of the batch for the shape-match loss.
    pub instances: InstanceTargets,
}

/// The ground-truth instances of a batch.
#[derive(Debug, Clone)]
pub struct InstanceTargets {
    /// Instance of every pixel of the batch, flattened `[B·H·W]` (−1 for
    /// none); instance `i` is row `i` below.
    pub pixel_instance: Vec<i64>,
    /// Their true quaternions `[N, 4]`.
    pub quaternions: Tensor<2>,
    /// Their true translations `[N, 3]`, metres.
    pub translations: Tensor<2>,
    /// The ray of each true centre, `((c_x − p_x)/f_x, (c_y − p_y)/f_y, 1)`
    /// `[N, 3]`: the translation at depth `z` is `z` times it (Eq. 1).
    pub rays: Tensor<2>,
    /// Model points `[N, M, 3]`, metres.
    pub points: Tensor<3>,
    /// Whether each is symmetric (SLoss).
    pub symmetric: Vec<bool>,
}

/// The terms of the loss of a batch.
#[derive(Debug, Clone)]
pub struct CenterLoss {
    /// The weighted sum.
    pub total: Tensor<1>,
    /// Cross-entropy.
    pub seg: Tensor<1>,
    /// L_T: `direction + λ_z·depth`.
    pub translation: Tensor<1>,
    /// The centre directions' part of L_T.
    pub direction: Tensor<1>,
    /// The depth's part of L_T (before λ_z), in the depth head's units
    /// ([`posekit_models::CenterDepth`]).
    pub depth: Tensor<1>,
    /// L_R (before γ).
    pub rotation: Tensor<1>,
}

/// Eq. (6) on a batch: the network's output `out` against `targets`, the
/// cross-entropy weighted by `class_weights` (empty: none).
///
/// # Errors
/// When the targets do not fit the output (a bug in the caller's batching,
/// reported as a value).
pub fn center_loss(
    out: CenterVotingOutput,
    targets: CenterTargets,
    config: &CenterLossConfig,
    class_weights: &[f32],
) -> crate::Result<CenterLoss> {
    let loss_err = |e: posekit_nn::losses::LossError| TrainError::Config {
        field: "center_loss".into(),
        reason: e.to_string(),
    };
    let [b, _, h, w] = out.seg.dims();
    let ce = CrossEntropy2dConfig::new()
        .with_class_weights((!class_weights.is_empty()).then(|| class_weights.to_vec()));
    let seg = cross_entropy_2d(out.seg.clone(), targets.labels.clone(), &ce).map_err(loss_err)?;
    let mask = targets.mask.clone();
    let count = mask.clone().sum().clamp_min(1.0);
    let dirs = out.directions.gather(1, targets.direction_channels);
    let depth = out.depth.gather(1, targets.depth_channel.clone());
    let depth_raw = out.depth_raw.gather(1, targets.depth_channel);
    let depth_target = out.depth_encoding.encode_tensor(targets.depth);
    let beta = config.smooth_l1_beta;
    let l_dir = smooth_l1((dirs - targets.directions) * mask.clone(), beta).sum() / count.clone();
    let l_depth = smooth_l1((depth_raw - depth_target) * mask.clone(), beta).sum() / count.clone();
    let translation = l_dir.clone() + l_depth.clone().mul_scalar(config.lambda_depth);
    let quats = out.quaternions.gather(1, targets.quaternion_channels);
    let rotation = match config.rotation {
        RotationLoss::QLoss => {
            // Mean over the foreground of log(ε + 1 − |q̂·q|); q̂ is unit.
            let dot = (quats * targets.quaternions).sum_dim(1).abs();
            let per_pixel = dot.neg().add_scalar(1.0 + config.q_loss_eps).log();
            (per_pixel * mask).sum() / count
        }
        RotationLoss::ShapeMatch => {
            let inst = &targets.instances;
            let n = inst.symmetric.len();
            if n == 0 {
                seg.zeros_like()
            } else {
                let device = seg.device();
                let pixels = b * h * w;
                if inst.pixel_instance.len() != pixels {
                    return Err(TrainError::Config {
                        field: "center_loss".into(),
                        reason: format!(
                            "{} pixel instances for {pixels} pixels",
                            inst.pixel_instance.len()
                        ),
                    });
                }
                // Assignment matrix [N, B·H·W].
                let mut assign = vec![0f32; n * pixels];
                for (p, &i) in inst.pixel_instance.iter().enumerate() {
                    if let Ok(i) = usize::try_from(i)
                        && i < n
                    {
                        assign[i * pixels + p] = 1.0;
                    }
                }
                let assign = Tensor::<2>::from_data(TensorData::new(assign, [n, pixels]), &device);
                let flat =
                    |t: Tensor<4>, c: usize| t.swap_dims(0, 1).reshape([c, pixels]).swap_dims(0, 1);
                // Class probability of each pixel's true class.
                let probs =
                    softmax(out.seg, 1).gather(1, targets.labels.clone().unsqueeze_dim::<4>(1));
                let probs = if config.weights_gradient {
                    probs
                } else {
                    probs.detach()
                };
                // Sign-align to the true quaternion (detached sign).
                let sign = (quats.clone() * targets.quaternions.clone())
                    .sum_dim(1)
                    .detach()
                    .sign();
                let sign = sign.clone() + sign.equal_elem(0.0).float();
                let weighted = quats * (probs.clone() * sign);
                let q_sum = assign.clone().matmul(flat(weighted, 4));
                let q_norm = q_sum.clone().square().sum_dim(1).add_scalar(1e-12).sqrt();
                let pred_q = q_sum / q_norm;
                let pixels_per = assign.clone().sum_dim(1).clamp_min(1.0);
                let z = assign.matmul(flat(depth, 1)) / pixels_per;
                let pred_t = inst.rays.clone() * z;
                shape_match_loss(
                    pred_q,
                    pred_t,
                    inst.quaternions.clone(),
                    inst.translations.clone(),
                    inst.points.clone(),
                    &inst.symmetric,
                    config.with_translation,
                )
                .map_err(loss_err)?
            }
        }
    };
    let total = seg.clone().mul_scalar(config.alpha)
        + translation.clone().mul_scalar(config.beta)
        + rotation.clone().mul_scalar(config.gamma());
    Ok(CenterLoss {
        total,
        seg,
        translation,
        direction: l_dir,
        depth: l_depth,
        rotation,
    })
}

/// Each weighted term of [`center_loss`] on `batch` (`seg`: α·CE,
/// `direction` and `depth`: β·L_T's two parts, `rotation`: γ·L_R) and the
/// norm of its gradient on the feature map the heads share
/// ([`CenterVoting::features`]), so the balance the loss strikes can be
/// read off. `model` must be on an autodiff device (its own weights
/// receive no gradient: the features are a leaf).
///
/// # Errors
/// As [`center_loss`].
pub fn loss_term_gradients(
    model: &CenterVoting,
    batch: CenterBatch,
    config: &CenterLossConfig,
    class_weights: &[f32],
) -> crate::Result<Vec<LossTermGradient>> {
    let features = model.features(batch.rgb.clone()).detach();
    term_gradients(
        features,
        &["seg", "direction", "depth", "rotation"],
        |leaf, term| {
            let l = center_loss(
                model.heads(leaf),
                batch.targets.clone(),
                config,
                class_weights,
            )?;
            let t = match term {
                "seg" => l.seg.mul_scalar(config.alpha),
                "direction" => l.direction.mul_scalar(config.beta),
                "depth" => l.depth.mul_scalar(config.beta * config.lambda_depth),
                _ => l.rotation.mul_scalar(config.gamma()),
            };
            Ok((t, true))
        },
    )
}
