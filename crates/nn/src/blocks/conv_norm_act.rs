//! Convolution → batch norm → activation, the basic unit of every backbone
//! and head (torchvision `Conv2dNormActivation`).

use crate::config::{ConfigError, ensure};
use crate::conv::{Conv2d, Conv2dConfig};
use crate::ops::{batch_norm, batch_norm_relu};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::{leaky_relu, relu, sigmoid};
use burn::tensor::{Device, Tensor};

/// An element-wise activation.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum Activation {
    /// `max(0, x)`.
    Relu,
    /// `x` for `x ≥ 0`, `slope·x` otherwise (PVNet uses 0.1).
    LeakyRelu {
        /// Negative slope.
        slope: f64,
    },
    /// `x·σ(x)` (EfficientNet).
    Silu,
    /// `σ(x)`.
    Sigmoid,
    /// No activation.
    Identity,
}

impl Activation {
    /// Applies the activation.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        match *self {
            Activation::Relu => relu(x),
            Activation::LeakyRelu { slope } => leaky_relu(x, slope),
            Activation::Silu => crate::ops::silu(x),
            Activation::Sigmoid => sigmoid(x),
            Activation::Identity => x,
        }
    }
}

/// A plain `k × k` convolution with bias and "same" zero padding `k / 2`
/// (odd `k`, stride 1): the attention and refinement blocks' convolutions.
pub fn conv_same(
    in_channels: usize,
    out_channels: usize,
    kernel: usize,
    device: &Device,
) -> Conv2d {
    let p = kernel / 2;
    Conv2dConfig::new([in_channels, out_channels], [kernel, kernel])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .init(device)
}

/// Configuration of [`ConvNormAct`].
#[derive(Config, Debug)]
pub struct ConvNormActConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Square kernel size.
    #[config(default = 3)]
    pub kernel_size: usize,
    /// Stride.
    #[config(default = 1)]
    pub stride: usize,
    /// Dilation.
    #[config(default = 1)]
    pub dilation: usize,
    /// Groups (`in_channels` for a depthwise convolution).
    #[config(default = 1)]
    pub groups: usize,
    /// Zero padding on each side; `None` = `dilation·(kernel_size − 1)/2`
    /// ("same" for odd kernels at stride 1, torchvision's default).
    #[config(default = "None")]
    pub padding: Option<usize>,
    /// Batch norm after the convolution (then the convolution has no bias).
    #[config(default = true)]
    pub norm: bool,
    /// Activation after the norm.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
}

impl ConvNormActConfig {
    /// Checks the configuration.
    ///
    /// # Errors
    /// On zero channels, zero kernel/stride/dilation/groups, an even kernel
    /// without explicit padding, or channels not divisible by `groups`.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.in_channels > 0 && self.out_channels > 0,
            "channels",
            "channels must be positive",
        )?;
        ensure(
            self.kernel_size > 0 && self.stride > 0 && self.dilation > 0 && self.groups > 0,
            "kernel_size",
            "kernel_size, stride, dilation and groups must be positive",
        )?;
        ensure(
            self.in_channels.is_multiple_of(self.groups)
                && self.out_channels.is_multiple_of(self.groups),
            "channels",
            format!(
                "channels ({} → {}) must be divisible by groups ({})",
                self.in_channels, self.out_channels, self.groups
            ),
        )?;
        ensure(
            self.padding.is_some() || !self.kernel_size.is_multiple_of(2),
            "padding",
            "an even kernel needs explicit padding",
        )?;
        Ok(())
    }

    /// Builds the block.
    pub fn init(&self, device: &Device) -> ConvNormAct {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("ConvNormAct"));
        let padding = self
            .padding
            .unwrap_or(self.dilation * (self.kernel_size - 1) / 2);
        let conv = Conv2dConfig::new([self.in_channels, self.out_channels], [self.kernel_size; 2])
            .with_stride([self.stride; 2])
            .with_dilation([self.dilation; 2])
            .with_groups(self.groups)
            .with_padding(PaddingConfig2d::Explicit(
                padding, padding, padding, padding,
            ))
            .with_bias(!self.norm)
            .init(device);
        let bn = self
            .norm
            .then(|| BatchNormConfig::new(self.out_channels).init(device));
        ConvNormAct {
            conv,
            bn,
            activation: self.activation,
        }
    }
}

/// Convolution, optional batch norm, activation.
#[derive(Module, Debug)]
pub struct ConvNormAct {
    /// The convolution (torch: `0` in a `Sequential`, `conv` here).
    pub conv: Conv2d,
    /// The batch norm, if configured.
    pub bn: Option<BatchNorm>,
    /// The activation.
    #[module(skip)]
    pub activation: Activation,
}

impl ConvNormAct {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output `[B, C_out, H', W']`, `H' = ⌊(H + 2p − d(k − 1) − 1)/s⌋ + 1`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = self.conv.forward(x);
        match (&self.bn, self.activation) {
            (Some(bn), Activation::Relu) => batch_norm_relu(bn, x),
            (Some(bn), activation) => activation.forward(batch_norm(bn, x)),
            (None, activation) => activation.forward(x),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fill_conv, test_device};
    use burn::tensor::{TensorData, Tolerance};

    // ---------------------------------------------------------------------
    // Shapes
    // ---------------------------------------------------------------------

    #[test]
    fn output_shape_with_stride_and_dilation() {
        let d = test_device();
        let b = ConvNormActConfig::new(3, 8).with_stride(2).init(&d);
        // ⌊(17 + 2 − 2 − 1)/2⌋ + 1 = 9, ⌊(19 + 2 − 2 − 1)/2⌋ + 1 = 10
        assert_eq!(
            b.forward(Tensor::zeros([2, 3, 17, 19], &d)).dims(),
            [2, 8, 9, 10]
        );
        let dil = ConvNormActConfig::new(4, 4)
            .with_dilation(2)
            .with_groups(4)
            .init(&d);
        assert_eq!(
            dil.forward(Tensor::zeros([1, 4, 11, 13], &d)).dims(),
            [1, 4, 11, 13]
        );
    }

    // ---------------------------------------------------------------------
    // Exact values
    // ---------------------------------------------------------------------

    #[test]
    fn constant_weights_give_the_hand_computed_map() {
        // 3×3 ones kernel, padding 1, on a 3×3 ones image: corners see 4
        // ones, edges 6, the centre 9. The fresh batch norm in inference
        // (no autodiff) divides by sqrt(running_var + ε) = sqrt(1 + 1e-5).
        let d = test_device();
        let mut b = ConvNormActConfig::new(1, 1).init(&d);
        fill_conv(&mut b.conv, 1.0, 0.0);
        let y = b.forward(Tensor::ones([1, 1, 3, 3], &d));
        let s = (1.0f32 + 1e-5).sqrt();
        let expected = TensorData::new(
            [4.0, 6.0, 4.0, 6.0, 9.0, 6.0, 4.0, 6.0, 4.0]
                .map(|v: f32| v / s)
                .to_vec(),
            [1, 1, 3, 3],
        );
        y.into_data()
            .assert_approx_eq::<f32>(&expected, Tolerance::rel_abs(1e-6, 1e-6));
    }

    #[test]
    fn activations_match_their_definitions() {
        let d = test_device();
        let x = Tensor::<1>::from_floats([-2.0, 0.0, 3.0], &d);
        let leaky = Activation::LeakyRelu { slope: 0.1 }.forward(x.clone());
        leaky.into_data().assert_approx_eq::<f32>(
            &TensorData::from([-0.2f32, 0.0, 3.0]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
        // SiLU(3) = 3·σ(3) = 3 / (1 + e^−3) = 2.857722
        let silu = Activation::Silu.forward(x.clone());
        silu.into_data().assert_approx_eq::<f32>(
            &TensorData::from([-0.238406f32, 0.0, 2.857722]),
            Tolerance::rel_abs(1e-5, 1e-6),
        );
        assert_eq!(
            Activation::Identity.forward(x.clone()).into_data(),
            x.into_data()
        );
    }

    // ---------------------------------------------------------------------
    // Config validation
    // ---------------------------------------------------------------------

    #[test]
    #[should_panic(expected = "ConvNormAct: an even kernel needs explicit padding")]
    fn even_kernel_without_padding_panics() {
        ConvNormActConfig::new(3, 8)
            .with_kernel_size(4)
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "ConvNormAct: channels (6 → 8) must be divisible by groups (4)")]
    fn groups_must_divide_channels() {
        ConvNormActConfig::new(6, 8)
            .with_groups(4)
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "ConvNormAct: channels must be positive")]
    fn zero_channels_panic() {
        ConvNormActConfig::new(0, 8).init(&test_device());
    }
}
