//! Pyramid pooling module (Zhao et al., PSPNet, CVPR 2017,
//! <https://arxiv.org/abs/1612.01105>; bins 1, 2, 3, 6), as in the UAV
//! system's colour stream (the UAV-system paper).
//!
//! Each bin: adaptive average pooling to `b × b`, 1×1 ConvNormAct to
//! `in_channels / len(bins)` channels, bilinear upsampling back to the input
//! size; the input and the upsampled maps are concatenated and fused by a
//! 3×3 ConvNormAct to `out_channels`.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::module::adaptive_avg_pool2d;

use super::decoder::{ResizeMode, resize};
use burn::tensor::{Device, Tensor};

use super::conv_norm_act::{ConvNormAct, ConvNormActConfig};
use crate::config::{ConfigError, ensure};

/// Configuration of [`Ppm`].
#[derive(Config, Debug)]
pub struct PpmConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels of the fusion convolution.
    pub out_channels: usize,
    /// Pooling bins. \[PAPER\] PSPNet: 1, 2, 3, 6.
    #[config(default = "vec![1, 2, 3, 6]")]
    pub bins: Vec<usize>,
}

impl PpmConfig {
    /// Channels of each pooled branch: `in_channels / len(bins)`.
    pub fn branch_channels(&self) -> usize {
        self.in_channels / self.bins.len().max(1)
    }

    /// # Errors
    /// On no bins, a zero bin, or fewer input channels than bins.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(!self.bins.is_empty(), "bins", "at least one bin is needed")?;
        ensure(
            self.bins.iter().all(|&b| b > 0),
            "bins",
            "bins must be positive",
        )?;
        ensure(
            self.in_channels >= self.bins.len(),
            "in_channels",
            format!(
                "in_channels ({}) must be at least the number of bins ({})",
                self.in_channels,
                self.bins.len()
            ),
        )?;
        ensure(
            self.out_channels > 0,
            "out_channels",
            "out_channels must be positive",
        )?;
        Ok(())
    }

    /// Builds the module.
    pub fn init(&self, device: &Device) -> Ppm {
        self.validate().unwrap_or_else(|e| e.panic_in("Ppm"));
        let c = self.branch_channels();
        let stages = self
            .bins
            .iter()
            .map(|_| {
                ConvNormActConfig::new(self.in_channels, c)
                    .with_kernel_size(1)
                    .init(device)
            })
            .collect();
        let fuse_in = self.in_channels + c * self.bins.len();
        let bottleneck = ConvNormActConfig::new(fuse_in, self.out_channels).init(device);
        Ppm {
            stages,
            bottleneck,
            bins: self.bins.clone(),
        }
    }
}

/// Pyramid pooling.
#[derive(Module, Debug)]
pub struct Ppm {
    /// One 1×1 ConvNormAct per bin.
    pub stages: Vec<ConvNormAct>,
    /// The 3×3 fusion ConvNormAct.
    pub bottleneck: ConvNormAct,
    /// Pooling bins.
    #[module(skip)]
    pub bins: Vec<usize>,
}

impl Ppm {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output `[B, C_out, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        let mut maps = vec![x.clone()];
        for (stage, &bin) in self.stages.iter().zip(&self.bins) {
            let pooled = stage.forward(adaptive_avg_pool2d(x.clone(), [bin, bin])); // [B, C/n, bin, bin]
            maps.push(resize(pooled, [h, w], ResizeMode::BilinearAlignCorners)); // [B, C/n, H, W]
        }
        self.bottleneck.forward(Tensor::cat(maps, 1))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::test_device;

    #[test]
    fn output_keeps_the_spatial_size_even_below_the_largest_bin() {
        let d = test_device();
        let ppm = PpmConfig::new(8, 16).init(&d);
        assert_eq!(ppm.stages.len(), 4);
        assert_eq!(
            ppm.forward(Tensor::zeros([2, 8, 12, 12], &d)).dims(),
            [2, 16, 12, 12]
        );
        // 4 × 5 is smaller than the 6 × 6 bin: pooled up, then resized down.
        assert_eq!(
            ppm.forward(Tensor::zeros([1, 8, 4, 5], &d)).dims(),
            [1, 16, 4, 5]
        );
    }

    #[test]
    fn a_constant_input_gives_a_spatially_constant_interior() {
        // Every pooled branch of a constant map is constant, so away from
        // the 3×3 fusion convolution's zero padding the output is constant.
        let d = test_device();
        let ppm = PpmConfig::new(8, 4).init(&d);
        let y = ppm.forward(Tensor::ones([1, 8, 10, 10], &d));
        let interior = y.slice([0..1, 0..4, 1..9, 1..9]);
        let spread = interior.clone().max_dim(3).max_dim(2) - interior.min_dim(3).min_dim(2);
        let max_spread: f32 = spread.max().into_scalar();
        assert!(max_spread < 1e-5, "{max_spread}");
    }

    #[test]
    #[should_panic(expected = "Ppm: in_channels (3) must be at least the number of bins (4)")]
    fn too_few_channels_panic() {
        PpmConfig::new(3, 8).init(&test_device());
    }

    #[test]
    #[should_panic(expected = "Ppm: bins must be positive")]
    fn zero_bin_panics() {
        PpmConfig::new(8, 8)
            .with_bins(vec![1, 0])
            .init(&test_device());
    }
}
