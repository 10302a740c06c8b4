//! Upsampling and decoder stages: bilinear / nearest resizing, and one
//! decoder stage (×2 upsampling by interpolation or a transposed convolution,
//! concatenation with an encoder skip, then `3×3` conv-norm-activations), the
//! unit of the U-Net, SegNet-style and PSPNet decoders.

use burn::config::Config;
use burn::module::Module;
use burn::nn::conv::{ConvTranspose2d, ConvTranspose2dConfig};
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::conv_norm_act::{Activation, ConvNormAct, ConvNormActConfig};
use crate::config::{ConfigError, ensure};

/// An interpolation mode for [`resize`].
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ResizeMode {
    /// Nearest neighbour (torch `mode="nearest"`).
    Nearest,
    /// Bilinear with half-pixel centres (torch `align_corners=False`).
    Bilinear,
    /// Bilinear with aligned corners (torch `align_corners=True`, PSPNet).
    BilinearAlignCorners,
}

/// Resizes `x` to `[h, w]`; returns `x` unchanged when it already has that size.
///
/// Bilinear modes follow torch's source-index rule (`(i + ½)·in/out − ½`
/// clamped at 0, or `i·(in − 1)/(out − 1)` with aligned corners). On flex
/// they run posekit's kernel ([`crate::ops::bilinear_resize`], one pass each
/// way); elsewhere they are two separable gathers with weights, not burn's
/// `interpolate`: its bilinear backward is missing on ndarray and on the
/// CubeCL backends (wgpu, cuda) in burn 0.22.1, and gathers differentiate on
/// every backend. Nearest uses `interpolate` (backward available everywhere).
///
/// # Shapes
/// - input `[B, C, H, W]`, output `[B, C, h, w]`
pub fn resize(x: Tensor<4>, [h, w]: [usize; 2], mode: ResizeMode) -> Tensor<4> {
    let [_, _, xh, xw] = x.dims();
    if (xh, xw) == (h, w) {
        return x;
    }
    match mode {
        ResizeMode::Nearest => {
            let mut options = InterpolateOptions::new(InterpolateMode::Nearest);
            options.output_size = Some([h, w]);
            interpolate(x, options)
        }
        ResizeMode::Bilinear | ResizeMode::BilinearAlignCorners => {
            let align = mode == ResizeMode::BilinearAlignCorners;
            if let Some(y) = crate::ops::bilinear_resize(&x, [h, w], align) {
                return y;
            }
            let x = linear_along(x, 2, h, align);
            linear_along(x, 3, w, align)
        }
    }
}

/// Linear interpolation of `x` along `dim` (2 or 3) to `out` samples.
fn linear_along(x: Tensor<4>, dim: usize, out: usize, align_corners: bool) -> Tensor<4> {
    let n = x.dims()[dim];
    if n == out {
        return x;
    }
    let device = x.device();
    let (mut i0, mut i1, mut w1) = (
        Vec::with_capacity(out),
        Vec::with_capacity(out),
        Vec::with_capacity(out),
    );
    for i in 0..out {
        let src = if align_corners {
            if out > 1 {
                i as f64 * (n - 1) as f64 / (out - 1) as f64
            } else {
                0.0
            }
        } else {
            ((i as f64 + 0.5) * n as f64 / out as f64 - 0.5).max(0.0)
        };
        let lo = (src.floor() as usize).min(n - 1);
        i0.push(lo as i64);
        i1.push((lo + 1).min(n - 1) as i64);
        w1.push((src - lo as f64) as f32);
    }
    let idx = |v: Vec<i64>| Tensor::<1, Int>::from_data(TensorData::new(v, [out]), &device);
    let mut shape = [1usize; 4];
    shape[dim] = out;
    let w1 = Tensor::<1>::from_data(TensorData::new(w1, [out]), &device).reshape(shape);
    let a = x.clone().select(dim, idx(i0));
    let b = x.select(dim, idx(i1));
    a.clone() + (b - a) * w1
}

/// How a [`DecoderStage`] doubles the resolution.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum Upsampling {
    /// Interpolation (no parameters).
    Interpolate {
        /// Mode.
        mode: ResizeMode,
    },
    /// A learned transposed convolution with stride 2 and kernel `kernel`
    /// (2: no overlap, U-Net; 4 with padding 1: overlapping, FCN).
    Transposed {
        /// Kernel size (2 or 4).
        kernel: usize,
    },
}

/// Configuration of [`DecoderStage`].
#[derive(Config, Debug)]
pub struct DecoderStageConfig {
    /// Channels of the coarse input.
    pub in_channels: usize,
    /// Channels of the encoder skip concatenated after upsampling (0: none).
    pub skip_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Upsampling. \[EXT\] bilinear.
    #[config(default = "Upsampling::Interpolate { mode: ResizeMode::Bilinear }")]
    pub upsampling: Upsampling,
    /// 3×3 conv-norm-activations after the concatenation. \[EXT\] U-Net: 2.
    #[config(default = 2)]
    pub convs: usize,
    /// Activation of the convolutions.
    #[config(default = "Activation::Relu")]
    pub activation: Activation,
}

impl DecoderStageConfig {
    /// # Errors
    /// On zero input/output channels or convolutions, or a transposed kernel
    /// other than 2 or 4.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.in_channels > 0 && self.out_channels > 0,
            "channels",
            "channels must be positive",
        )?;
        ensure(self.convs > 0, "convs", "convs must be positive")?;
        if let Upsampling::Transposed { kernel } = self.upsampling {
            ensure(
                kernel == 2 || kernel == 4,
                "upsampling",
                format!("transposed kernel must be 2 or 4, got {kernel}"),
            )?;
        }
        Ok(())
    }

    /// Builds the stage.
    pub fn init(&self, device: &Device) -> DecoderStage {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("DecoderStage"));
        let up = match self.upsampling {
            Upsampling::Transposed { kernel } => Some(
                ConvTranspose2dConfig::new([self.in_channels, self.in_channels], [kernel; 2])
                    .with_stride([2, 2])
                    .with_padding([(kernel - 2) / 2; 2])
                    .init(device),
            ),
            Upsampling::Interpolate { .. } => None,
        };
        let mut cin = self.in_channels + self.skip_channels;
        let convs = (0..self.convs)
            .map(|_| {
                let c = ConvNormActConfig::new(cin, self.out_channels)
                    .with_activation(self.activation)
                    .init(device);
                cin = self.out_channels;
                c
            })
            .collect();
        let mode = match self.upsampling {
            Upsampling::Interpolate { mode } => mode,
            Upsampling::Transposed { .. } => ResizeMode::Bilinear,
        };
        DecoderStage { up, convs, mode }
    }
}

/// One decoder stage.
#[derive(Module, Debug)]
pub struct DecoderStage {
    /// The transposed convolution, when configured.
    pub up: Option<ConvTranspose2d>,
    /// The convolutions after the concatenation.
    pub convs: Vec<ConvNormAct>,
    /// Interpolation mode (also used to match an odd-sized skip).
    #[module(skip)]
    pub mode: ResizeMode,
}

impl DecoderStage {
    /// Upsamples `x` ×2 — or to the skip's size, which covers encoders with
    /// odd sizes (⌈H/2⌉ pooling) — concatenates `skip`, and convolves.
    ///
    /// # Shapes
    /// - `x` `[B, C_in, H, W]`, `skip` `[B, C_skip, H_s, W_s]` (or `None`:
    ///   output `2H × 2W`)
    /// - output `[B, C_out, H_s, W_s]`
    pub fn forward(&self, x: Tensor<4>, skip: Option<Tensor<4>>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        let target = skip
            .as_ref()
            .map(|s| {
                let [_, _, sh, sw] = s.dims();
                [sh, sw]
            })
            .unwrap_or([2 * h, 2 * w]);
        let up = match &self.up {
            Some(t) => resize(t.forward(x), target, self.mode),
            None => resize(x, target, self.mode),
        };
        let h = match skip {
            Some(s) => Tensor::cat(vec![up, s], 1),
            None => up,
        };
        self.convs.iter().fold(h, |h, c| c.forward(h))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::test_device;
    use burn::tensor::{TensorData, Tolerance};

    #[test]
    fn resize_modes_match_torch_values() {
        let d = test_device();
        // [[0, 1], [2, 3]] upsampled to 4×4.
        let x = Tensor::<1>::from_floats([0.0, 1.0, 2.0, 3.0], &d).reshape([1, 1, 2, 2]);
        let nearest = resize(x.clone(), [4, 4], ResizeMode::Nearest);
        let row = |a: f32, b: f32| [a, a, b, b];
        let expected: Vec<f32> = [row(0., 1.), row(0., 1.), row(2., 3.), row(2., 3.)].concat();
        assert_eq!(nearest.into_data(), TensorData::new(expected, [1, 1, 4, 4]));
        // Half-pixel bilinear (torch align_corners=False): first row
        // 0, 0.25, 0.75, 1; columns step by 2 the same way.
        let bil = resize(x.clone(), [4, 4], ResizeMode::Bilinear);
        let r0 = [0.0f32, 0.25, 0.75, 1.0];
        let expected: Vec<f32> = [0.0f32, 0.5, 1.5, 2.0]
            .iter()
            .flat_map(|o| r0.map(|v| v + o))
            .collect();
        bil.into_data().assert_approx_eq::<f32>(
            &TensorData::new(expected, [1, 1, 4, 4]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
        // Aligned corners: 0, 1/3, 2/3, 1 along a row.
        let al = resize(x, [4, 4], ResizeMode::BilinearAlignCorners);
        let v: Vec<f32> = al.narrow(2, 0, 1).into_data().try_into_vec().unwrap();
        for (a, b) in v.iter().zip([0.0, 1.0 / 3.0, 2.0 / 3.0, 1.0]) {
            assert!((a - b).abs() < 1e-6, "{v:?}");
        }
    }

    #[test]
    fn flex_kernel_matches_the_gather_form_in_values_and_gradients() {
        use crate::ops::{ConvKernels, with_conv_kernels};
        let ad = test_device().autodiff();
        let values: Vec<f32> = (0..2 * 3 * 7 * 9)
            .map(|i| ((i * 29) % 31) as f32 * 0.1 - 1.5)
            .collect();
        let weights: Vec<f32> = (0..2 * 3 * 12 * 5)
            .map(|i| ((i * 11) % 13) as f32 * 0.2 - 1.0)
            .collect();
        for mode in [ResizeMode::Bilinear, ResizeMode::BilinearAlignCorners] {
            // Up along the rows, down along the columns.
            let run = |kernels| {
                with_conv_kernels(kernels, || {
                    let x =
                        Tensor::<4>::from_data(TensorData::new(values.clone(), [2, 3, 7, 9]), &ad)
                            .require_grad();
                    let w = Tensor::<4>::from_data(
                        TensorData::new(weights.clone(), [2, 3, 12, 5]),
                        &ad,
                    );
                    let y = resize(x.clone(), [12, 5], mode);
                    let grads = (y.clone() * w).sum().backward();
                    let dx = x.grad(&grads).unwrap();
                    (y.into_data(), dx.into_data())
                })
            };
            let (y_fast, dx_fast) = run(ConvKernels::Posekit);
            let (y_gather, dx_gather) = run(ConvKernels::Burn);
            y_fast.assert_approx_eq::<f32>(&y_gather, Tolerance::rel_abs(1e-6, 1e-6));
            dx_fast.assert_approx_eq::<f32>(&dx_gather, Tolerance::rel_abs(1e-5, 1e-5));
        }
    }

    #[test]
    fn stage_shapes_with_and_without_skip() {
        let d = test_device();
        let bil = DecoderStageConfig::new(8, 4, 6).init(&d);
        // Odd skip (an encoder that pooled 11 → 6): output follows the skip.
        let y = bil.forward(
            Tensor::zeros([2, 8, 6, 5], &d),
            Some(Tensor::zeros([2, 4, 11, 10], &d)),
        );
        assert_eq!(y.dims(), [2, 6, 11, 10]);
        for kernel in [2, 4] {
            let t = DecoderStageConfig::new(8, 0, 3)
                .with_upsampling(Upsampling::Transposed { kernel })
                .with_convs(1)
                .init(&d);
            assert_eq!(
                t.forward(Tensor::zeros([1, 8, 5, 7], &d), None).dims(),
                [1, 3, 10, 14]
            );
        }
    }

    #[test]
    fn transposed_kernel_two_copies_each_pixel_into_its_block() {
        // Weights 1, bias 0, one channel: a 2×2 transposed conv with stride 2
        // writes x[i, j] into the 2×2 block (2i…2i+1, 2j…2j+1).
        let d = test_device();
        let mut st = DecoderStageConfig::new(1, 0, 1)
            .with_upsampling(Upsampling::Transposed { kernel: 2 })
            .with_convs(1)
            .init(&d);
        let t = st.up.take().unwrap();
        let w = burn::module::Param::from_tensor(Tensor::ones(t.weight.val().dims(), &d));
        let b = t
            .bias
            .as_ref()
            .map(|b| burn::module::Param::from_tensor(Tensor::zeros(b.val().dims(), &d)));
        let t = ConvTranspose2d {
            weight: w,
            bias: b,
            ..t
        };
        let x = Tensor::<1>::from_floats([1.0, 2.0, 3.0, 4.0], &d).reshape([1, 1, 2, 2]);
        let y: Vec<f32> = t.forward(x).into_data().try_into_vec().unwrap();
        assert_eq!(
            y,
            vec![
                1., 1., 2., 2., 1., 1., 2., 2., 3., 3., 4., 4., 3., 3., 4., 4.
            ]
        );
    }

    #[test]
    #[should_panic(expected = "DecoderStage: transposed kernel must be 2 or 4, got 3")]
    fn odd_transposed_kernel_panics() {
        DecoderStageConfig::new(4, 0, 4)
            .with_upsampling(Upsampling::Transposed { kernel: 3 })
            .init(&test_device());
    }
}
