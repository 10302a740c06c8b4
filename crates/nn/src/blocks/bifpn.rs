//! One BiFPN layer with fast normalised fusion over any number of pyramid
//! levels (Tan, Pang & Le, EfficientDet, CVPR 2020,
//! <https://arxiv.org/abs/1911.09070>, Eq. 2 and Fig. 2d). The centre-voting
//! network runs it over P2–P7 (the centre-voting paper).
//!
//! Top-down, from the second-highest level to the lowest:
//! `td_i = conv((w₁·P_i + w₂·up(td_{i+1})) / (w₁ + w₂ + ε))` (`td_top = P_top`).
//! Bottom-up: `out_low = td_low`, and for the levels above
//! `out_i = conv((w₁·P_i + w₂·td_i + w₃·down(out_{i−1})) / (Σw + ε))`, the
//! top level fusing only `P_top` and `down(out_{top−1})`. Weights pass
//! through ReLU; `up` is nearest resizing to the target size, `down` a 3×3
//! stride-2 max pool (resized if odd sizes disagree). Each `conv` is a
//! depthwise-separable 3×3 convolution with batch norm, applied after SiLU
//! (as in the official implementation).

use crate::ops::max_pool2d;
use burn::config::Config;
use burn::module::{Module, Param};
use burn::tensor::activation::relu;
use burn::tensor::ops::MaxPoolOptions;

use super::decoder::{ResizeMode, resize};
use burn::tensor::{Device, Tensor};

use super::conv_norm_act::{Activation, ConvNormAct, ConvNormActConfig};
use crate::config::{ConfigError, ensure};

/// The ε of fast normalised fusion. \[PAPER\] 1e-4.
pub const FUSION_EPSILON: f64 = 1e-4;

/// Configuration of [`BiFpnLayer`].
#[derive(Config, Debug)]
pub struct BiFpnLayerConfig {
    /// Channels of every level.
    pub channels: usize,
    /// Number of pyramid levels (≥ 2; 6 for P2–P7).
    pub levels: usize,
}

impl BiFpnLayerConfig {
    /// # Errors
    /// On zero channels or fewer than two levels.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(self.channels > 0, "channels", "channels must be positive")?;
        ensure(self.levels >= 2, "levels", "at least two levels are needed")?;
        Ok(())
    }

    fn separable(&self, device: &Device) -> SeparableConv {
        let c = self.channels;
        SeparableConv {
            depthwise: ConvNormActConfig::new(c, c)
                .with_groups(c)
                .with_norm(false)
                .with_activation(Activation::Identity)
                .init(device),
            pointwise: ConvNormActConfig::new(c, c)
                .with_kernel_size(1)
                .with_activation(Activation::Identity)
                .init(device),
        }
    }

    /// Builds the layer.
    pub fn init(&self, device: &Device) -> BiFpnLayer {
        self.validate().unwrap_or_else(|e| e.panic_in("BiFpnLayer"));
        let n = self.levels;
        let weights = |k: usize| Param::from_tensor(Tensor::ones([k], device));
        BiFpnLayer {
            td_convs: (0..n - 1).map(|_| self.separable(device)).collect(),
            td_weights: (0..n - 1).map(|_| weights(2)).collect(),
            out_convs: (0..n - 1).map(|_| self.separable(device)).collect(),
            out_weights: (0..n - 1)
                .map(|i| weights(if i == n - 2 { 2 } else { 3 }))
                .collect(),
        }
    }
}

/// Depthwise 3×3 then pointwise 1×1 with batch norm.
#[derive(Module, Debug)]
pub struct SeparableConv {
    /// Depthwise 3×3 (with bias, no norm).
    pub depthwise: ConvNormAct,
    /// Pointwise 1×1 with batch norm.
    pub pointwise: ConvNormAct,
}

impl SeparableConv {
    /// `[B, C, H, W] → [B, C, H, W]`.
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.pointwise.forward(self.depthwise.forward(x))
    }
}

/// One bidirectional feature-pyramid layer.
#[derive(Module, Debug)]
pub struct BiFpnLayer {
    /// Top-down convolutions, for levels `levels − 2` down to 0.
    pub td_convs: Vec<SeparableConv>,
    /// Top-down fusion weights (2 each), same order.
    pub td_weights: Vec<Param<Tensor<1>>>,
    /// Bottom-up convolutions, for levels 1 up to `levels − 1`.
    pub out_convs: Vec<SeparableConv>,
    /// Bottom-up fusion weights (3 each, 2 for the top), same order.
    pub out_weights: Vec<Param<Tensor<1>>>,
}

fn resize_to(x: Tensor<4>, h: usize, w: usize) -> Tensor<4> {
    resize(x, [h, w], ResizeMode::Nearest)
}

/// `Σ relu(w_k)·x_k / (Σ relu(w_k) + ε)` over `first` and `rest`.
fn fuse(weights: &Param<Tensor<1>>, first: Tensor<4>, rest: Vec<Tensor<4>>) -> Tensor<4> {
    let w = relu(weights.val());
    let weight = |k: usize| w.clone().narrow(0, k, 1).reshape([1, 1, 1, 1]);
    let mut acc = first * weight(0);
    for (k, x) in rest.into_iter().enumerate() {
        acc = acc + x * weight(k + 1);
    }
    acc / (w.sum() + FUSION_EPSILON).reshape([1, 1, 1, 1])
}

impl BiFpnLayer {
    /// # Shapes
    /// - input: `levels` maps `[B, C, H_i, W_i]`, finest first (`H_{i+1} ≈ H_i / 2`)
    /// - output: the same shapes
    pub fn forward(&self, inputs: Vec<Tensor<4>>) -> Vec<Tensor<4>> {
        let n = self.td_convs.len() + 1;
        assert_eq!(
            inputs.len(),
            n,
            "BiFpnLayer: expected {n} levels, got {}",
            inputs.len()
        );
        let dims: Vec<[usize; 4]> = inputs.iter().map(|t| t.dims()).collect();
        // Top-down: td[n − 1] = P_top, then downwards.
        let mut td = inputs.clone();
        for (k, i) in (0..n - 1).rev().enumerate() {
            let [_, _, h, w] = dims[i];
            let up = resize_to(td[i + 1].clone(), h, w);
            td[i] = self.td_convs[k].forward(crate::ops::silu(fuse(
                &self.td_weights[k],
                inputs[i].clone(),
                vec![up],
            )));
        }
        // Bottom-up.
        let mut out: Vec<Tensor<4>> = Vec::with_capacity(n);
        out.push(td[0].clone());
        for i in 1..n {
            let [_, _, h, w] = dims[i];
            let pooled = max_pool2d(
                out[i - 1].clone(),
                MaxPoolOptions::new([3, 3])
                    .with_stride([2, 2])
                    .with_padding([1, 1]),
            );
            let down = resize_to(pooled, h, w);
            let rest = if i == n - 1 {
                vec![down]
            } else {
                vec![td[i].clone(), down]
            };
            out.push(self.out_convs[i - 1].forward(crate::ops::silu(fuse(
                &self.out_weights[i - 1],
                inputs[i].clone(),
                rest,
            ))));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::test_device;
    use burn::tensor::{TensorData, Tolerance};

    #[test]
    fn six_levels_keep_their_shapes_including_odd_sizes() {
        let d = test_device();
        let layer = BiFpnLayerConfig::new(8, 6).init(&d);
        assert_eq!(layer.out_weights.last().unwrap().val().dims(), [2]);
        assert_eq!(layer.out_weights[0].val().dims(), [3]);
        // P2…P7 of a 100×75 input: 25×19, 13×10, 7×5, 4×3, 2×2, 1×1.
        let sizes = [(25, 19), (13, 10), (7, 5), (4, 3), (2, 2), (1, 1)];
        let inputs: Vec<_> = sizes
            .iter()
            .map(|&(h, w)| Tensor::zeros([2, 8, h, w], &d))
            .collect();
        let out = layer.forward(inputs);
        for (o, &(h, w)) in out.iter().zip(&sizes) {
            assert_eq!(o.dims(), [2, 8, h, w]);
        }
    }

    #[test]
    fn fast_normalised_fusion_is_a_relu_weighted_mean() {
        // w = (3, −1, 1): relu → (3, 0, 1), Σ = 4 (+1e-4).
        // Inputs 1, 5, 2 → (3·1 + 0·5 + 1·2) / 4.0001 = 1.2499688.
        let d = test_device();
        let w = Param::from_tensor(Tensor::<1>::from_floats([3.0, -1.0, 1.0], &d));
        let x = |v: f32| Tensor::<4>::full([1, 1, 1, 1], v, &d);
        let y = fuse(&w, x(1.0), vec![x(5.0), x(2.0)]);
        y.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![5.0f32 / 4.0001], [1, 1, 1, 1]),
            Tolerance::rel_abs(1e-6, 1e-7),
        );
    }

    #[test]
    #[should_panic(expected = "BiFpnLayer: at least two levels are needed")]
    fn one_level_panics() {
        BiFpnLayerConfig::new(8, 1).init(&test_device());
    }

    #[test]
    #[should_panic(expected = "BiFpnLayer: expected 3 levels, got 2")]
    fn wrong_level_count_panics() {
        let d = test_device();
        let layer = BiFpnLayerConfig::new(4, 3).init(&d);
        layer.forward(vec![
            Tensor::zeros([1, 4, 4, 4], &d),
            Tensor::zeros([1, 4, 2, 2], &d),
        ]);
    }
}
