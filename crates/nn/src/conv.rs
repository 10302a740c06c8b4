//! Convolution layers: burn's `Conv2d` and `Conv1d`, computed by
//! [`crate::ops::conv2d`].
//!
//! The configs and modules have burn-nn's fields, defaults, initialisation
//! and record layout (`weight`, `bias`), so checkpoints and key remapping
//! are unchanged; the configs build burn's module and take its parameters,
//! so initialisation is burn's. The difference is the
//! forward pass: on flex (`f32`) it runs posekit's convolution kernels and
//! backward step, which train several times faster than burn's fallback
//! there; elsewhere it is burn's convolution.
//!
//! `Conv1d` runs as a 2D convolution over a height-1 image, so the
//! PointNet streams' pointwise convolutions become one gemm per batch item.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{Initializer, PaddingConfig1d, PaddingConfig2d};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Tensor};

/// burn's `Same` padding: the total padding that makes the output
/// `ceil(size / stride)` long, split with the extra pixel at the end.
/// Like burn's, it does not account for dilation.
fn same_padding(kernel: usize, stride: usize, size: usize) -> (usize, usize) {
    let out = size.div_ceil(stride);
    let total = if out > 0 {
        ((out - 1) * stride + kernel).saturating_sub(size)
    } else {
        0
    };
    (total / 2, total - total / 2)
}

/// A ResNet's convolution: square kernel `k`, no bias, "same" padding
/// `dilation·(k − 1)/2`, Kaiming-normal initialisation over the fan-out
/// (torchvision's ResNets and DenseFusion's ResNet-18 initialise theirs so).
pub fn resnet_conv(
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    dilation: usize,
    device: &Device,
) -> Conv2d {
    let p = dilation * (k - 1) / 2;
    Conv2dConfig::new([cin, cout], [k, k])
        .with_stride([stride, stride])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
        .with_bias(false)
        .with_initializer(Initializer::KaimingNormal {
            gain: 2f64.sqrt(),
            fan_out_only: true,
        })
        .init(device)
}

/// Configuration of a [`Conv2d`] (burn-nn's `Conv2dConfig`, same fields and
/// defaults).
#[derive(Config, Debug)]
pub struct Conv2dConfig {
    /// Input and output channels.
    pub channels: [usize; 2],
    /// Kernel height and width.
    pub kernel_size: [usize; 2],
    /// Stride.
    #[config(default = "[1, 1]")]
    pub stride: [usize; 2],
    /// Spacing between kernel elements.
    #[config(default = "[1, 1]")]
    pub dilation: [usize; 2],
    /// Channel groups.
    #[config(default = "1")]
    pub groups: usize,
    /// Padding.
    #[config(default = "PaddingConfig2d::Valid")]
    pub padding: PaddingConfig2d,
    /// Whether the layer has a bias.
    #[config(default = true)]
    pub bias: bool,
    /// Initialisation of the weight and bias (burn's default: Kaiming
    /// uniform with gain 1/√3, PyTorch's).
    #[config(default = "Initializer::KaimingUniform{gain:1.0 / 3.0f64.sqrt(),fan_out_only:false}")]
    pub initializer: Initializer,
}

impl Conv2dConfig {
    /// Initialises the layer.
    ///
    /// # Panics
    /// When the channels do not divide into the groups (burn's check).
    pub fn init(&self, device: &Device) -> Conv2d {
        burn::nn::conv::Conv2dConfig::new(self.channels, self.kernel_size)
            .with_stride(self.stride)
            .with_dilation(self.dilation)
            .with_groups(self.groups)
            .with_padding(self.padding.clone())
            .with_bias(self.bias)
            .with_initializer(self.initializer.clone())
            .init(device)
            .into()
    }
}

/// A 2D convolution; see the [module docs](self).
#[derive(Module, Debug)]
pub struct Conv2d {
    /// `[channels_out, channels_in / groups, kernel_h, kernel_w]`.
    pub weight: Param<Tensor<4>>,
    /// `[channels_out]`.
    pub bias: Option<Param<Tensor<1>>>,
    /// Stride.
    pub stride: [usize; 2],
    /// Kernel height and width.
    pub kernel_size: [usize; 2],
    /// Spacing between kernel elements.
    pub dilation: [usize; 2],
    /// Channel groups.
    pub groups: usize,
    /// Padding.
    #[module(skip)]
    pub padding: PaddingConfig2d,
}

impl From<burn::nn::conv::Conv2d> for Conv2d {
    fn from(c: burn::nn::conv::Conv2d) -> Self {
        Self {
            weight: c.weight,
            bias: c.bias,
            stride: c.stride,
            kernel_size: c.kernel_size,
            dilation: c.dilation,
            groups: c.groups,
            padding: c.padding,
        }
    }
}

impl Conv2d {
    /// The padding as `((top, bottom), (left, right))` for an input of
    /// `height × width`.
    pub fn padding_pairs(&self, height: usize, width: usize) -> [(usize, usize); 2] {
        match &self.padding {
            PaddingConfig2d::Valid => [(0, 0), (0, 0)],
            PaddingConfig2d::Same => [
                same_padding(self.kernel_size[0], self.stride[0], height),
                same_padding(self.kernel_size[1], self.stride[1], width),
            ],
            PaddingConfig2d::Explicit(top, left, bottom, right) => {
                [(*top, *bottom), (*left, *right)]
            }
        }
    }

    /// Applies the convolution.
    ///
    /// # Shapes
    /// - input: `[batch, channels_in, height, width]`
    /// - output: `[batch, channels_out, height_out, width_out]`
    pub fn forward(&self, input: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = input.dims();
        let options = ConvOptions::new_with_padding(
            self.stride,
            self.padding_pairs(h, w),
            self.dilation,
            self.groups,
        );
        crate::ops::conv2d(
            input,
            self.weight.val(),
            self.bias.as_ref().map(|b| b.val()),
            options,
        )
    }
}

/// Configuration of a [`Conv1d`] (burn-nn's `Conv1dConfig`, same fields and
/// defaults).
#[derive(Config, Debug)]
pub struct Conv1dConfig {
    /// Input channels.
    pub channels_in: usize,
    /// Output channels.
    pub channels_out: usize,
    /// Kernel length.
    pub kernel_size: usize,
    /// Stride.
    #[config(default = "1")]
    pub stride: usize,
    /// Spacing between kernel elements.
    #[config(default = "1")]
    pub dilation: usize,
    /// Channel groups.
    #[config(default = "1")]
    pub groups: usize,
    /// Padding.
    #[config(default = "PaddingConfig1d::Valid")]
    pub padding: PaddingConfig1d,
    /// Whether the layer has a bias.
    #[config(default = true)]
    pub bias: bool,
    /// Initialisation of the weight and bias (burn's default).
    #[config(default = "Initializer::KaimingUniform{gain:1.0 / 3.0f64.sqrt(),fan_out_only:false}")]
    pub initializer: Initializer,
}

impl Conv1dConfig {
    /// Initialises the layer.
    ///
    /// # Panics
    /// When the channels do not divide into the groups (burn's check).
    pub fn init(&self, device: &Device) -> Conv1d {
        burn::nn::conv::Conv1dConfig::new(self.channels_in, self.channels_out, self.kernel_size)
            .with_stride(self.stride)
            .with_dilation(self.dilation)
            .with_groups(self.groups)
            .with_padding(self.padding.clone())
            .with_bias(self.bias)
            .with_initializer(self.initializer.clone())
            .init(device)
            .into()
    }
}

/// A 1D convolution; see the [module docs](self).
#[derive(Module, Debug)]
pub struct Conv1d {
    /// `[channels_out, channels_in / groups, kernel]`.
    pub weight: Param<Tensor<3>>,
    /// `[channels_out]`.
    pub bias: Option<Param<Tensor<1>>>,
    /// Stride.
    pub stride: usize,
    /// Kernel length.
    pub kernel_size: usize,
    /// Spacing between kernel elements.
    pub dilation: usize,
    /// Channel groups.
    pub groups: usize,
    /// Padding.
    #[module(skip)]
    pub padding: PaddingConfig1d,
}

impl From<burn::nn::conv::Conv1d> for Conv1d {
    fn from(c: burn::nn::conv::Conv1d) -> Self {
        Self {
            weight: c.weight,
            bias: c.bias,
            stride: c.stride,
            kernel_size: c.kernel_size,
            dilation: c.dilation,
            groups: c.groups,
            padding: c.padding,
        }
    }
}

impl Conv1d {
    /// Applies the convolution.
    ///
    /// # Shapes
    /// - input: `[batch, channels_in, length]`
    /// - output: `[batch, channels_out, length_out]`
    pub fn forward(&self, input: Tensor<3>) -> Tensor<3> {
        let [b, c, n] = input.dims();
        let pad = match &self.padding {
            PaddingConfig1d::Valid => (0, 0),
            PaddingConfig1d::Same => same_padding(self.kernel_size, self.stride, n),
            PaddingConfig1d::Explicit(left, right) => (*left, *right),
        };
        let options = ConvOptions::new_with_padding(
            [1, self.stride],
            [(0, 0), pad],
            [1, self.dilation],
            self.groups,
        );
        let [o, cg, k] = self.weight.dims();
        let y = crate::ops::conv2d(
            input.reshape([b, c, 1, n]),
            self.weight.val().reshape([o, cg, 1, k]),
            self.bias.as_ref().map(|b| b.val()),
            options,
        );
        let [_, _, _, m] = y.dims();
        y.reshape([b, o, m])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::{Distribution, TensorData};

    /// `crate::testing::test_device`, which imports this module.
    fn test_device() -> Device {
        Device::flex()
    }

    fn max_diff(a: TensorData, b: TensorData) -> f32 {
        let (a, b) = (
            a.try_to_vec::<f32>().unwrap(),
            b.try_to_vec::<f32>().unwrap(),
        );
        assert_eq!(a.len(), b.len());
        a.iter().zip(&b).fold(0.0, |m, (x, y)| m.max((x - y).abs()))
    }

    #[test]
    fn conv2d_equals_burns_layer() {
        let device = test_device();
        for padding in [
            PaddingConfig2d::Valid,
            PaddingConfig2d::Same,
            PaddingConfig2d::Explicit(2, 0, 1, 3),
        ] {
            let ours = Conv2dConfig::new([4, 6], [3, 2])
                .with_stride([2, 1])
                .with_padding(padding.clone())
                .init(&device);
            let mut theirs = burn::nn::conv::Conv2dConfig::new([4, 6], [3, 2])
                .with_stride([2, 1])
                .with_padding(padding)
                .init(&device);
            theirs.weight = ours.weight.clone();
            theirs.bias = ours.bias.clone();
            let x = Tensor::<4>::random([2, 4, 9, 8], Distribution::Normal(0.0, 1.0), &device);
            let (a, b) = (ours.forward(x.clone()), theirs.forward(x));
            assert_eq!(a.dims(), b.dims());
            assert!(max_diff(a.into_data(), b.into_data()) < 1e-5);
        }
    }

    #[test]
    fn conv1d_equals_burns_layer() {
        let device = test_device();
        for (k, padding, stride) in [
            (1, PaddingConfig1d::Valid, 1),
            (3, PaddingConfig1d::Same, 1),
            (4, PaddingConfig1d::Explicit(1, 2), 2),
        ] {
            let ours = Conv1dConfig::new(5, 7, k)
                .with_padding(padding.clone())
                .with_stride(stride)
                .init(&device);
            let mut theirs = burn::nn::conv::Conv1dConfig::new(5, 7, k)
                .with_padding(padding)
                .with_stride(stride)
                .init(&device);
            theirs.weight = ours.weight.clone();
            theirs.bias = ours.bias.clone();
            let x = Tensor::<3>::random([3, 5, 11], Distribution::Normal(0.0, 1.0), &device);
            let (a, b) = (ours.forward(x.clone()), theirs.forward(x));
            assert_eq!(a.dims(), b.dims());
            assert!(max_diff(a.into_data(), b.into_data()) < 1e-5);
        }
    }

    #[test]
    fn record_paths_match_burns_layer() {
        // The same parameter paths, so checkpoints and torch key maps work
        // unchanged.
        let device = test_device();
        let ours = Conv2dConfig::new([2, 3], [3, 3]).init(&device);
        let theirs = burn::nn::conv::Conv2dConfig::new([2, 3], [3, 3]).init(&device);
        let shapes = |m: Vec<(String, Vec<usize>)>| m;
        assert_eq!(
            shapes(crate::weights::parameter_shapes(&ours)),
            shapes(crate::weights::parameter_shapes(&theirs))
        );
    }
}
