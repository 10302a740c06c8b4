//! Stochastic depth (Huang et al., ECCV 2016, <https://arxiv.org/abs/1603.09382>),
//! torchvision's `StochasticDepth(mode="row")`: during training each sample's
//! residual branch is dropped with probability `p` and the kept ones are
//! scaled by `1/(1 − p)`; at inference it is the identity.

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
        if self.prob == 0.0 || !self.training.is_enabled() || !x.device().is_autodiff() {
            return x;
        }
        let mut shape = [1usize; D];
        shape[0] = x.dims()[0];
        let keep = 1.0 - self.prob;
        let mask = Tensor::<D>::random(shape, Distribution::Bernoulli(keep), &x.device());
        x * mask / keep
    }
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
    #[should_panic(expected = "StochasticDepth: prob must be in [0, 1), got 1")]
    fn prob_one_panics() {
        StochasticDepth::new(1.0);
    }
}
