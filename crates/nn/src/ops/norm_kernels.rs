//! Batch-norm kernels on `f32` slices laid out `[N, C, S]` (`S` the product
//! of the spatial sizes): the batch statistics, the per-channel affine map
//! and the training backward pass, each one or two passes over the tensor.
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

use super::conv_kernels::zeroed;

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

/// `Σ f(i)` over `0..n` in `f32` blocks added in `f64`; `f` reads the
/// `i`-th value of one or two slices.
#[inline]
fn block_sum(n: usize, f: impl Fn(usize) -> f32) -> f64 {
    let mut total = 0.0f64;
    let mut start = 0;
    while start < n {
        let end = (start + BLOCK).min(n);
        let mut lanes = [0.0f32; 8];
        let mut i = start;
        while i + 8 <= end {
            for (l, lane) in lanes.iter_mut().enumerate() {
                *lane += f(i + l);
            }
            i += 8;
        }
        let mut rest = 0.0f32;
        while i < end {
            rest += f(i);
            i += 1;
        }
        total += lanes.iter().map(|&v| f64::from(v)).sum::<f64>() + f64::from(rest);
        start = end;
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
                    block_sum(p.len(), |i| p[i])
                })
                .sum();
            let mean = sum / m as f64;
            let mf = mean as f32;
            let sq: f64 = (0..shape.batch)
                .map(|b| {
                    let p = shape.plane(x, b, c);
                    block_sum(p.len(), |i| {
                        let d = p[i] - mf;
                        d * d
                    })
                })
                .sum();
            (mf, (sq / m as f64) as f32)
        })
        .collect();
    stats.into_iter().unzip()
}

/// `y = x · scale[c] + shift[c]`, per channel.
///
/// Panics if the slices do not fit `shape`.
pub fn channel_affine(shape: NormShape, x: &[f32], scale: &[f32], shift: &[f32]) -> Vec<f32> {
    assert_eq!(x.len(), shape.len(), "channel_affine: slice size");
    assert_eq!(
        (scale.len(), shift.len()),
        (shape.channels, shape.channels),
        "channel_affine: per-channel sizes"
    );
    let mut y = zeroed(x.len());
    if shape.spatial == 0 {
        return y;
    }
    let s = shape.spatial;
    y.par_chunks_mut(s)
        .zip(x.par_chunks(s))
        .enumerate()
        .for_each(|(p, (out, inp))| {
            let c = p % shape.channels;
            let (a, t) = (scale[c], shift[c]);
            out.iter_mut().zip(inp).for_each(|(o, &v)| *o = v * a + t);
        });
    y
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
/// Panics if the slices do not fit `shape`.
pub fn batch_norm_backward(
    shape: NormShape,
    x: &[f32],
    dy: &[f32],
    mean: &[f32],
    inv_std: &[f32],
    gamma: &[f32],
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
    let sums: Vec<(f32, f32)> = (0..c_n)
        .into_par_iter()
        .map(|c| {
            let mc = mean[c];
            let (mut s_dy, mut s_dyx) = (0.0f64, 0.0f64);
            for b in 0..shape.batch {
                let (xp, gp) = (shape.plane(x, b, c), shape.plane(dy, b, c));
                s_dy += block_sum(gp.len(), |i| gp[i]);
                s_dyx += block_sum(gp.len(), |i| gp[i] * (xp[i] - mc));
            }
            (s_dy as f32, (s_dyx * f64::from(inv_std[c])) as f32)
        })
        .collect();
    let (dbeta, dgamma): (Vec<f32>, Vec<f32>) = sums.into_iter().unzip();
    let mut dx = zeroed(x.len());
    let m = shape.per_channel() as f32;
    let s = shape.spatial;
    if s > 0 {
        dx.par_chunks_mut(s)
            .zip(x.par_chunks(s).zip(dy.par_chunks(s)))
            .enumerate()
            .for_each(|(p, (out, (xp, gp)))| {
                let c = p % c_n;
                let k = gamma[c] * inv_std[c];
                let mean_dy = dbeta[c] / m;
                // x̂·dγ/M = (x − mean)·inv_std·dγ/M.
                let slope = inv_std[c] * dgamma[c] / m;
                let mc = mean[c];
                for ((o, &xv), &g) in out.iter_mut().zip(xp).zip(gp) {
                    *o = k * (g - mean_dy - (xv - mc) * slope);
                }
            });
    }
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
            let beta: Vec<f32> = (0..c).map(|i| i as f32 - 1.0).collect();
            let eps = 1e-5;
            let [mean, var, dx, dg, db] = reference(shape, &x, &dy, &gamma, eps);
            let (m, v) = batch_stats(shape, &x);
            close(&m, &mean, 1e-6, "mean");
            close(&v, &var, 1e-5, "var");
            let (scale, shift) = affine_of(&m, &v, &gamma, &beta, eps);
            let y = channel_affine(shape, &x, &scale, &shift);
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
            let (gx, gg, gb) = batch_norm_backward(shape, &x, &dy, &m, &inv, &gamma);
            close(&gx, &dx, 1e-4, "dx");
            close(&gg, &dg, 1e-5, "dgamma");
            close(&gb, &db, 1e-6, "dbeta");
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
