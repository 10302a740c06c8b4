//! Batch-norm kernels on `f32` slices laid out `[N, C, S]` (`S` the product
//! of the spatial sizes): the batch statistics, the per-channel affine map
//! and the training backward pass, each one or two passes over the tensor,
//! optionally with a ReLU after the batch norm fused in.
//!
//! burn's generic batch norm (what flex runs) is built from tensor
//! operations: two transposed copies for the statistics, a subtraction, a
//! square, two means, then a square root, a division, a multiplication and
//! an addition for the output, and about as many again for the gradient.
//! These kernels read the input twice for the statistics and once for the
//! output, and the backward pass reads `x` and `dy` twice.
//!
//! Sums run in `f32` over blocks of 4096 values (eight lanes, so the
//! compiler vectorises them) and add the blocks in `f64`, so the statistics
//! of a channel of millions of values keep about seven digits.

use rayon::prelude::*;

use super::conv_kernels::filled;

/// Values summed in `f32` before the partial sum goes into the `f64` total.
const BLOCK: usize = 4096;

/// The shape `[N, C, S]` of a batch-norm input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NormShape {
    /// Batch size.
    pub batch: usize,
    /// Channels.
    pub channels: usize,
    /// Values per channel and image (the product of the spatial sizes; 1
    /// for a `[N, C]` input).
    pub spatial: usize,
}

impl NormShape {
    /// The shape of a `[N, C, ...]` tensor's dimensions, or `None` for a rank
    /// below 2.
    pub fn of(dims: &[usize]) -> Option<Self> {
        let (&batch, rest) = dims.split_first()?;
        let (&channels, spatial) = rest.split_first()?;
        Some(Self {
            batch,
            channels,
            spatial: spatial.iter().product(),
        })
    }

    /// Elements of the tensor.
    pub fn len(&self) -> usize {
        self.batch * self.channels * self.spatial
    }

    /// Whether the tensor has no elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Values per channel over the batch: `N·S`.
    pub fn per_channel(&self) -> usize {
        self.batch * self.spatial
    }

    /// The `S` values of image `b`, channel `c`.
    fn plane<'a>(&self, t: &'a [f32], b: usize, c: usize) -> &'a [f32] {
        &t[(b * self.channels + c) * self.spatial..][..self.spatial]
    }
}

/// `Σ f(a[i], b[i])` in `f32` blocks of [`BLOCK`] added in `f64`. The
/// blocks are summed in eight lanes over `chunks_exact`, so the loop has no
/// bounds checks and the compiler vectorises it (also with a select in `f`).
#[inline]
fn block_sum(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f32) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    let mut total = 0.0f64;
    for (ab, bb) in a.chunks(BLOCK).zip(b.chunks(BLOCK)) {
        let mut lanes = [0.0f32; 8];
        let (ac, bc) = (ab.chunks_exact(8), bb.chunks_exact(8));
        let rest: f32 = ac
            .remainder()
            .iter()
            .zip(bc.remainder())
            .map(|(&x, &y)| f(x, y))
            .sum();
        for (x8, y8) in ac.zip(bc) {
            for ((lane, &x), &y) in lanes.iter_mut().zip(x8).zip(y8) {
                *lane += f(x, y);
            }
        }
        total += lanes.iter().map(|&v| f64::from(v)).sum::<f64>() + f64::from(rest);
    }
    total
}

/// Per channel, the mean and the biased (population) variance of `x` over
/// the batch and the spatial positions, two passes (mean, then the squared
/// deviations from it).
///
/// Panics if `x` does not have `shape.len()` values or a channel has no
/// values (callers check both).
pub fn batch_stats(shape: NormShape, x: &[f32]) -> (Vec<f32>, Vec<f32>) {
    assert_eq!(x.len(), shape.len(), "batch_stats: slice size");
    let m = shape.per_channel();
    assert!(m > 0, "batch_stats: a channel has no values");
    let stats: Vec<(f32, f32)> = (0..shape.channels)
        .into_par_iter()
        .map(|c| {
            let sum: f64 = (0..shape.batch)
                .map(|b| {
                    let p = shape.plane(x, b, c);
                    block_sum(p, p, |v, _| v)
                })
                .sum();
            let mean = sum / m as f64;
            let mf = mean as f32;
            let sq: f64 = (0..shape.batch)
                .map(|b| {
                    let p = shape.plane(x, b, c);
                    block_sum(p, p, |v, _| {
                        let d = v - mf;
                        d * d
                    })
                })
                .sum();
            (mf, (sq / m as f64) as f32)
        })
        .collect();
    stats.into_iter().unzip()
}

/// `y = x · scale[c] + shift[c]`, per channel, then `max(y, 0)` if `relu`.
///
/// Panics if the slices do not fit `shape`.
pub fn channel_affine(
    shape: NormShape,
    x: &[f32],
    scale: &[f32],
    shift: &[f32],
    relu: bool,
) -> Vec<f32> {
    assert_eq!(x.len(), shape.len(), "channel_affine: slice size");
    assert_eq!(
        (scale.len(), shift.len()),
        (shape.channels, shape.channels),
        "channel_affine: per-channel sizes"
    );
    if shape.spatial == 0 {
        return Vec::new();
    }
    let s = shape.spatial;
    // SAFETY: piece `p` is plane `p` of `s` values, each written once.
    unsafe {
        filled(x.len(), s, true, |p, out| {
            let c = p % shape.channels;
            let (a, t) = (scale[c], shift[c]);
            let inp = &x[p * s..][..s];
            if relu {
                out.iter_mut().zip(inp).for_each(|(o, &v)| {
                    o.write((v * a + t).max(0.0));
                });
            } else {
                out.iter_mut().zip(inp).for_each(|(o, &v)| {
                    o.write(v * a + t);
                });
            }
        })
    }
}

/// `scale = γ / √(var + ε)` and `shift = β − mean · scale`: batch norm as a
/// per-channel affine map.
pub fn affine_of(
    mean: &[f32],
    var: &[f32],
    gamma: &[f32],
    beta: &[f32],
    epsilon: f64,
) -> (Vec<f32>, Vec<f32>) {
    mean.iter()
        .zip(var)
        .zip(gamma.iter().zip(beta))
        .map(|((&m, &v), (&g, &b))| {
            let scale = (f64::from(g) / (f64::from(v) + epsilon).sqrt()) as f32;
            (scale, b - m * scale)
        })
        .unzip()
}

/// The gradients of training-mode batch norm (`y = γ·x̂ + β`, `x̂ = (x −
/// mean)·inv_std` with the batch's own statistics) with respect to `x`, `γ`
/// and `β`, given `dy`:
///
/// - `dβ = Σ dy`, `dγ = Σ dy·x̂`;
/// - `dx = γ·inv_std·(dy − dβ/M − x̂·dγ/M)`, `M = N·S`.
///
/// With `relu = Some((scale, shift))` the layer was followed by a ReLU
/// ([`channel_affine`] with `relu`, from these `scale` and `shift`), and `dy`
/// is the gradient of the ReLU's output: it is masked to the positions whose
/// pre-activation `x · scale + shift` (recomputed, the same `f32`
/// operations) is positive, as the ReLU's own backward step would.
///
/// Panics if the slices do not fit `shape`.
pub fn batch_norm_backward(
    shape: NormShape,
    x: &[f32],
    dy: &[f32],
    mean: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
    relu: Option<(&[f32], &[f32])>,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    assert_eq!(
        (x.len(), dy.len()),
        (shape.len(), shape.len()),
        "batch_norm_backward: slice sizes"
    );
    let c_n = shape.channels;
    assert_eq!(
        (mean.len(), inv_std.len(), gamma.len()),
        (c_n, c_n, c_n),
        "batch_norm_backward: per-channel sizes"
    );
    if let Some((scale, shift)) = relu {
        assert_eq!(
            (scale.len(), shift.len()),
            (c_n, c_n),
            "batch_norm_backward: ReLU affine sizes"
        );
    }
    let sums: Vec<(f32, f32)> = (0..c_n)
        .into_par_iter()
        .map(|c| {
            let mc = mean[c];
            let (mut s_dy, mut s_dyx) = (0.0f64, 0.0f64);
            for b in 0..shape.batch {
                let (xp, gp) = (shape.plane(x, b, c), shape.plane(dy, b, c));
                match relu {
                    Some((scale, shift)) => {
                        let (a, t) = (scale[c], shift[c]);
                        let g = |x: f32, g: f32| if x * a + t > 0.0 { g } else { 0.0 };
                        s_dy += block_sum(xp, gp, g);
                        s_dyx += block_sum(xp, gp, |x, dy| g(x, dy) * (x - mc));
                    }
                    None => {
                        s_dy += block_sum(gp, gp, |g, _| g);
                        s_dyx += block_sum(xp, gp, |x, g| g * (x - mc));
                    }
                }
            }
            (s_dy as f32, (s_dyx * f64::from(inv_std[c])) as f32)
        })
        .collect();
    let (dbeta, dgamma): (Vec<f32>, Vec<f32>) = sums.into_iter().unzip();
    let m = shape.per_channel() as f32;
    let s = shape.spatial;
    if s == 0 {
        return (Vec::new(), dgamma, dbeta);
    }
    // SAFETY: piece `p` is plane `p` of `s` values, each written once.
    let dx = unsafe {
        filled(x.len(), s, true, |p, out| {
            let (xp, gp) = (&x[p * s..][..s], &dy[p * s..][..s]);
            let c = p % c_n;
            let k = gamma[c] * inv_std[c];
            let mean_dy = dbeta[c] / m;
            // x̂·dγ/M = (x − mean)·inv_std·dγ/M.
            let slope = inv_std[c] * dgamma[c] / m;
            let mc = mean[c];
            match relu {
                Some((scale, shift)) => {
                    let (a, t) = (scale[c], shift[c]);
                    for ((o, &xv), &g) in out.iter_mut().zip(xp).zip(gp) {
                        let g = if xv * a + t > 0.0 { g } else { 0.0 };
                        o.write(k * (g - mean_dy - (xv - mc) * slope));
                    }
                }
                None => {
                    for ((o, &xv), &g) in out.iter_mut().zip(xp).zip(gp) {
                        o.write(k * (g - mean_dy - (xv - mc) * slope));
                    }
                }
            }
        })
    };
    (dx, dgamma, dbeta)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data(n: usize, seed: u32) -> Vec<f32> {
        // Offset and spread unlike zero-mean noise, so cancellation shows.
        (0..n)
            .map(|i| {
                let h = (i as u32)
                    .wrapping_mul(2_654_435_761)
                    .wrapping_add(seed * 40_503);
                3.0 + (h % 1000) as f32 / 250.0
            })
            .collect()
    }

    /// Direct `f64` loops of the same formulas.
    fn reference(
        shape: NormShape,
        x: &[f32],
        dy: &[f32],
        gamma: &[f32],
        eps: f64,
    ) -> [Vec<f64>; 5] {
        let m = shape.per_channel() as f64;
        let (mut mean, mut var, mut dx, mut dg, mut db) = (
            vec![0.0; shape.channels],
            vec![0.0; shape.channels],
            vec![0.0; x.len()],
            vec![0.0; shape.channels],
            vec![0.0; shape.channels],
        );
        let idx = |b: usize, c: usize, i: usize| (b * shape.channels + c) * shape.spatial + i;
        for c in 0..shape.channels {
            let all: Vec<usize> = (0..shape.batch)
                .flat_map(|b| (0..shape.spatial).map(move |i| idx(b, c, i)))
                .collect();
            mean[c] = all.iter().map(|&j| f64::from(x[j])).sum::<f64>() / m;
            var[c] = all
                .iter()
                .map(|&j| (f64::from(x[j]) - mean[c]).powi(2))
                .sum::<f64>()
                / m;
            let inv = 1.0 / (var[c] + eps).sqrt();
            let xh = |j: usize| (f64::from(x[j]) - mean[c]) * inv;
            db[c] = all.iter().map(|&j| f64::from(dy[j])).sum();
            dg[c] = all.iter().map(|&j| f64::from(dy[j]) * xh(j)).sum();
            for &j in &all {
                dx[j] =
                    f64::from(gamma[c]) * inv * (f64::from(dy[j]) - db[c] / m - xh(j) * dg[c] / m);
            }
        }
        [mean, var, dx, dg, db]
    }

    fn close(got: &[f32], want: &[f64], tol: f64, what: &str) {
        let scale = want.iter().fold(0.0f64, |a, v| a.max(v.abs())).max(1e-3);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (f64::from(*g) - w).abs() <= tol * scale,
                "{what}[{i}]: {g} vs {w} (scale {scale})"
            );
        }
        assert_eq!(got.len(), want.len(), "{what}: length");
    }

    #[test]
    fn kernels_match_the_direct_formulas() {
        // Spatial sizes around the 8-lane and block boundaries, rank 2 (S = 1).
        for (n, c, s) in [(2, 3, 7), (3, 2, 4096 + 9), (5, 4, 1), (1, 1, 16)] {
            let shape = NormShape {
                batch: n,
                channels: c,
                spatial: s,
            };
            let (x, dy) = (data(shape.len(), 1), data(shape.len(), 2));
            let gamma: Vec<f32> = (0..c).map(|i| 0.5 + i as f32).collect();
            let beta: Vec<f32> = (0..c).map(|i| 0.5 * i as f32 - 0.25).collect();
            let eps = 1e-5;
            let [mean, var, dx, dg, db] = reference(shape, &x, &dy, &gamma, eps);
            let (m, v) = batch_stats(shape, &x);
            close(&m, &mean, 1e-6, "mean");
            close(&v, &var, 1e-5, "var");
            let (scale, shift) = affine_of(&m, &v, &gamma, &beta, eps);
            let y = channel_affine(shape, &x, &scale, &shift, false);
            let want_y: Vec<f64> = x
                .iter()
                .enumerate()
                .map(|(j, &xv)| {
                    let ch = (j / s) % c;
                    f64::from(gamma[ch]) * (f64::from(xv) - mean[ch]) / (var[ch] + eps).sqrt()
                        + f64::from(beta[ch])
                })
                .collect();
            close(&y, &want_y, 1e-5, "y");
            let inv: Vec<f32> = v
                .iter()
                .map(|&v| (1.0 / (f64::from(v) + eps).sqrt()) as f32)
                .collect();
            let (gx, gg, gb) = batch_norm_backward(shape, &x, &dy, &m, &inv, &gamma, None);
            close(&gx, &dx, 1e-4, "dx");
            close(&gg, &dg, 1e-5, "dgamma");
            close(&gb, &db, 1e-6, "dbeta");

            // With the ReLU: its output, and the same gradients for the
            // masked `dy` (zero where the pre-activation is not positive).
            let y_relu = channel_affine(shape, &x, &scale, &shift, true);
            let want_relu: Vec<f64> = want_y.iter().map(|v| v.max(0.0)).collect();
            close(&y_relu, &want_relu, 1e-5, "relu(y)");
            let masked: Vec<f32> = dy
                .iter()
                .zip(&y)
                .map(|(&g, &v)| if v > 0.0 { g } else { 0.0 })
                .collect();
            assert!(masked.contains(&0.0) && masked.iter().any(|&g| g != 0.0));
            let [_, _, dx, dg, db] = reference(shape, &x, &masked, &gamma, eps);
            let (gx, gg, gb) =
                batch_norm_backward(shape, &x, &dy, &m, &inv, &gamma, Some((&scale, &shift)));
            close(&gx, &dx, 1e-4, "dx (ReLU)");
            close(&gg, &dg, 1e-5, "dgamma (ReLU)");
            close(&gb, &db, 1e-6, "dbeta (ReLU)");
        }
    }

    #[test]
    fn shapes_of_dims() {
        assert_eq!(
            NormShape::of(&[2, 3, 4, 5]),
            Some(NormShape {
                batch: 2,
                channels: 3,
                spatial: 20
            })
        );
        assert_eq!(NormShape::of(&[2, 3]).map(|s| s.spatial), Some(1));
        assert_eq!(NormShape::of(&[2]), None);
    }
}
