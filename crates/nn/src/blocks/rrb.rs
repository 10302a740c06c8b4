//! Refinement residual block (Yu et al., DFN, CVPR 2018,
//! <https://arxiv.org/abs/1804.09337>): a 1×1 convolution to unify the
//! channels, then a residual branch 3×3 conv → BN → ReLU → 3×3 conv added
//! back, then ReLU.

use crate::conv::Conv2d;
use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

use super::conv_norm_act::{ConvNormAct, ConvNormActConfig, conv_same};
use crate::config::{ConfigError, ensure};

/// Configuration of [`Rrb`].
#[derive(Config, Debug)]
pub struct RrbConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
}

impl RrbConfig {
    /// # Errors
    /// On zero channels.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.in_channels > 0 && self.out_channels > 0,
            "channels",
            "channels must be positive",
        )?;
        Ok(())
    }

    /// Builds the block.
    pub fn init(&self, device: &Device) -> Rrb {
        self.validate().unwrap_or_else(|e| e.panic_in("Rrb"));
        Rrb {
            conv1x1: conv_same(self.in_channels, self.out_channels, 1, device),
            conv_bn_relu: ConvNormActConfig::new(self.out_channels, self.out_channels).init(device),
            conv3x3: conv_same(self.out_channels, self.out_channels, 3, device),
        }
    }
}

/// Refinement residual block.
#[derive(Module, Debug)]
pub struct Rrb {
    /// Channel unification.
    pub conv1x1: Conv2d,
    /// First residual convolution with BN and ReLU.
    pub conv_bn_relu: ConvNormAct,
    /// Second residual convolution.
    pub conv3x3: Conv2d,
}

impl Rrb {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output `[B, C_out, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = self.conv1x1.forward(x);
        let residual = self.conv3x3.forward(self.conv_bn_relu.forward(x.clone()));
        relu(x + residual)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fill_conv, test_device};
    use burn::tensor::{TensorData, Tolerance};

    #[test]
    fn output_shape() {
        let d = test_device();
        let rrb = RrbConfig::new(6, 4).init(&d);
        assert_eq!(
            rrb.forward(Tensor::zeros([2, 6, 7, 9], &d)).dims(),
            [2, 4, 7, 9]
        );
    }

    #[test]
    fn zero_residual_leaves_relu_of_the_unified_channels() {
        // conv1x1 with ones and bias 0.5 sums the two input channels and adds
        // 0.5; a zero second residual convolution adds nothing; ReLU clips.
        // Inputs (channel 0, channel 1) per pixel: (1, 2), (−3, 0), (0.25, 0.25), (−1, −1)
        // → 3.5, −2.5 → 0, 1.0, −1.5 → 0.
        let d = test_device();
        let mut rrb = RrbConfig::new(2, 1).init(&d);
        fill_conv(&mut rrb.conv1x1, 1.0, 0.5);
        fill_conv(&mut rrb.conv3x3, 0.0, 0.0);
        let x = Tensor::<1>::from_floats([1.0, -3.0, 0.25, -1.0, 2.0, 0.0, 0.25, -1.0], &d)
            .reshape([1, 2, 2, 2]);
        let y = rrb.forward(x);
        y.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![3.5f32, 0.0, 1.0, 0.0], [1, 1, 2, 2]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
    }

    #[test]
    #[should_panic(expected = "Rrb: channels must be positive")]
    fn zero_channels_panic() {
        RrbConfig::new(0, 4).init(&test_device());
    }
}
