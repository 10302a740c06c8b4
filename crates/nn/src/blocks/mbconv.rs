//! The mobile inverted bottleneck of EfficientNet (Tan & Le, ICML 2019,
//! <https://arxiv.org/abs/1905.11946>; torchvision `MBConv`): 1×1 expansion,
//! depthwise k×k convolution, squeeze-excitation, 1×1 projection without
//! activation, and a residual connection when the shape is kept.
//!
//! **NOTE:** torchvision stores the four stages as `block.0 … block.3` of a
//! `Sequential`; the fields here are named `expand`, `depthwise`, `se`,
//! `project`, and the weight loader's remap table (nn-core issue, backbone
//! part) maps them. Stochastic depth on the residual branch is torchvision's
//! row mode ([`StochasticDepth`]).

use burn::config::Config;
use burn::module::Module;
use burn::tensor::{Device, Tensor};

use super::attention::{SqueezeExcitation, SqueezeExcitationConfig};
use super::conv_norm_act::{Activation, ConvNormAct, ConvNormActConfig};
use super::drop_path::StochasticDepth;
use crate::config::{ConfigError, ensure};

/// Configuration of [`MbConv`].
#[derive(Config, Debug)]
pub struct MbConvConfig {
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Expansion ratio (1 skips the expansion convolution). \[EXT\] EfficientNet: 1 or 6.
    #[config(default = 6)]
    pub expand_ratio: usize,
    /// Depthwise kernel (3 or 5 in EfficientNet).
    #[config(default = 3)]
    pub kernel_size: usize,
    /// Depthwise stride.
    #[config(default = 1)]
    pub stride: usize,
    /// Squeeze width as a fraction of the *input* channels. \[EXT\] 0.25.
    #[config(default = 0.25)]
    pub se_ratio: f64,
    /// Stochastic-depth probability of the residual branch (training only;
    /// ignored without a residual). \[EXT\] torchvision: `0.2·block/blocks`.
    #[config(default = 0.0)]
    pub drop_path: f64,
}

impl MbConvConfig {
    /// Channels after expansion.
    pub fn expanded_channels(&self) -> usize {
        self.in_channels * self.expand_ratio
    }

    /// Whether the block adds its input (stride 1 and equal channels).
    pub fn has_residual(&self) -> bool {
        self.stride == 1 && self.in_channels == self.out_channels
    }

    /// # Errors
    /// On zero channels or expansion, an even kernel, or a non-positive SE ratio.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.in_channels > 0 && self.out_channels > 0,
            "channels",
            "channels must be positive",
        )?;
        ensure(
            self.expand_ratio > 0,
            "expand_ratio",
            "expand_ratio must be positive",
        )?;
        ensure(
            !self.kernel_size.is_multiple_of(2),
            "kernel_size",
            "kernel_size must be odd",
        )?;
        ensure(
            self.se_ratio > 0.0 && self.se_ratio <= 1.0,
            "se_ratio",
            "se_ratio must be in (0, 1]",
        )?;
        Ok(())
    }

    /// Builds the block.
    pub fn init(&self, device: &Device) -> MbConv {
        self.validate().unwrap_or_else(|e| e.panic_in("MbConv"));
        let hidden = self.expanded_channels();
        let expand = (self.expand_ratio != 1).then(|| {
            ConvNormActConfig::new(self.in_channels, hidden)
                .with_kernel_size(1)
                .with_activation(Activation::Silu)
                .init(device)
        });
        let depthwise = ConvNormActConfig::new(hidden, hidden)
            .with_kernel_size(self.kernel_size)
            .with_stride(self.stride)
            .with_groups(hidden)
            .with_activation(Activation::Silu)
            .init(device);
        let squeeze = ((self.in_channels as f64 * self.se_ratio) as usize).max(1);
        let se = SqueezeExcitationConfig::new(hidden, squeeze)
            .with_activation(Activation::Silu)
            .init(device);
        let project = ConvNormActConfig::new(hidden, self.out_channels)
            .with_kernel_size(1)
            .with_activation(Activation::Identity)
            .init(device);
        MbConv {
            expand,
            depthwise,
            se,
            project,
            drop_path: StochasticDepth::new(self.drop_path),
            residual: self.has_residual(),
        }
    }
}

/// Mobile inverted bottleneck.
#[derive(Module, Debug)]
pub struct MbConv {
    /// 1×1 expansion (absent for `expand_ratio = 1`).
    pub expand: Option<ConvNormAct>,
    /// Depthwise convolution.
    pub depthwise: ConvNormAct,
    /// Squeeze-excitation.
    pub se: SqueezeExcitation,
    /// 1×1 projection, no activation.
    pub project: ConvNormAct,
    /// Stochastic depth on the residual branch.
    pub drop_path: StochasticDepth,
    /// Whether the input is added to the output.
    #[module(skip)]
    pub residual: bool,
}

impl MbConv {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output `[B, C_out, ⌈H/s⌉, ⌈W/s⌉]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let h = match &self.expand {
            Some(e) => e.forward(x.clone()),
            None => x.clone(),
        };
        let h = self
            .project
            .forward(self.se.forward(self.depthwise.forward(h)));
        if self.residual {
            self.drop_path.forward(h) + x
        } else {
            h
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fill_conv, test_device};

    #[test]
    fn shapes_and_residual_rule() {
        let d = test_device();
        let same = MbConvConfig::new(16, 16).init(&d);
        assert!(same.residual);
        assert_eq!(
            same.forward(Tensor::zeros([2, 16, 9, 9], &d)).dims(),
            [2, 16, 9, 9]
        );
        let down = MbConvConfig::new(16, 24)
            .with_stride(2)
            .with_kernel_size(5)
            .init(&d);
        assert!(!down.residual);
        assert_eq!(
            down.forward(Tensor::zeros([1, 16, 9, 10], &d)).dims(),
            [1, 24, 5, 5]
        );
        // expand_ratio 1 (EfficientNet's first stage) has no expansion conv;
        // SE squeeze = 0.25 · 32 = 8.
        let first = MbConvConfig::new(32, 16).with_expand_ratio(1).init(&d);
        assert!(first.expand.is_none());
        assert_eq!(first.se.fc1.weight.val().dims(), [8, 32, 1, 1]);
    }

    #[test]
    fn a_zero_projection_leaves_the_residual() {
        // With the projection weights at 0 its batch norm (inference, β = 0)
        // outputs 0, so a residual block returns its input exactly and a
        // strided one returns zeros.
        let d = test_device();
        let x = Tensor::<1>::from_floats([0.5, -1.0, 2.0, 3.0, -0.25, 1.5, 0.0, 4.0], &d)
            .reshape([1, 2, 2, 2]);
        let mut same = MbConvConfig::new(2, 2).init(&d);
        fill_conv(&mut same.project.conv, 0.0, 0.0);
        assert_eq!(same.forward(x.clone()).into_data(), x.clone().into_data());
        let mut down = MbConvConfig::new(2, 2).with_stride(2).init(&d);
        fill_conv(&mut down.project.conv, 0.0, 0.0);
        let y: f32 = down.forward(x).abs().max().into_scalar();
        assert_eq!(y, 0.0);
    }

    #[test]
    #[should_panic(expected = "MbConv: kernel_size must be odd")]
    fn even_kernel_panics() {
        MbConvConfig::new(8, 8)
            .with_kernel_size(4)
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "MbConv: se_ratio must be in (0, 1]")]
    fn bad_se_ratio_panics() {
        MbConvConfig::new(8, 8)
            .with_se_ratio(0.0)
            .init(&test_device());
    }
}
