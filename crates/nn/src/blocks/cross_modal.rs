//! The cross-modal (CM) and cross-layer (CL) guidance modules of the hybrid
//! three-stream RGB-D segmentation network (the three-stream paper;
//! the three-stream paper).
//!
//! Both are built on a per-pixel spatial attention map `A` of shape
//! `[B, 1, H, W]` ([`SpatialGate`]). CM gates each modality by the *other*
//! modality's map: `F'_R = relu(F_R · A_D)`, `F'_D = relu(F_D · A_R)`. CL
//! gates a high-level map by the low-level map max-pooled to its size:
//! `F_H ← F_H · MaxPool(A(F_L))`.
//!
//! **NOTE:** the paper's Eqs. (1), (2) and (5) are written with CBAM's
//! *channel*-attention formula, concatenate two maps without reducing them,
//! and use ReLU for the attention. They are implemented in the reading the
//! spec recommends: pooling runs over the channel axis per pixel, and the
//! gate is configurable — CBAM's spatial attention with a sigmoid
//! ([`SpatialGateKind::CbamSam`], the default, for training stability) or
//! the literal form ([`SpatialGateKind::Literal`]: separate per-pixel MLPs on
//! the channel mean and max, concatenated, fused by a 1×1 convolution) with
//! a ReLU or sigmoid.

use crate::conv::Conv2d;
use crate::ops::max_pool2d;
use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::ops::MaxPoolOptions;

use super::decoder::{ResizeMode, resize};
use burn::tensor::{Device, Tensor};

use super::conv_norm_act::{Activation, conv_same};
use crate::config::{ConfigError, ensure};

/// Which spatial-attention operator a gate uses.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum SpatialGateKind {
    /// `act(conv_k([mean_c F; max_c F]))` — CBAM's spatial attention. \[SUGGEST\] k = 7.
    CbamSam {
        /// Kernel of the 2 → 1 convolution (odd).
        kernel: usize,
    },
    /// `act(conv_1×1([MLP_a(mean_c F); MLP_m(max_c F)]))` with each MLP
    /// `conv_k(1 → hidden) → ReLU → conv_k(hidden → 1)` — the paper's
    /// equations read spatially. \[GAP\] hidden width and kernel.
    Literal {
        /// Hidden width of the MLPs.
        hidden: usize,
        /// Kernel of the MLP convolutions (odd).
        kernel: usize,
    },
}

/// Configuration of [`SpatialGate`].
#[derive(Config, Debug)]
pub struct SpatialGateConfig {
    /// The operator. Default: CBAM's 7×7 spatial attention.
    #[config(default = "SpatialGateKind::CbamSam { kernel: 7 }")]
    pub kind: SpatialGateKind,
    /// The attention activation: sigmoid (CBAM) or ReLU (\[PAPER\] δ).
    #[config(default = "Activation::Sigmoid")]
    pub activation: Activation,
}

impl SpatialGateConfig {
    /// # Errors
    /// On an even kernel or a zero hidden width.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let (k, hidden) = match self.kind {
            SpatialGateKind::CbamSam { kernel } => (kernel, 1),
            SpatialGateKind::Literal { hidden, kernel } => (kernel, hidden),
        };
        ensure(!k.is_multiple_of(2), "kernel", "kernel must be odd")?;
        ensure(hidden > 0, "hidden", "hidden width must be positive")?;
        Ok(())
    }

    /// Builds the gate.
    pub fn init(&self, device: &Device) -> SpatialGate {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("SpatialGate"));
        match self.kind {
            SpatialGateKind::CbamSam { kernel } => SpatialGate::CbamSam(CbamSamGate {
                conv: conv_same(2, 1, kernel, device),
                activation: self.activation,
            }),
            SpatialGateKind::Literal { hidden, kernel } => SpatialGate::Literal(LiteralGate {
                mlp_avg1: conv_same(1, hidden, kernel, device),
                mlp_avg2: conv_same(hidden, 1, kernel, device),
                mlp_max1: conv_same(1, hidden, kernel, device),
                mlp_max2: conv_same(hidden, 1, kernel, device),
                fuse: conv_same(2, 1, 1, device),
                activation: self.activation,
            }),
        }
    }
}

/// CBAM-style spatial attention.
#[derive(Module, Debug)]
pub struct CbamSamGate {
    /// 2 → 1 convolution over `[mean_c, max_c]`.
    pub conv: Conv2d,
    /// Attention activation.
    #[module(skip)]
    pub activation: Activation,
}

/// The paper's literal spatial attention.
#[derive(Module, Debug)]
pub struct LiteralGate {
    /// MLP on the channel mean, first layer.
    pub mlp_avg1: Conv2d,
    /// MLP on the channel mean, second layer.
    pub mlp_avg2: Conv2d,
    /// MLP on the channel max, first layer.
    pub mlp_max1: Conv2d,
    /// MLP on the channel max, second layer.
    pub mlp_max2: Conv2d,
    /// 1×1 reduction of the concatenated maps.
    pub fuse: Conv2d,
    /// Attention activation.
    #[module(skip)]
    pub activation: Activation,
}

/// A per-pixel spatial attention map.
// A gate is built a handful of times per network, so the size difference
// between the variants costs nothing worth a Box.
#[allow(clippy::large_enum_variant)]
#[derive(Module, Debug)]
pub enum SpatialGate {
    /// CBAM's spatial attention.
    CbamSam(CbamSamGate),
    /// The paper's literal form.
    Literal(LiteralGate),
}

impl SpatialGate {
    /// # Shapes
    /// - input `[B, C, H, W]`
    /// - output `[B, 1, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let mean = x.clone().mean_dim(1); // [B, 1, H, W]
        let max = x.max_dim(1); // [B, 1, H, W]
        match self {
            SpatialGate::CbamSam(g) => g
                .activation
                .forward(g.conv.forward(Tensor::cat(vec![mean, max], 1))),
            SpatialGate::Literal(g) => {
                let a = g.mlp_avg2.forward(relu(g.mlp_avg1.forward(mean)));
                let m = g.mlp_max2.forward(relu(g.mlp_max1.forward(max)));
                g.activation
                    .forward(g.fuse.forward(Tensor::cat(vec![a, m], 1)))
            }
        }
    }
}

/// Configuration of [`CrossModal`].
#[derive(Config, Debug)]
pub struct CrossModalConfig {
    /// The spatial gate of each modality (weights not shared, \[PAPER\]).
    #[config(default = "SpatialGateConfig::new()")]
    pub gate: SpatialGateConfig,
}

impl CrossModalConfig {
    /// Builds the module.
    pub fn init(&self, device: &Device) -> CrossModal {
        CrossModal {
            rgb_gate: self.gate.init(device),
            depth_gate: self.gate.init(device),
        }
    }
}

/// Cross-modal guidance between the RGB and depth streams.
#[derive(Module, Debug)]
pub struct CrossModal {
    /// Attention computed from the RGB features (gates the depth stream).
    pub rgb_gate: SpatialGate,
    /// Attention computed from the depth features (gates the RGB stream).
    pub depth_gate: SpatialGate,
}

/// Named outputs of [`CrossModal`].
#[derive(Debug, Clone)]
pub struct CrossModalOutput {
    /// `relu(F_R · A_D)`.
    pub rgb: Tensor<4>,
    /// `relu(F_D · A_R)`.
    pub depth: Tensor<4>,
}

impl CrossModal {
    /// # Shapes
    /// - rgb `[B, C_r, H, W]`, depth `[B, C_d, H, W]`
    /// - outputs of the same shapes
    pub fn forward(&self, rgb: Tensor<4>, depth: Tensor<4>) -> CrossModalOutput {
        let [b, _, h, w] = rgb.dims();
        let [bd, _, hd, wd] = depth.dims();
        assert_eq!(
            [b, h, w],
            [bd, hd, wd],
            "CrossModal: RGB and depth maps must share batch and size"
        );
        let a_r = self.rgb_gate.forward(rgb.clone());
        let a_d = self.depth_gate.forward(depth.clone());
        CrossModalOutput {
            rgb: relu(rgb * a_d),
            depth: relu(depth * a_r),
        }
    }
}

/// Configuration of [`CrossLayer`].
#[derive(Config, Debug)]
pub struct CrossLayerConfig {
    /// Resolution ratio between the low- and high-level maps (max-pool
    /// kernel and stride). \[GAP\] 2 between adjacent stages.
    #[config(default = 2)]
    pub ratio: usize,
    /// The spatial gate on the low-level map.
    #[config(default = "SpatialGateConfig::new()")]
    pub gate: SpatialGateConfig,
}

impl CrossLayerConfig {
    /// # Errors
    /// On a zero ratio.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(self.ratio > 0, "ratio", "ratio must be positive")?;
        Ok(())
    }

    /// Builds the module.
    pub fn init(&self, device: &Device) -> CrossLayer {
        self.validate().unwrap_or_else(|e| e.panic_in("CrossLayer"));
        CrossLayer {
            gate: self.gate.init(device),
            ratio: self.ratio,
        }
    }
}

/// Cross-layer guidance of a high-level map by a low-level one.
#[derive(Module, Debug)]
pub struct CrossLayer {
    /// Spatial gate on the low-level features.
    pub gate: SpatialGate,
    /// Max-pool kernel and stride.
    #[module(skip)]
    pub ratio: usize,
}

impl CrossLayer {
    /// # Shapes
    /// - low `[B, C_l, H, W]`, high `[B, C_h, H', W']` with `H' ≈ H / ratio`
    /// - output `[B, C_h, H', W']`
    pub fn forward(&self, low: Tensor<4>, high: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = high.dims();
        let r = self.ratio;
        let a = self.gate.forward(low);
        let pooled = max_pool2d(
            a,
            MaxPoolOptions::new([r, r])
                .with_stride([r, r])
                .with_ceil_mode(true),
        );
        high * resize(pooled, [h, w], ResizeMode::Nearest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fill_conv, test_device};
    use burn::tensor::{TensorData, Tolerance};

    fn zero_gate(gate: &mut SpatialGate, bias: f32) {
        match gate {
            SpatialGate::CbamSam(g) => fill_conv(&mut g.conv, 0.0, bias),
            SpatialGate::Literal(g) => {
                for c in [
                    &mut g.mlp_avg1,
                    &mut g.mlp_avg2,
                    &mut g.mlp_max1,
                    &mut g.mlp_max2,
                ] {
                    fill_conv(c, 0.0, 0.0);
                }
                fill_conv(&mut g.fuse, 0.0, bias);
            }
        }
    }

    #[test]
    fn shapes_for_both_gate_kinds() {
        let d = test_device();
        for kind in [
            SpatialGateKind::CbamSam { kernel: 7 },
            SpatialGateKind::Literal {
                hidden: 4,
                kernel: 3,
            },
        ] {
            let gate = SpatialGateConfig::new().with_kind(kind).init(&d);
            assert_eq!(
                gate.forward(Tensor::zeros([2, 16, 9, 7], &d)).dims(),
                [2, 1, 9, 7]
            );
        }
        let cm = CrossModalConfig::new().init(&d);
        let out = cm.forward(
            Tensor::zeros([2, 8, 6, 6], &d),
            Tensor::zeros([2, 4, 6, 6], &d),
        );
        assert_eq!(
            (out.rgb.dims(), out.depth.dims()),
            ([2, 8, 6, 6], [2, 4, 6, 6])
        );
        // Odd sizes: 7 × 5 low-level → 4 × 3 high-level with ceil pooling.
        let cl = CrossLayerConfig::new().init(&d);
        assert_eq!(
            cl.forward(
                Tensor::zeros([1, 8, 7, 5], &d),
                Tensor::zeros([1, 16, 4, 3], &d)
            )
            .dims(),
            [1, 16, 4, 3]
        );
    }

    #[test]
    fn cross_modal_gates_each_stream_by_the_other() {
        // RGB gate: zero weights, bias 0 → σ(0) = 0.5; depth gate with the
        // literal ReLU form, bias 3 → relu(3) = 3. So RGB' = relu(3·F_R) and
        // depth' = relu(0.5·F_D).
        let d = test_device();
        let mut cm = CrossModalConfig::new().init(&d);
        zero_gate(&mut cm.rgb_gate, 0.0);
        cm.depth_gate = SpatialGateConfig::new()
            .with_kind(SpatialGateKind::Literal {
                hidden: 2,
                kernel: 1,
            })
            .with_activation(Activation::Relu)
            .init(&d);
        zero_gate(&mut cm.depth_gate, 3.0);
        let rgb = Tensor::<1>::from_floats([1.0, -2.0, 0.5, 4.0], &d).reshape([1, 1, 2, 2]);
        let depth = Tensor::<1>::from_floats([2.0, 6.0, -1.0, 0.0], &d).reshape([1, 1, 2, 2]);
        let out = cm.forward(rgb, depth);
        let tol = Tolerance::rel_abs(1e-6, 1e-6);
        out.rgb.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![3.0f32, 0.0, 1.5, 12.0], [1, 1, 2, 2]),
            tol,
        );
        out.depth.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![1.0f32, 3.0, 0.0, 0.0], [1, 1, 2, 2]),
            tol,
        );
    }

    #[test]
    fn cross_layer_takes_the_window_maximum_of_the_low_level_map() {
        // A 1×1 CBAM gate with weights 1 on [mean, max] and bias 0: for a
        // one-channel map v, A = σ(2v). With v = ln(3)/2 in one pixel of a
        // 2 × 2 window and 0 elsewhere, the window maximum is σ(ln 3) = 0.75;
        // a window of zeros gives 0.5. High-level [2, 4] → [2·0.75, 4·0.5].
        let d = test_device();
        let mut cl = CrossLayerConfig::new()
            .with_gate(SpatialGateConfig::new().with_kind(SpatialGateKind::CbamSam { kernel: 1 }))
            .init(&d);
        if let SpatialGate::CbamSam(g) = &mut cl.gate {
            fill_conv(&mut g.conv, 1.0, 0.0);
        }
        let v = (3.0f32).ln() / 2.0;
        let low = Tensor::<1>::from_floats([0.0, 0.0, 0.0, 0.0, 0.0, v, 0.0, 0.0], &d)
            .reshape([1, 1, 2, 4]);
        let high = Tensor::<1>::from_floats([2.0, 4.0], &d).reshape([1, 1, 1, 2]);
        let y = cl.forward(low, high);
        y.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![1.5f32, 2.0], [1, 1, 1, 2]),
            Tolerance::rel_abs(1e-5, 1e-6),
        );
    }

    #[test]
    #[should_panic(expected = "SpatialGate: kernel must be odd")]
    fn even_gate_kernel_panics() {
        SpatialGateConfig::new()
            .with_kind(SpatialGateKind::CbamSam { kernel: 4 })
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "CrossModal: RGB and depth maps must share batch and size")]
    fn mismatched_streams_panic() {
        let d = test_device();
        CrossModalConfig::new().init(&d).forward(
            Tensor::zeros([1, 4, 6, 6], &d),
            Tensor::zeros([1, 4, 5, 6], &d),
        );
    }
}
