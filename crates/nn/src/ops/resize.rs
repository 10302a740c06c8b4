//! [`bilinear_resize`]: bilinear resizing in one pass each way on flex.
//!
//! The portable form (`blocks::resize`) is two separable gathers with
//! weights: per axis two `select`s, a difference, a product and a sum,
//! each a full tensor. On flex a `select` along the last axis is a gather
//! one value at a time, and in `perf` of the RGB-D U-Net's `cpu_tiny`
//! inference the gathers alone were 9 % of the time. Here each output
//! value is read from its four neighbours in one loop over the output
//! planes, and the backward step adds each output gradient to the same
//! four inputs, with the same weights.

use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::Flex;
use burn::tensor::{DType, Tensor};
use rayon::prelude::*;

use super::conv_kernels::{filled, zeroed};
use super::{FlexAd, Route, device_route, flex_tensor, slice};

/// Output values from which the loops run on the thread pool.
const PARALLEL_FROM: usize = 1 << 15;

/// The source samples of one axis: for output `i`, `v = x[lo] + (x[hi] − x[lo]) · w`.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisTable {
    lo: Vec<u32>,
    hi: Vec<u32>,
    w: Vec<f32>,
}

impl AxisTable {
    /// PyTorch's source-index rule for `n` input samples resized to `out`:
    /// `(i + ½)·n/out − ½` clamped at 0 (`align_corners=False`), or
    /// `i·(n − 1)/(out − 1)` with aligned corners.
    pub fn new(n: usize, out: usize, align_corners: bool) -> Self {
        let mut t = AxisTable {
            lo: Vec::with_capacity(out),
            hi: Vec::with_capacity(out),
            w: Vec::with_capacity(out),
        };
        let last = n.saturating_sub(1);
        for i in 0..out {
            let src = if align_corners {
                if out > 1 {
                    i as f64 * last as f64 / (out - 1) as f64
                } else {
                    0.0
                }
            } else {
                ((i as f64 + 0.5) * n as f64 / out as f64 - 0.5).max(0.0)
            };
            let lo = (src.floor() as usize).min(last);
            t.lo.push(lo as u32);
            t.hi.push((lo + 1).min(last) as u32);
            t.w.push((src - lo as f64) as f32);
        }
        t
    }
}

/// One bilinear resizing: `planes` planes of `input` resized to `output`.
#[derive(Debug, Clone, PartialEq)]
pub struct ResizeGeometry {
    planes: usize,
    input: [usize; 2],
    output: [usize; 2],
    rows: AxisTable,
    cols: AxisTable,
}

impl ResizeGeometry {
    /// `planes` planes of `input` (`[h, w]`, both non-zero) resized to `output`.
    pub fn new(planes: usize, input: [usize; 2], output: [usize; 2], align_corners: bool) -> Self {
        ResizeGeometry {
            planes,
            input,
            output,
            rows: AxisTable::new(input[0], output[0], align_corners),
            cols: AxisTable::new(input[1], output[1], align_corners),
        }
    }
}

/// Bilinear resizing of `x` (`[B, C, H, W]`) to `[h, w]`: `align_corners`
/// false is PyTorch's `interpolate(mode="bilinear", align_corners=False)`,
/// true its aligned-corner mode. On flex (`f32`, with or without autodiff;
/// not under [`ConvKernels::Burn`](super::ConvKernels::Burn)) posekit's
/// kernels run; elsewhere `None` (the caller's portable form runs).
pub fn bilinear_resize(
    x: &Tensor<4>,
    [h, w]: [usize; 2],
    align_corners: bool,
) -> Option<Tensor<4>> {
    if x.dtype() != DType::F32 || h == 0 || w == 0 {
        return None;
    }
    let [b, c, xh, xw] = x.dims();
    if xh == 0 || xw == 0 || xh > u32::MAX as usize || xw > u32::MAX as usize {
        return None;
    }
    let g = ResizeGeometry::new(b * c, [xh, xw], [h, w], align_corners);
    let out_dims = [b, c, h, w];
    match device_route(&x.device())? {
        Route::Flex => {
            let xp = x.clone().try_into_primitive::<Flex>().ok()?.to_contiguous();
            let y = resize_forward(&g, slice(&xp));
            Some(Tensor::from_primitive::<Flex>(flex_tensor(y, &out_dims)))
        }
        Route::FlexAutodiff => {
            let xp = x.clone().try_into_primitive::<FlexAd>().ok()?;
            let xc = xp.primitive().to_contiguous();
            let y = flex_tensor(resize_forward(&g, slice(&xc)), &out_dims);
            let out = match ResizeStep
                .prepare::<NoCheckpointing>([xp.node()])
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(prep) => prep.finish((g, [b, c, xh, xw]), y),
                OpsKind::UnTracked(prep) => prep.finish(y),
            };
            Some(Tensor::from_primitive::<FlexAd>(out))
        }
    }
}

/// The resized planes of `x` (`g.planes` planes of `g.input`, contiguous).
///
/// # Panics
/// When `x` does not hold `g.planes` planes of `g.input`.
pub fn resize_forward(g: &ResizeGeometry, x: &[f32]) -> Vec<f32> {
    let ([ih, iw], [oh, ow]) = (g.input, g.output);
    assert_eq!(x.len(), g.planes * ih * iw, "resize_forward: input size");
    let plane = oh * ow;
    let n = g.planes * plane;
    if n == 0 {
        return Vec::new();
    }
    // SAFETY: each task writes every value of its plane.
    unsafe {
        filled(n, plane, n >= PARALLEL_FROM, |p, out| {
            let src = &x[p * ih * iw..(p + 1) * ih * iw];
            for oy in 0..oh {
                let (y0, y1, wy) = (g.rows.lo[oy] as usize, g.rows.hi[oy] as usize, g.rows.w[oy]);
                let (r0, r1) = (&src[y0 * iw..(y0 + 1) * iw], &src[y1 * iw..(y1 + 1) * iw]);
                let dst = &mut out[oy * ow..(oy + 1) * ow];
                for (ox, d) in dst.iter_mut().enumerate() {
                    let (x0, x1, wx) =
                        (g.cols.lo[ox] as usize, g.cols.hi[ox] as usize, g.cols.w[ox]);
                    let a = r0[x0] + (r0[x1] - r0[x0]) * wx;
                    let b = r1[x0] + (r1[x1] - r1[x0]) * wx;
                    d.write(a + (b - a) * wy);
                }
            }
        })
    }
}

/// The input gradient of [`resize_forward`] for the output gradient `dy`:
/// each output's gradient added to its four source values with their
/// weights.
///
/// # Panics
/// When `dy` does not hold `g.planes` planes of `g.output`.
pub fn resize_backward(g: &ResizeGeometry, dy: &[f32]) -> Vec<f32> {
    let ([ih, iw], [oh, ow]) = (g.input, g.output);
    assert_eq!(
        dy.len(),
        g.planes * oh * ow,
        "resize_backward: gradient size"
    );
    let mut dx = zeroed(g.planes * ih * iw);
    if dx.is_empty() {
        return dx;
    }
    let plane = |(p, d): (usize, &mut [f32])| {
        let src = &dy[p * oh * ow..(p + 1) * oh * ow];
        for oy in 0..oh {
            let (y0, y1, wy) = (g.rows.lo[oy] as usize, g.rows.hi[oy] as usize, g.rows.w[oy]);
            let row = &src[oy * ow..(oy + 1) * ow];
            for (ox, &v) in row.iter().enumerate() {
                let (x0, x1, wx) = (g.cols.lo[ox] as usize, g.cols.hi[ox] as usize, g.cols.w[ox]);
                // v = a + (b − a)·wy, a = r0[x0] + (r0[x1] − r0[x0])·wx, b likewise on r1.
                let (ga, gb) = (v * (1.0 - wy), v * wy);
                d[y0 * iw + x0] += ga * (1.0 - wx);
                d[y0 * iw + x1] += ga * wx;
                d[y1 * iw + x0] += gb * (1.0 - wx);
                d[y1 * iw + x1] += gb * wx;
            }
        }
    };
    if g.planes * oh * ow >= PARALLEL_FROM {
        dx.par_chunks_mut(ih * iw).enumerate().for_each(plane);
    } else {
        dx.chunks_mut(ih * iw).enumerate().for_each(plane);
    }
    dx
}

/// The backward step of a resizing on flex: linear, so it keeps only the
/// geometry and the input's dims.
#[derive(Debug)]
struct ResizeStep;

impl Backward<Flex, 1> for ResizeStep {
    type State = (ResizeGeometry, [usize; 4]);

    fn backward(
        self,
        ops: Ops<Self::State, 1>,
        grads: &mut Gradients,
        _checkpointer: &mut Checkpointer,
    ) {
        let [node_x] = ops.parents;
        let dy = grads.consume::<Flex>(&ops.node).to_contiguous();
        let (g, in_dims) = ops.state;
        if let Some(node) = node_x {
            let dx = resize_backward(&g, slice(&dy));
            grads.register::<Flex>(node.id, flex_tensor(dx, &in_dims));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The separable form in f64: rows first, then columns.
    fn reference(g: &ResizeGeometry, x: &[f32]) -> Vec<f64> {
        let ([ih, iw], [oh, ow]) = (g.input, g.output);
        let mut out = Vec::with_capacity(g.planes * oh * ow);
        for p in 0..g.planes {
            let at = |y: usize, x_: usize| f64::from(x[p * ih * iw + y * iw + x_]);
            for oy in 0..oh {
                let (y0, y1, wy) = (
                    g.rows.lo[oy] as usize,
                    g.rows.hi[oy] as usize,
                    f64::from(g.rows.w[oy]),
                );
                for ox in 0..ow {
                    let (x0, x1, wx) = (
                        g.cols.lo[ox] as usize,
                        g.cols.hi[ox] as usize,
                        f64::from(g.cols.w[ox]),
                    );
                    let top = at(y0, x0) * (1.0 - wx) + at(y0, x1) * wx;
                    let bottom = at(y1, x0) * (1.0 - wx) + at(y1, x1) * wx;
                    out.push(top * (1.0 - wy) + bottom * wy);
                }
            }
        }
        out
    }

    #[test]
    fn tables_follow_pytorchs_source_index_rule() {
        // 4 → 8, half-pixel: src = (i + ½)/2 − ½ → −¼ (clamped to 0), ¼, ¾, …
        let t = AxisTable::new(4, 8, false);
        assert_eq!(t.lo, vec![0, 0, 0, 1, 1, 2, 2, 3]);
        assert_eq!(t.hi, vec![1, 1, 1, 2, 2, 3, 3, 3]);
        // The last source, 3.25, is past the last sample: both ends are 3.
        assert_eq!(t.w, vec![0.0, 0.25, 0.75, 0.25, 0.75, 0.25, 0.75, 0.25]);
        // 3 → 5 with aligned corners: src = i/2.
        let t = AxisTable::new(3, 5, true);
        assert_eq!(t.lo, vec![0, 0, 1, 1, 2]);
        assert_eq!(t.w, vec![0.0, 0.5, 0.0, 0.5, 0.0]);
        // One input sample: every output is it.
        let t = AxisTable::new(1, 3, false);
        assert_eq!((t.lo, t.hi), (vec![0; 3], vec![0; 3]));
    }

    #[test]
    fn forward_matches_the_separable_form_up_and_down() {
        for (planes, input, output, align) in [
            (3, [4, 5], [8, 10], false),
            (2, [7, 3], [3, 11], true),
            (1, [1, 1], [6, 6], false),
            (2, [9, 12], [4, 5], false),
            (1, [2, 2], [1, 1], true),
        ] {
            let g = ResizeGeometry::new(planes, input, output, align);
            let x: Vec<f32> = (0..planes * input[0] * input[1])
                .map(|i| ((i * 37) % 23) as f32 * 0.25 - 2.0)
                .collect();
            let y = resize_forward(&g, &x);
            let want = reference(&g, &x);
            assert_eq!(y.len(), want.len());
            for (i, (&a, &b)) in y.iter().zip(&want).enumerate() {
                assert!(
                    (f64::from(a) - b).abs() < 1e-5,
                    "{input:?}→{output:?} at {i}: {a} vs {b}"
                );
            }
        }
    }

    #[test]
    fn backward_is_the_adjoint_of_the_forward() {
        // <resize(x), dy> = <x, resize_backward(dy)> for any x and dy.
        for (planes, input, output, align) in [
            (2, [5, 6], [11, 13], false),
            (1, [8, 9], [3, 4], true),
            (3, [3, 3], [3, 7], false),
        ] {
            let g = ResizeGeometry::new(planes, input, output, align);
            let x: Vec<f32> = (0..planes * input[0] * input[1])
                .map(|i| ((i * 13) % 17) as f32 * 0.1 - 0.8)
                .collect();
            let dy: Vec<f32> = (0..planes * output[0] * output[1])
                .map(|i| ((i * 7) % 11) as f32 * 0.2 - 1.0)
                .collect();
            let y = resize_forward(&g, &x);
            let dx = resize_backward(&g, &dy);
            let lhs: f64 = y
                .iter()
                .zip(&dy)
                .map(|(&a, &b)| f64::from(a) * f64::from(b))
                .sum();
            let rhs: f64 = x
                .iter()
                .zip(&dx)
                .map(|(&a, &b)| f64::from(a) * f64::from(b))
                .sum();
            assert!(
                (lhs - rhs).abs() < 1e-4 * (1.0 + lhs.abs()),
                "{lhs} vs {rhs}"
            );
        }
    }

    #[test]
    fn large_inputs_take_the_parallel_path_with_the_same_values() {
        let g = ResizeGeometry::new(4, [40, 50], [97, 121], false);
        const { assert!(4 * 97 * 121 >= PARALLEL_FROM) };
        let x: Vec<f32> = (0..4 * 40 * 50).map(|i| (i % 101) as f32 * 0.01).collect();
        let y = resize_forward(&g, &x);
        for (a, b) in y.iter().zip(reference(&g, &x)) {
            assert!((f64::from(*a) - b).abs() < 1e-5);
        }
        let dy = vec![1.0f32; 4 * 97 * 121];
        let dx = resize_backward(&g, &dy);
        // Each output's weights sum to one: the gradient's total is the count.
        let total: f64 = dx.iter().map(|&v| f64::from(v)).sum();
        assert!((total - (4 * 97 * 121) as f64).abs() < 1e-2, "{total}");
    }
}
