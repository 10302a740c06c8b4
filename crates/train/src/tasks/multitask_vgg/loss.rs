use burn::tensor::Tensor;
use burn::tensor::activation::sigmoid;
use posekit_models::MultiTaskVgg;
use posekit_nn::losses::{AxisWeights, soft_dice_loss, weighted_squared_errors};
use serde::{Deserialize, Serialize};

use super::data::MultiTaskBatch;
use crate::error::{Result, TrainError};

/// How the pose error is weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AxisWeighting {
    /// The paper's per-axis weights from the training labels.
    #[default]
    PerAxis,
    /// Plain MSE (Keras' `mse`: the mean over components), the ablation.
    Plain,
    /// Per-axis weights from each component's spread over the training
    /// labels instead of its mean size
    /// ([`AxisWeights::from_label_spread`]): the depth, large but narrow,
    /// is weighted by how much it varies. \[EXT\]
    PerAxisSpread,
}

/// The multi-task loss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiTaskLoss {
    /// Weighting of the pose error.
    pub weighting: AxisWeighting,
    /// One weight set over the 7-vector `[t, q]` instead of one per head.
    /// \[MISSING\]; spec: separate sets (`false`).
    pub joint: bool,
    /// λ_T. \[IMPL-CHOICE\] 1.
    pub lambda_translation: f64,
    /// λ_R. \[IMPL-CHOICE\] 1.
    pub lambda_rotation: f64,
    /// λ_M of the dice loss. \[IMPL-CHOICE\] 1.
    pub lambda_mask: f64,
    /// Smoothing of the soft dice. \[IMPL-CHOICE\] spec: 1 (the Keras
    /// idiom).
    pub dice_smooth: f64,
    /// Score the quaternion against whichever of `q` and `−q` (the same
    /// rotation) it lies nearer, per sample: `min(Σ ω̃²(q̂ − q)², Σ
    /// ω̃²(q̂ + q)²)` (and likewise for plain MSE). \[IMPL-CHOICE\]; the
    /// paper regresses the label as it is (`false`). With labels on the
    /// `w ≥ 0` hemisphere, rotations near 180° (`w ≈ 0`; 38 % of uniformly
    /// random rotations have `w < 0.3`) flip the sign of `x, y, z` between
    /// nearly equal views, and the fixed-sign MSE pulls those predictions
    /// to zero. On the generator's scenes it made no measurable difference
    /// (docs/results.md).
    pub quaternion_sign_invariant: bool,
}

impl Default for MultiTaskLoss {
    fn default() -> Self {
        Self {
            weighting: AxisWeighting::PerAxis,
            joint: false,
            lambda_translation: 1.0,
            lambda_rotation: 1.0,
            lambda_mask: 1.0,
            dice_smooth: 1.0,
            quaternion_sign_invariant: false,
        }
    }
}

/// The label weights computed from a training set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelWeights {
    /// `ω̃` of `[tx, ty, tz]` (separate sets), or of the whole
    /// `[tx, ty, tz, qw, qx, qy, qz]` (joint).
    pub translation: Vec<f64>,
    /// `ω̃` of `[qw, qx, qy, qz]` (empty when joint).
    pub rotation: Vec<f64>,
}

impl LabelWeights {
    /// The weights of `labels` (`[t, q]` per sample): from each
    /// component's spread for [`AxisWeighting::PerAxisSpread`], from its
    /// mean size otherwise (the paper's; unused by plain MSE).
    pub fn from_labels(labels: &[[f64; 7]], joint: bool, weighting: AxisWeighting) -> Result<Self> {
        let err = |e: posekit_nn::losses::LossError| TrainError::Config {
            field: "loss.weighting".into(),
            reason: format!("the per-axis weights cannot be computed: {e}"),
        };
        let weigh = |l: &[Vec<f64>]| {
            if weighting == AxisWeighting::PerAxisSpread {
                AxisWeights::from_label_spread(l)
            } else {
                AxisWeights::from_labels(l)
            }
            .map(|w| w.weights)
            .map_err(err)
        };
        if joint {
            let all: Vec<Vec<f64>> = labels.iter().map(|l| l.to_vec()).collect();
            return Ok(Self {
                translation: weigh(&all)?,
                rotation: Vec::new(),
            });
        }
        let t: Vec<Vec<f64>> = labels.iter().map(|l| l[..3].to_vec()).collect();
        let q: Vec<Vec<f64>> = labels.iter().map(|l| l[3..].to_vec()).collect();
        Ok(Self {
            translation: weigh(&t)?,
            rotation: weigh(&q)?,
        })
    }
}

/// Why [`multitask_loss`] and [`pose_loss`] may panic on shapes.
const SHAPES: &str = "multi-task batches and weights are built consistent";

/// The multi-task loss of a batch.
///
/// # Panics
/// On inconsistent shapes (a bug: [`make_batch`](super::make_batch) and [`LabelWeights`] are
/// built consistent).
pub fn multitask_loss(
    model: &MultiTaskVgg,
    batch: MultiTaskBatch,
    loss: &MultiTaskLoss,
    weights: &LabelWeights,
) -> Tensor<1> {
    let out = model.forward(batch.rgb, batch.mask);
    let pose = pose_loss(
        [out.translation, out.quaternion],
        [batch.translation, batch.quaternion],
        loss,
        weights,
    );
    match out.mask_logits {
        Some(logits) if loss.lambda_mask > 0.0 => {
            let dice =
                soft_dice_loss(sigmoid(logits), batch.target_mask, loss.dice_smooth).expect(SHAPES);
            pose + dice.mul_scalar(loss.lambda_mask)
        }
        _ => pose,
    }
}

/// The pose part of [`multitask_loss`] for `[B, 3]` translations and
/// `[B, 4]` quaternions, predicted and true: `λ_T L_T + λ_R L_R` (the
/// joint per-axis loss has no λ).
///
/// # Panics
/// On inconsistent shapes (a bug: batches and [`LabelWeights`] are built
/// consistent).
pub fn pose_loss(
    [pred_t, pred_q]: [Tensor<2>; 2],
    [target_t, target_q]: [Tensor<2>; 2],
    loss: &MultiTaskLoss,
    weights: &LabelWeights,
) -> Tensor<1> {
    let b = pred_t.dims()[0] as f64;
    // Per-sample weighted squared errors; the plain MSE is the mean over
    // the components, the weighted one their weighted sum (Keras' `mse`
    // and the paper's Eq. 1), both averaged over the batch.
    let (wt, wq, scale_t, scale_q) = match (loss.weighting, loss.joint) {
        (AxisWeighting::Plain, _) => (vec![1.0; 3], vec![1.0; 4], 1.0 / 3.0, 0.25),
        (AxisWeighting::PerAxis | AxisWeighting::PerAxisSpread, true) => {
            let w = &weights.translation;
            assert_eq!(w.len(), 7, "{SHAPES}");
            (w[..3].to_vec(), w[3..].to_vec(), 1.0, 1.0)
        }
        (AxisWeighting::PerAxis | AxisWeighting::PerAxisSpread, false) => (
            weights.translation.clone(),
            weights.rotation.clone(),
            1.0,
            1.0,
        ),
    };
    let (wt, wq) = (AxisWeights { weights: wt }, AxisWeights { weights: wq });
    let per_sample =
        |pred, target, w: &AxisWeights| weighted_squared_errors(pred, target, w).expect(SHAPES);
    let lt = per_sample(pred_t, target_t, &wt)
        .sum()
        .mul_scalar(scale_t / b);
    let q = per_sample(pred_q.clone(), target_q.clone(), &wq);
    let q = if loss.quaternion_sign_invariant {
        q.min_pair(per_sample(pred_q, target_q.neg(), &wq))
    } else {
        q
    };
    let lr = q.sum().mul_scalar(scale_q / b);
    if loss.joint && loss.weighting != AxisWeighting::Plain {
        lt + lr
    } else {
        lt.mul_scalar(loss.lambda_translation) + lr.mul_scalar(loss.lambda_rotation)
    }
}
