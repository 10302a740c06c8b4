use burn::tensor::Tensor;
use posekit_models::KeypointVoting;
use posekit_models::keypoint_voting::KeypointVotingOutput;
use posekit_nn::losses::{
    CrossEntropy2dConfig, VectorFieldNorm, cross_entropy_2d, vector_field_loss, voting_loss_dense,
};
use serde::{Deserialize, Serialize};

use super::data::KeypointBatch;
use crate::tasks::common::{ClassWeighting, LossTermGradient, term_gradients};

/// The loss weights of Eq. (7) and their schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointLossConfig {
    /// λ₁, the cross-entropy's weight. \[PAPER\] 1.
    pub lambda_seg: f64,
    /// λ₂ at the first epoch. \[PAPER\] 1e-3.
    pub lambda_pv_start: f64,
    /// λ₂'s factor per epoch. \[PAPER\] 1.1.
    pub lambda_pv_growth: f64,
    /// λ₂'s ceiling. \[PAPER\] 1e-2.
    pub lambda_pv_max: f64,
    /// Use the distance-regularised voting loss (`false`: PVNet's loss,
    /// the ablation).
    pub voting_loss: bool,
    /// How the vector loss compares vectors. \[VAGUE\]; spec: per
    /// component.
    pub vector_norm: VectorFieldNorm,
    /// Smooth-L1 β of both vector terms. \[EXT\] 1.
    pub beta: f64,
    /// How the vector and voting terms are reduced. \[VAGUE\]; posekit:
    /// the paper's sums over keypoints, normalised by the mask pixels.
    pub reduction: VectorLossReduction,
    /// Class weights of the cross-entropy, computed once from the training
    /// frames. \[PAPER\] none (`uniform`); `cpu_tiny`: median frequency, as
    /// the segmentation U-Net's (on these frames 96 % of the pixels are
    /// background, and a short run with the plain cross-entropy labels
    /// every pixel background).
    pub class_weighting: ClassWeighting,
}

impl Default for KeypointLossConfig {
    fn default() -> Self {
        Self {
            lambda_seg: 1.0,
            lambda_pv_start: 1e-3,
            lambda_pv_growth: 1.1,
            lambda_pv_max: 1e-2,
            voting_loss: true,
            vector_norm: VectorFieldNorm::PerComponent,
            beta: 1.0,
            reduction: VectorLossReduction::SumOverKeypoints,
            class_weighting: ClassWeighting::Uniform,
        }
    }
}

/// The reduction of the vector-field and voting terms over keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VectorLossReduction {
    /// Eqs. (3) and (5) as written: summed over the keypoints (and, per
    /// component, over `x` and `y`), averaged over the mask pixels .
    SumOverKeypoints,
    /// clean-pvnet's: also averaged over the keypoints (and components), so
    /// the vector term is `2K` times smaller than
    /// [`VectorLossReduction::SumOverKeypoints`] (`K` times for the voting
    /// term and for [`VectorFieldNorm::L2`]).
    MeanOverKeypoints,
}

impl VectorLossReduction {
    /// The factors that turn the per-term means of
    /// `posekit_nn::losses::vector_field_loss` and `voting_loss_dense` into
    /// this reduction, for `k` keypoints: (vector term, voting term).
    pub fn factors(self, k: usize, norm: VectorFieldNorm) -> (f64, f64) {
        match self {
            VectorLossReduction::MeanOverKeypoints => (1.0, 1.0),
            VectorLossReduction::SumOverKeypoints => {
                let terms = match norm {
                    VectorFieldNorm::PerComponent => 2 * k,
                    VectorFieldNorm::L2 => k,
                };
                (terms as f64, k as f64)
            }
        }
    }
}

impl KeypointLossConfig {
    /// λ₂ after `epochs_done` epochs.
    pub fn lambda_pv(&self, epochs_done: usize) -> f64 {
        (self.lambda_pv_start * self.lambda_pv_growth.powi(epochs_done as i32))
            .min(self.lambda_pv_max)
    }
}

/// The terms of the loss of a batch.
#[derive(Debug, Clone)]
pub struct KeypointLoss {
    /// The weighted sum.
    pub total: Tensor<1>,
    /// Cross-entropy.
    pub seg: Tensor<1>,
    /// Vector-field loss (reduced as the config says).
    pub vector: Tensor<1>,
    /// Voting loss (reduced as the config says, before λ₂; zero when off).
    pub voting: Tensor<1>,
}

/// Eq. (7) on a batch, with λ₂ = `lambda_pv` and the cross-entropy's
/// class weights `weights` (empty: none).
pub fn keypoint_loss(
    model: &KeypointVoting,
    batch: KeypointBatch,
    config: &KeypointLossConfig,
    lambda_pv: f64,
    weights: &[f32],
) -> KeypointLoss {
    let out = model.forward(batch.rgb.clone());
    loss_of_outputs(out, batch, config, lambda_pv, weights)
}

/// [`keypoint_loss`] of the network's outputs `out` on `batch`.
fn loss_of_outputs(
    out: KeypointVotingOutput,
    batch: KeypointBatch,
    config: &KeypointLossConfig,
    lambda_pv: f64,
    weights: &[f32],
) -> KeypointLoss {
    const CONSISTENT: &str = "keypoint batches are built consistent with the network";
    let ce = CrossEntropy2dConfig::new()
        .with_class_weights((!weights.is_empty()).then(|| weights.to_vec()));
    let seg = cross_entropy_2d(out.seg, batch.labels, &ce).expect(CONSISTENT);
    let pred = out.vectors.gather(1, batch.channels);
    let (vector_factor, voting_factor) = config
        .reduction
        .factors(pred.dims()[1] / 2, config.vector_norm);
    let vector = vector_field_loss(
        pred.clone(),
        batch.directions,
        batch.mask.clone(),
        config.vector_norm,
        config.beta,
    )
    .expect(CONSISTENT)
    .mul_scalar(vector_factor);
    let voting = if config.voting_loss {
        voting_loss_dense(pred, batch.keypoints, batch.mask, 1e-6, config.beta)
            .expect(CONSISTENT)
            .mul_scalar(voting_factor)
    } else {
        vector.zeros_like()
    };
    let total = seg.clone().mul_scalar(config.lambda_seg)
        + vector.clone()
        + voting.clone().mul_scalar(lambda_pv);
    KeypointLoss {
        total,
        seg,
        vector,
        voting,
    }
}

/// Each weighted term of [`keypoint_loss`] on `batch` and the norm of its
/// gradient on the shared feature map, so the balance the loss strikes can
/// be read off. `model` must be on an autodiff device (its own weights
/// receive no gradient: the features are a leaf).
pub fn loss_term_gradients(
    model: &KeypointVoting,
    batch: KeypointBatch,
    config: &KeypointLossConfig,
    lambda_pv: f64,
    weights: &[f32],
) -> Vec<LossTermGradient> {
    let features = model.features(batch.rgb.clone()).detach();
    let terms = term_gradients(features, &["seg", "vector", "voting"], |leaf, term| {
        let loss = loss_of_outputs(model.heads(leaf), batch.clone(), config, lambda_pv, weights);
        Ok::<_, std::convert::Infallible>(match term {
            "seg" => (loss.seg.mul_scalar(config.lambda_seg), true),
            "vector" => (loss.vector, true),
            // The voting term switched off is a constant: no gradient.
            _ => (loss.voting.mul_scalar(lambda_pv), config.voting_loss),
        })
    });
    match terms {
        Ok(terms) => terms,
        Err(never) => match never {},
    }
}
