//! Structured dropout: stochastic depth (Huang et al., ECCV 2016,
//! <https://arxiv.org/abs/1603.09382>), torchvision's
//! `StochasticDepth(mode="row")`, drops a whole sample's residual branch;
//! channel dropout (Tompson et al., CVPR 2015,
//! <https://arxiv.org/abs/1411.4280>), torch's `Dropout2d`, drops whole
//! feature maps (DenseFusion's colour stream). Both drop with probability `p`
//! during training and scale what they keep by `1/(1 − p)`; at inference
//! they are the identity.

use burn::module::{Flag, Module, Param};
use burn::tensor::{Distribution, Tensor};

/// Per-sample residual-branch dropout.
#[derive(Module, Debug)]
pub struct StochasticDepth {
    /// Drop probability in `[0, 1)`.
    #[module(skip)]
    pub prob: f64,
    /// Whether to behave as during training (as burn's `Dropout`: only on an
    /// autodiff device, and not when the layer is frozen).
    pub training: Param<Flag>,
}

impl StochasticDepth {
    /// A layer with drop probability `prob`.
    ///
    /// # Panics
    /// If `prob` is outside `[0, 1)`.
    pub fn new(prob: f64) -> Self {
        assert!(
            (0.0..1.0).contains(&prob),
            "StochasticDepth: prob must be in [0, 1), got {prob}"
        );
        StochasticDepth {
            prob,
            training: Param::from_bool(true),
        }
    }

    /// # Shapes
    /// - input and output `[B, …]`
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        drop_blocks(x, self.prob, &self.training, 1)
    }
}

/// Whole-channel dropout (torch `Dropout2d` on `[B, C, H, W]`): during
/// training each `(sample, channel)` map is zeroed with probability `prob`.
#[derive(Module, Debug)]
pub struct ChannelDropout {
    /// Drop probability in `[0, 1)`.
    #[module(skip)]
    pub prob: f64,
    /// Whether to behave as during training (only on an autodiff device,
    /// and not when the layer is frozen).
    pub training: Param<Flag>,
}

impl ChannelDropout {
    /// A layer with drop probability `prob`.
    ///
    /// # Panics
    /// If `prob` is outside `[0, 1)`.
    pub fn new(prob: f64) -> Self {
        assert!(
            (0.0..1.0).contains(&prob),
            "ChannelDropout: prob must be in [0, 1), got {prob}"
        );
        ChannelDropout {
            prob,
            training: Param::from_bool(true),
        }
    }

    /// # Shapes
    /// - input and output `[B, C, …]` (rank ≥ 2)
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        drop_blocks(x, self.prob, &self.training, 2)
    }
}

/// Zeroes blocks of `x` that share its first `leading` axes, each with
/// probability `prob`, scaling the rest by `1/(1 − prob)`; the identity
/// outside training.
fn drop_blocks<const D: usize>(
    x: Tensor<D>,
    prob: f64,
    training: &Param<Flag>,
    leading: usize,
) -> Tensor<D> {
    if prob == 0.0 || !training.is_enabled() || !x.device().is_autodiff() {
        return x;
    }
    let dims = x.dims();
    let mut shape = [1usize; D];
    shape[..leading].copy_from_slice(&dims[..leading]);
    let keep = 1.0 - prob;
    let mask = Tensor::<D>::random(shape, Distribution::Bernoulli(keep), &x.device());
    x * mask / keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::test_device;

    #[test]
    fn identity_at_inference_and_row_drop_in_training() {
        let d = test_device();
        let x = Tensor::<4>::ones([64, 2, 3, 3], &d);
        let sd = StochasticDepth::new(0.5);
        assert_eq!(sd.forward(x.clone()).into_data(), x.clone().into_data());
        // On an autodiff device each sample is either all 0 or all 2.
        let ad = d.clone().autodiff();
        let y = sd.forward(Tensor::<4>::ones([64, 2, 3, 3], &ad));
        let per_sample: Vec<f32> = y
            .clone()
            .sum_dim(3)
            .sum_dim(2)
            .sum_dim(1)
            .into_data()
            .try_into_vec()
            .unwrap();
        for s in &per_sample {
            assert!(*s == 0.0 || *s == 36.0, "sample sum {s}");
        }
        let kept = per_sample.iter().filter(|s| **s > 0.0).count();
        // Binomial(64, 0.5): P(kept ∉ [16, 48]) < 1e-4.
        assert!((16..=48).contains(&kept), "kept {kept} of 64");
    }

    #[test]
    fn channel_dropout_zeroes_whole_maps_in_training_only() {
        let d = test_device();
        let drop = ChannelDropout::new(0.5);
        let x = Tensor::<4>::ones([8, 16, 3, 3], &d);
        assert_eq!(drop.forward(x.clone()).into_data(), x.into_data());
        let ad = d.clone().autodiff();
        let y = drop.forward(Tensor::<4>::ones([8, 16, 3, 3], &ad));
        // Every (sample, channel) map is all 0 or all 2 (kept, scaled by
        // 1/(1 − 0.5)): its sum over the 9 pixels is 0 or 18.
        let maps: Vec<f32> = y.sum_dim(3).sum_dim(2).into_data().try_into_vec().unwrap();
        assert_eq!(maps.len(), 8 * 16);
        for s in &maps {
            assert!(*s == 0.0 || *s == 18.0, "map sum {s}");
        }
        let kept = maps.iter().filter(|s| **s > 0.0).count();
        // Binomial(128, 0.5): P(kept ∉ [40, 88]) < 1e-5. Maps are dropped
        // independently, not per sample: some sample has both kinds.
        assert!((40..=88).contains(&kept), "kept {kept} of 128");
        assert!(
            maps.chunks(16)
                .any(|row| row.contains(&0.0) && row.iter().any(|s| *s > 0.0))
        );
    }

    #[test]
    #[should_panic(expected = "StochasticDepth: prob must be in [0, 1), got 1")]
    fn prob_one_panics() {
        StochasticDepth::new(1.0);
    }
}
