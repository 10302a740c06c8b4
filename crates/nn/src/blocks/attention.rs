//! Attention blocks: CBAM (Woo et al., ECCV 2018,
//! <https://arxiv.org/abs/1807.06521>) and squeeze-and-excitation (Hu et
//! al., CVPR 2018, <https://arxiv.org/abs/1709.01507>; torchvision
//! `SqueezeExcitation` naming `fc1`, `fc2`).

use crate::conv::{Conv1d, Conv1dConfig, Conv2d, Conv2dConfig};
use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::{Device, Tensor};

use super::conv_norm_act::{Activation, conv_same};
use crate::config::{ConfigError, ensure};

/// Configuration of [`Cbam`].
#[derive(Config, Debug)]
pub struct CbamConfig {
    /// Channels.
    pub channels: usize,
    /// Reduction of the shared MLP. \[PAPER\] CBAM: 16.
    #[config(default = 16)]
    pub reduction: usize,
    /// Spatial-attention kernel. \[PAPER\] CBAM: 7.
    #[config(default = 7)]
    pub spatial_kernel: usize,
}

impl CbamConfig {
    /// Hidden width of the shared MLP: `max(1, channels / reduction)`.
    pub fn hidden(&self) -> usize {
        (self.channels / self.reduction.max(1)).max(1)
    }

    /// # Errors
    /// On zero channels or reduction, or an even spatial kernel.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(self.channels > 0, "channels", "channels must be positive")?;
        ensure(
            self.reduction > 0,
            "reduction",
            "reduction must be positive",
        )?;
        ensure(
            self.spatial_kernel % 2 == 1,
            "spatial_kernel",
            "spatial_kernel must be odd",
        )?;
        Ok(())
    }

    /// Builds the block.
    pub fn init(&self, device: &Device) -> Cbam {
        self.validate().unwrap_or_else(|e| e.panic_in("Cbam"));
        let (c, h, k) = (self.channels, self.hidden(), self.spatial_kernel);
        Cbam {
            mlp1: Conv2dConfig::new([c, h], [1, 1]).init(device),
            mlp2: Conv2dConfig::new([h, c], [1, 1]).init(device),
            spatial: conv_same(2, 1, k, device),
        }
    }
}

/// Channel then spatial attention.
#[derive(Module, Debug)]
pub struct Cbam {
    /// Shared MLP, first layer (1×1 conv).
    pub mlp1: Conv2d,
    /// Shared MLP, second layer.
    pub mlp2: Conv2d,
    /// Spatial attention convolution over [mean, max] of the channels.
    pub spatial: Conv2d,
}

impl Cbam {
    /// The channel attention weights `σ(MLP(avg) + MLP(max))`, `[B, C, 1, 1]`.
    pub fn channel_attention(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = x.dims();
        let avg = x.clone().mean_dim(3).mean_dim(2); // [B, C, 1, 1]
        let max = x.reshape([b, c, h * w]).max_dim(2).reshape([b, c, 1, 1]);
        let mlp = |t| self.mlp2.forward(relu(self.mlp1.forward(t)));
        sigmoid(mlp(avg) + mlp(max))
    }

    /// The spatial attention weights `σ(conv([mean_c, max_c]))`, `[B, 1, H, W]`.
    pub fn spatial_attention(&self, x: Tensor<4>) -> Tensor<4> {
        let mean = x.clone().mean_dim(1);
        let max = x.max_dim(1);
        sigmoid(self.spatial.forward(Tensor::cat(vec![mean, max], 1)))
    }

    /// # Shapes
    /// - input `[B, C, H, W]`
    /// - output `[B, C, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = x.clone() * self.channel_attention(x);
        x.clone() * self.spatial_attention(x)
    }
}

/// Configuration of [`PointCbam`].
#[derive(Config, Debug)]
pub struct PointCbamConfig {
    /// Channels.
    pub channels: usize,
    /// Reduction of the shared MLP. \[CBAM\] 16.
    #[config(default = 16)]
    pub reduction: usize,
}

impl PointCbamConfig {
    /// Hidden width of the shared MLP: `max(1, channels / reduction)`.
    pub fn hidden(&self) -> usize {
        (self.channels / self.reduction.max(1)).max(1)
    }

    /// # Errors
    /// On zero channels or reduction.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.channels > 0 && self.reduction > 0,
            "channels",
            "channels and reduction must be positive",
        )?;
        Ok(())
    }

    /// Builds the block.
    pub fn init(&self, device: &Device) -> PointCbam {
        self.validate().unwrap_or_else(|e| e.panic_in("PointCbam"));
        let (c, h) = (self.channels, self.hidden());
        PointCbam {
            mlp1: Conv1dConfig::new(c, h, 1).init(device),
            mlp2: Conv1dConfig::new(h, c, 1).init(device),
            point: Conv1dConfig::new(2, 1, 1).init(device),
        }
    }
}

/// CBAM for unordered point features `[B, C, N]` (posekit's reading of
/// the three-stream paper, \[SUGGEST\]): channel attention
/// `σ(MLP(mean_N) + MLP(max_N))` as in CBAM, then a per-point attention
/// `σ(conv_1([mean_C; max_C]))`. The points have no order, so CBAM's 7×7
/// spatial convolution becomes a kernel-1 convolution: each point's weight
/// depends on its own pooled channels only.
#[derive(Module, Debug)]
pub struct PointCbam {
    /// Shared MLP, first layer.
    pub mlp1: Conv1d,
    /// Shared MLP, second layer.
    pub mlp2: Conv1d,
    /// Per-point attention over `[mean_C, max_C]`.
    pub point: Conv1d,
}

impl PointCbam {
    /// Channel weights `[B, C, 1]`.
    pub fn channel_attention(&self, x: Tensor<3>) -> Tensor<3> {
        let avg = x.clone().mean_dim(2);
        let max = x.max_dim(2);
        let mlp = |t| self.mlp2.forward(relu(self.mlp1.forward(t)));
        sigmoid(mlp(avg) + mlp(max))
    }

    /// Point weights `[B, 1, N]`.
    pub fn point_attention(&self, x: Tensor<3>) -> Tensor<3> {
        let mean = x.clone().mean_dim(1);
        let max = x.max_dim(1);
        sigmoid(self.point.forward(Tensor::cat(vec![mean, max], 1)))
    }

    /// # Shapes
    /// - input `[B, C, N]`
    /// - output `[B, C, N]`
    pub fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let x = x.clone() * self.channel_attention(x);
        x.clone() * self.point_attention(x)
    }
}

/// Configuration of [`SqueezeExcitation`].
#[derive(Config, Debug)]
pub struct SqueezeExcitationConfig {
    /// Channels.
    pub channels: usize,
    /// Squeeze width.
    pub squeeze_channels: usize,
    /// Activation between the two layers (torchvision: ReLU; EfficientNet: SiLU).
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
}

impl SqueezeExcitationConfig {
    /// # Errors
    /// On zero channels.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.channels > 0 && self.squeeze_channels > 0,
            "channels",
            "channels must be positive",
        )?;
        Ok(())
    }

    /// Builds the block.
    pub fn init(&self, device: &Device) -> SqueezeExcitation {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("SqueezeExcitation"));
        SqueezeExcitation {
            fc1: Conv2dConfig::new([self.channels, self.squeeze_channels], [1, 1]).init(device),
            fc2: Conv2dConfig::new([self.squeeze_channels, self.channels], [1, 1]).init(device),
            activation: self.activation,
        }
    }
}

/// Squeeze and excitation: `x · σ(fc2(act(fc1(avgpool(x)))))`.
#[derive(Module, Debug)]
pub struct SqueezeExcitation {
    /// Squeeze (1×1 conv).
    pub fc1: Conv2d,
    /// Excitation (1×1 conv).
    pub fc2: Conv2d,
    /// Activation between them.
    #[module(skip)]
    pub activation: Activation,
}

impl SqueezeExcitation {
    /// # Shapes
    /// - input `[B, C, H, W]`
    /// - output `[B, C, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let s = adaptive_avg_pool2d(x.clone(), [1, 1]);
        let s = sigmoid(
            self.fc2
                .forward(self.activation.forward(self.fc1.forward(s))),
        );
        x * s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fill_conv, test_device};
    use burn::tensor::{TensorData, Tolerance};

    #[test]
    fn shapes() {
        let d = test_device();
        let cbam = CbamConfig::new(32).init(&d);
        assert_eq!(
            cbam.mlp1.weight.val().dims(),
            [2, 32, 1, 1],
            "hidden = 32 / 16"
        );
        assert_eq!(
            cbam.forward(Tensor::zeros([2, 32, 5, 6], &d)).dims(),
            [2, 32, 5, 6]
        );
        let se = SqueezeExcitationConfig::new(8, 2).init(&d);
        assert_eq!(
            se.forward(Tensor::zeros([3, 8, 4, 4], &d)).dims(),
            [3, 8, 4, 4]
        );
    }

    #[test]
    fn zero_weights_halve_twice_in_cbam() {
        // All-zero weights and biases: channel attention σ(0 + 0) = 0.5,
        // spatial attention σ(0) = 0.5, so CBAM multiplies by 0.25.
        let d = test_device();
        let mut cbam = CbamConfig::new(4).with_reduction(2).init(&d);
        for conv in [&mut cbam.mlp1, &mut cbam.mlp2, &mut cbam.spatial] {
            fill_conv(conv, 0.0, 0.0);
        }
        let x = Tensor::<1>::from_floats([1.0, -2.0, 3.0, 4.0, 5.0, -6.0, 7.0, 8.0], &d)
            .reshape([1, 4, 1, 2]);
        let y = cbam.forward(x.clone());
        y.into_data()
            .assert_approx_eq::<f32>(&(x * 0.25).into_data(), Tolerance::rel_abs(1e-6, 1e-6));
    }

    #[test]
    fn channel_attention_uses_both_average_and_max() {
        // mlp1 = ones (hidden 1, bias 0), mlp2 = ones (bias 0): for a channel
        // with values [1, 3] across two pixels (one channel), avg = 2, max = 3:
        // σ(relu(2) + relu(3)) = σ(5) = 0.9933071.
        let d = test_device();
        let mut cbam = CbamConfig::new(1).with_reduction(1).init(&d);
        fill_conv(&mut cbam.mlp1, 1.0, 0.0);
        fill_conv(&mut cbam.mlp2, 1.0, 0.0);
        let a =
            cbam.channel_attention(Tensor::<1>::from_floats([1.0, 3.0], &d).reshape([1, 1, 1, 2]));
        a.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![0.9933071f32], [1, 1, 1, 1]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
    }

    #[test]
    fn point_cbam_weights_channels_then_points() {
        // One channel, two points [1, 3]. mlp1 = mlp2 = 1 (bias 0): channel
        // weight σ(relu(2) + relu(3)) = σ(5) = 0.9933071, so x' = [a, 3a].
        // Point conv: weights (1, 0) on [mean_C, max_C], bias 0: point
        // weights σ(x'), and y = x' · σ(x').
        let d = test_device();
        let mut cbam = PointCbamConfig::new(1).with_reduction(1).init(&d);
        let fill = |c: &mut Conv1d, w: Vec<f32>, shape: [usize; 3]| {
            c.weight =
                burn::module::Param::from_tensor(Tensor::from_data(TensorData::new(w, shape), &d));
            c.bias = Some(burn::module::Param::from_tensor(Tensor::zeros(
                [shape[0]],
                &d,
            )));
        };
        fill(&mut cbam.mlp1, vec![1.0], [1, 1, 1]);
        fill(&mut cbam.mlp2, vec![1.0], [1, 1, 1]);
        fill(&mut cbam.point, vec![1.0, 0.0], [1, 2, 1]);
        let y = cbam.forward(Tensor::<1>::from_floats([1.0, 3.0], &d).reshape([1, 1, 2]));
        let a = 0.993_307_1f32;
        let s = |v: f32| 1.0 / (1.0 + (-v).exp());
        y.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![a * s(a), 3.0 * a * s(3.0 * a)], [1, 1, 2]),
            Tolerance::rel_abs(1e-5, 1e-6),
        );
        // The attention is invariant to the order of the points and to
        // repeating every point (mean and max over N do not change).
        let x = Tensor::<1>::from_floats([0.5, -1.0, 2.0], &d).reshape([1, 1, 3]);
        let twice = Tensor::cat(vec![x.clone(), x.clone()], 2);
        let y1 = cbam.forward(x);
        let y2 = cbam.forward(twice).slice([0..1, 0..1, 0..3]);
        y1.into_data()
            .assert_approx_eq::<f32>(&y2.into_data(), Tolerance::rel_abs(1e-6, 1e-6));
    }

    #[test]
    fn squeeze_excitation_scales_by_the_sigmoid_of_its_bias() {
        // Zero weights: s = σ(fc2 bias) = σ(2) = 0.8807971 for every channel.
        let d = test_device();
        let mut se = SqueezeExcitationConfig::new(2, 1).init(&d);
        fill_conv(&mut se.fc1, 0.0, 0.0);
        fill_conv(&mut se.fc2, 0.0, 2.0);
        let x = Tensor::<1>::from_floats([1.0, 2.0, 3.0, 4.0], &d).reshape([1, 2, 1, 2]);
        let y = se.forward(x);
        let s = 0.8807971f32;
        y.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![s, 2.0 * s, 3.0 * s, 4.0 * s], [1, 2, 1, 2]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
    }

    #[test]
    #[should_panic(expected = "Cbam: spatial_kernel must be odd")]
    fn even_spatial_kernel_panics() {
        CbamConfig::new(8)
            .with_spatial_kernel(6)
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "SqueezeExcitation: channels must be positive")]
    fn zero_squeeze_panics() {
        SqueezeExcitationConfig::new(8, 0).init(&test_device());
    }
}
