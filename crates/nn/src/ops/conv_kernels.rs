//! Direct 2D convolution kernels on `f32` slices: the forward pass, the
//! input gradient and the weight gradient, as im2col/col2im + gemm.
//!
//! Layouts are row-major and contiguous: input `[N, C_in, H, W]`, weight
//! `[C_out, C_in / groups, KH, KW]`, output `[N, C_out, OH, OW]`.
//!
//! Every group of every image is one gemm per block of output rows, so a
//! column buffer never holds more than [`COL_BUDGET`] floats, however large
//! the image. Work is split over (image, group) pairs when there are enough
//! of them for the thread pool; otherwise the gemm itself runs threaded.
//! Small output planes (under [`SMALL_PLANE`] pixels, the deep stages of a
//! backbone) are the exception: there several images share one column
//! matrix (at most 4 · [`COL_BUDGET`] floats) and one gemm, so the gemm is
//! wide enough to run at full speed; when that leaves a single gemm, its
//! column copies run on the thread pool beside the threaded gemm. Column
//! buffers come from a per-thread pool rather than a fresh allocation per
//! call, and outputs that the gemms overwrite whole are not cleared first.
//! Pointwise convolutions (1×1, stride 1, no padding) skip the column buffer
//! and multiply the input in place, and depthwise ones (one input and one
//! output channel per group) use a direct stencil instead of a gemm of
//! inner size `KH·KW`.
//!
//! The weight gradient accumulates per thread and the partial sums are added
//! at the end (batched small planes: one accumulator, threaded gemms);
//! results therefore differ from a sequential sum by rounding only.

use std::cell::RefCell;

use gemm::{Parallelism, gemm};
use rayon::prelude::*;

/// Largest column-buffer block, in floats (1 MiB, so that a block stays in
/// a core's L2 cache while the gemm reads it), per task. Measured on the
/// 2-core machine: 2^16, 2^18 and 2^22 floats give 96, 104 and 84 GFLOP/s
/// for conv3x3 64→64 at 8×64×128×128 (forward + both gradients).
pub const COL_BUDGET: usize = 1 << 18;

/// Output planes smaller than this many pixels are batched: several images
/// share one gemm, whose columns then fill the micro-kernel's register
/// tiles. One image of ResNet-18's last stage at 128×128 input is 4×4 = 16
/// columns, a quarter of a tile; batching its 8 images took its training
/// step from 377 ms to 327 ms (one run each, the same hour; `cargo bench
/// --workspace --bench resnet18`).
pub const SMALL_PLANE: usize = 256;

/// The shape of one convolution: everything the kernels need, checked once.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvGeometry {
    /// Batch size.
    pub batch: usize,
    /// Input channels.
    pub c_in: usize,
    /// Input height and width.
    pub input: [usize; 2],
    /// Output channels.
    pub c_out: usize,
    /// Kernel height and width.
    pub kernel: [usize; 2],
    /// Stride (rows, columns).
    pub stride: [usize; 2],
    /// Padding before the first row and column (the end padding only
    /// changes the output size, which is stored in `output`).
    pub pad: [usize; 2],
    /// Dilation (rows, columns).
    pub dilation: [usize; 2],
    /// Channel groups.
    pub groups: usize,
    /// Output height and width.
    pub output: [usize; 2],
}

/// Why a convolution's shapes do not fit together.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvShapeError {
    /// A stride, dilation or group count of zero.
    #[error("convolution {what} must be non-zero")]
    Zero {
        /// Which setting.
        what: &'static str,
    },
    /// The channels do not divide into the groups.
    #[error(
        "convolution channels do not match: input {c_in}, weight {w_in} per group × {groups} groups, {c_out} outputs"
    )]
    Channels {
        /// Input channels.
        c_in: usize,
        /// Weight input channels per group.
        w_in: usize,
        /// Groups.
        groups: usize,
        /// Output channels.
        c_out: usize,
    },
    /// The (padded) input is smaller than the dilated kernel.
    #[error("convolution input {input:?} (padded) is smaller than the dilated kernel {kernel:?}")]
    TooSmall {
        /// Padded input size.
        input: [usize; 2],
        /// Dilated kernel extent.
        kernel: [usize; 2],
    },
}

impl ConvGeometry {
    /// Builds the geometry from the input and weight shapes and burn-style
    /// options (`padding` as `(begin, end)` pairs).
    pub fn new(
        x: [usize; 4],
        w: [usize; 4],
        stride: [usize; 2],
        padding: [(usize, usize); 2],
        dilation: [usize; 2],
        groups: usize,
    ) -> Result<Self, ConvShapeError> {
        for (what, v) in [
            ("stride", stride[0].min(stride[1])),
            ("dilation", dilation[0].min(dilation[1])),
            ("groups", groups),
        ] {
            if v == 0 {
                return Err(ConvShapeError::Zero { what });
            }
        }
        let [batch, c_in, h, wd] = x;
        let [c_out, w_in, kh, kw] = w;
        if w_in * groups != c_in || c_out % groups != 0 || c_out == 0 || w_in == 0 {
            return Err(ConvShapeError::Channels {
                c_in,
                w_in,
                groups,
                c_out,
            });
        }
        let padded = [
            h + padding[0].0 + padding[0].1,
            wd + padding[1].0 + padding[1].1,
        ];
        let extent = [
            dilation[0] * kh.saturating_sub(1) + 1,
            dilation[1] * kw.saturating_sub(1) + 1,
        ];
        if kh == 0 || kw == 0 || padded[0] < extent[0] || padded[1] < extent[1] {
            return Err(ConvShapeError::TooSmall {
                input: padded,
                kernel: extent,
            });
        }
        Ok(Self {
            batch,
            c_in,
            input: [h, wd],
            c_out,
            kernel: [kh, kw],
            stride,
            pad: [padding[0].0, padding[1].0],
            dilation,
            groups,
            output: [
                (padded[0] - extent[0]) / stride[0] + 1,
                (padded[1] - extent[1]) / stride[1] + 1,
            ],
        })
    }

    /// Input channels per group.
    pub fn cg(&self) -> usize {
        self.c_in / self.groups
    }

    /// Output channels per group.
    pub fn og(&self) -> usize {
        self.c_out / self.groups
    }

    /// Rows of the column matrix: `C_in / groups · KH · KW`.
    pub fn k(&self) -> usize {
        self.cg() * self.kernel[0] * self.kernel[1]
    }

    /// Input pixels per channel.
    pub fn in_plane(&self) -> usize {
        self.input[0] * self.input[1]
    }

    /// Output pixels per channel.
    pub fn out_plane(&self) -> usize {
        self.output[0] * self.output[1]
    }

    /// Elements of the input, weight and output tensors.
    pub fn sizes(&self) -> (usize, usize, usize) {
        (
            self.batch * self.c_in * self.in_plane(),
            self.c_out * self.k(),
            self.batch * self.c_out * self.out_plane(),
        )
    }

    /// Multiply-adds of the forward pass (each gradient costs the same).
    pub fn macs(&self) -> usize {
        self.batch * self.c_out * self.out_plane() * self.k()
    }

    /// 1×1, stride 1, no padding on either side: the input is its own
    /// column matrix (`output == input`; `pad` holds only the leading
    /// padding, so padding at the end shows as a larger output).
    fn pointwise(&self) -> bool {
        self.kernel == [1, 1]
            && self.stride == [1, 1]
            && self.pad == [0, 0]
            && self.output == self.input
    }

    /// One input and one output channel per group.
    fn depthwise(&self) -> bool {
        self.groups > 1 && self.cg() == 1 && self.og() == 1
    }

    /// The blocks of output rows, as `(first row, rows)`.
    fn row_blocks(&self) -> impl Iterator<Item = (usize, usize)> + use<> {
        let (n, step) = (self.output[0], self.rows_per_block());
        (0..n)
            .step_by(step)
            .map(move |oy0| (oy0, step.min(n - oy0)))
    }

    /// Output rows per column block.
    fn rows_per_block(&self) -> usize {
        let per_row = self.k() * self.output[1];
        (COL_BUDGET / per_row.max(1)).clamp(1, self.output[0])
    }

    /// Images per gemm: 1, or for small output planes of ungrouped
    /// convolutions enough images to give the gemm [`SMALL_PLANE`] columns,
    /// as long as their column matrix stays within 4 · [`COL_BUDGET`].
    fn images_per_gemm(&self) -> usize {
        let np = self.out_plane();
        if self.groups > 1 || np == 0 || np >= SMALL_PLANE {
            1
        } else {
            let cap = (4 * COL_BUDGET) / (self.k() * np).max(1);
            SMALL_PLANE.div_ceil(np).min(self.batch).min(cap).max(1)
        }
    }

    /// For output column `ox`, the input column of kernel column `kx`
    /// (`None` in the padding). The kernels work on whole row ranges from
    /// [`Self::valid_cols`]; the reference convolution of the tests uses this.
    #[cfg(test)]
    fn in_col(&self, ox: usize, kx: usize) -> Option<usize> {
        (ox * self.stride[1] + kx * self.dilation[1])
            .checked_sub(self.pad[1])
            .filter(|&i| i < self.input[1])
    }

    /// For output row `oy`, the input row of kernel row `ky` (`None` in the
    /// padding).
    #[inline]
    fn in_row(&self, oy: usize, ky: usize) -> Option<usize> {
        (oy * self.stride[0] + ky * self.dilation[0])
            .checked_sub(self.pad[0])
            .filter(|&i| i < self.input[0])
    }

    /// The range of output columns whose kernel column `kx` lands inside the
    /// input: `ox` in `lo..hi`.
    fn valid_cols(&self, kx: usize) -> (usize, usize) {
        let [_, w] = self.input;
        let off = kx * self.dilation[1];
        let s = self.stride[1];
        // ox * s + off >= pad  <=>  ox >= ceil((pad - off) / s)
        let lo = self.pad[1].saturating_sub(off).div_ceil(s);
        // ox * s + off - pad < w  <=>  ox * s < w + pad - off
        let hi = if w + self.pad[1] > off {
            (w + self.pad[1] - off).div_ceil(s)
        } else {
            0
        };
        (
            lo.min(self.output[1]),
            hi.min(self.output[1]).max(lo.min(self.output[1])),
        )
    }
}

fn threads() -> usize {
    rayon::current_num_threads().max(1)
}

/// `n` zeros, written by the thread pool: output buffers are allocated on
/// the calling thread, where a plain `vec![0.0; n]` clears (and, for fresh
/// memory, faults in) tens of megabytes while the pool waits.
pub(crate) fn zeroed(n: usize) -> Vec<f32> {
    let mut v = Vec::with_capacity(n);
    if n < 1 << 16 || threads() == 1 {
        v.resize(n, 0.0);
    } else {
        v.par_extend(rayon::iter::repeat_n(0.0f32, n));
    }
    v
}

/// A vector of `n` values written by `f(task, piece)` over its
/// `chunk`-sized pieces (the last may be shorter), in parallel or not,
/// without clearing it first: for outputs that are overwritten anyway, the
/// clearing pass of [`zeroed`] is a write over the whole buffer for
/// nothing (3–5 % of a ResNet-18 training step, from `perf`).
///
/// # Safety
/// `f` must write every value of the piece it is given (`chunk` must be
/// non-zero when `n` is).
pub(crate) unsafe fn filled<F>(n: usize, chunk: usize, parallel: bool, f: F) -> Vec<f32>
where
    F: Fn(usize, &mut [std::mem::MaybeUninit<f32>]) + Sync + Send,
{
    let mut v = Vec::with_capacity(n);
    let spare = &mut v.spare_capacity_mut()[..n];
    if n > 0 {
        assert!(chunk > 0, "filled: chunks of 0 values");
        for_each_chunk(spare, chunk, parallel && threads() > 1, f);
    }
    // SAFETY: the caller's `f` initialised all `n` values.
    unsafe { v.set_len(n) };
    v
}

thread_local! {
    /// Buffers [`Scratch`] hands out and takes back, per thread.
    static SCRATCH: RefCell<Vec<Vec<f32>>> = const { RefCell::new(Vec::new()) };
}

/// Buffers a thread keeps for reuse.
const SCRATCH_KEPT: usize = 4;

/// A working buffer of `len` floats from the thread's pool, returned to it
/// on drop: column matrices and gathered planes are rebuilt for every
/// convolution, and a fresh zeroed allocation each time cost a `memset`
/// and, for large ones, page faults (11 % of a ResNet-18 training step's
/// `perf` samples). Its values are unspecified (what the last user left);
/// every user overwrites all of them before reading.
struct Scratch(Vec<f32>);

impl Scratch {
    fn new(len: usize) -> Self {
        let mut buf = SCRATCH
            .with(|pool| pool.borrow_mut().pop())
            .unwrap_or_default();
        if buf.len() >= len {
            buf.truncate(len);
        } else {
            buf.resize(len, 0.0);
        }
        Self(buf)
    }
}

impl std::ops::Deref for Scratch {
    type Target = [f32];
    fn deref(&self) -> &[f32] {
        &self.0
    }
}

impl std::ops::DerefMut for Scratch {
    fn deref_mut(&mut self) -> &mut [f32] {
        &mut self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let buf = std::mem::take(&mut self.0);
        // `try_with`: the pool may already be gone at thread exit.
        let _ = SCRATCH.try_with(|pool| {
            let mut pool = pool.borrow_mut();
            if pool.len() < SCRATCH_KEPT {
                pool.push(buf);
            }
        });
    }
}

/// Row-major matrix view for [`gemm_acc`]: base pointer, row and column
/// strides.
#[derive(Clone, Copy)]
struct Mat {
    ptr: *const f32,
    rs: isize,
    cs: isize,
}

impl Mat {
    fn new(ptr: *const f32, rs: usize, cs: usize) -> Self {
        Self {
            ptr,
            rs: rs as isize,
            cs: cs as isize,
        }
    }
}

/// `dst[m×n] = (accumulate ? dst : 0) + lhs[m×k] · rhs[k×n]`.
///
/// # Safety
/// The views must cover `m×k`, `k×n` and `m×n` elements at their strides,
/// and `dst` must not alias the operands.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_acc(
    m: usize,
    n: usize,
    k: usize,
    dst: *mut f32,
    dst_rs: isize,
    lhs: Mat,
    rhs: Mat,
    accumulate: bool,
    par: Parallelism,
) {
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                for j in 0..n {
                    // SAFETY: in range by the caller's contract.
                    unsafe { *dst.offset(i as isize * dst_rs + j as isize) = 0.0 };
                }
            }
        }
        return;
    }
    // SAFETY: forwarded from the caller.
    unsafe {
        gemm(
            m, n, k, dst, 1, dst_rs, accumulate, lhs.ptr, lhs.cs, lhs.rs, rhs.ptr, rhs.cs, rhs.rs,
            1.0, 1.0, false, false, false, par,
        )
    }
}

/// Fills `col` (`K` rows of `rows·OW` values, `ld` apart) with the patches
/// of output rows `oy0..oy0+rows` of one group's input planes `x`
/// (`[C/groups, H, W]`).
fn im2col(g: &ConvGeometry, x: &[f32], oy0: usize, rows: usize, col: &mut [f32], ld: usize) {
    let [h, w] = g.input;
    let taps = g.kernel[0] * g.kernel[1];
    for ci in 0..g.cg() {
        im2col_channel(
            g,
            &x[ci * h * w..(ci + 1) * h * w],
            oy0,
            rows,
            &mut col[ci * taps * ld..],
            ld,
        );
    }
}

/// [`im2col`] for one input plane: its `KH·KW` rows of `col`, `ld` apart.
fn im2col_channel(
    g: &ConvGeometry,
    plane: &[f32],
    oy0: usize,
    rows: usize,
    col: &mut [f32],
    ld: usize,
) {
    let [kh, kw] = g.kernel;
    let w = g.input[1];
    let ow = g.output[1];
    let len = rows * ow;
    // Stride 1 and output rows as wide as the input's ("same" padding): the
    // patch row of a tap is the input shifted by a constant offset, so the
    // valid rows are one copy and only the border columns are zeroed after.
    // That avoids a copy call per row, most of the cost for small planes.
    let shifted = g.stride == [1, 1] && ow == w;
    for ky in 0..kh {
        for kx in 0..kw {
            let r = ky * kw + kx;
            let dst = &mut col[r * ld..r * ld + len];
            let (lo, hi) = g.valid_cols(kx);
            if shifted {
                im2col_shifted(g, plane, oy0, rows, ky, kx, (lo, hi), dst);
                continue;
            }
            for (j, oy) in (oy0..oy0 + rows).enumerate() {
                let out = &mut dst[j * ow..(j + 1) * ow];
                let Some(iy) = g.in_row(oy, ky) else {
                    out.fill(0.0);
                    continue;
                };
                let src = &plane[iy * w..(iy + 1) * w];
                out[..lo].fill(0.0);
                out[hi..].fill(0.0);
                if lo < hi {
                    let start = lo * g.stride[1] + kx * g.dilation[1] - g.pad[1];
                    copy_strided(&mut out[lo..hi], &src[start..], g.stride[1]);
                }
            }
        }
    }
}

/// `dst[i] = src[i · stride]`. Stride 2 (every downsampling layer) has its
/// own loop over fixed-size blocks of eight, which compiles to unrolled
/// moves without bounds checks, where `step_by` checked every value (most
/// of im2col's own time in a ResNet-18 step). `src` must hold
/// `(dst.len() − 1)·stride + 1` values.
#[inline]
fn copy_strided(dst: &mut [f32], src: &[f32], stride: usize) {
    let n = dst.len();
    if n == 0 {
        return;
    }
    debug_assert!(src.len() > (n - 1) * stride, "copy_strided: short source");
    match stride {
        1 => dst.copy_from_slice(&src[..n]),
        2 => {
            // Eight values from sixteen at a time, as fixed-size arrays
            // (no bounds checks); the rest one by one.
            let full = (n / 8).min(src.len() / 16);
            for (d, s) in dst[..8 * full]
                .chunks_exact_mut(8)
                .zip(src[..16 * full].chunks_exact(16))
            {
                let d: &mut [f32; 8] = d.try_into().expect("chunks of 8");
                let s: &[f32; 16] = s.try_into().expect("chunks of 16");
                for (l, d) in d.iter_mut().enumerate() {
                    *d = s[2 * l];
                }
            }
            for (i, d) in dst.iter_mut().enumerate().skip(8 * full) {
                *d = src[2 * i];
            }
        }
        _ => {
            for (d, v) in dst.iter_mut().zip(src.iter().step_by(stride)) {
                *d = *v;
            }
        }
    }
}

/// One tap's patch row for [`im2col`] at stride 1 with `OW = W`: output
/// pixel `(j, ox)` reads input `(oy0 + j + ky·d − p, ox + kx·d − p)`, a
/// constant offset within the valid rows and columns `lo..hi`.
#[allow(clippy::too_many_arguments)]
fn im2col_shifted(
    g: &ConvGeometry,
    plane: &[f32],
    oy0: usize,
    rows: usize,
    ky: usize,
    kx: usize,
    (lo, hi): (usize, usize),
    dst: &mut [f32],
) {
    let [h, w] = g.input;
    let ow = w;
    // Output rows j in j0..j1 read input rows inside the image.
    let row_off = ky * g.dilation[0];
    let j0 = (g.pad[0].saturating_sub(row_off))
        .saturating_sub(oy0)
        .min(rows);
    let j1 = (h + g.pad[0])
        .saturating_sub(row_off)
        .saturating_sub(oy0)
        .clamp(j0, rows);
    dst[..j0 * ow].fill(0.0);
    dst[j1 * ow..].fill(0.0);
    if j0 == j1 {
        return;
    }
    if lo >= hi {
        dst[j0 * ow..j1 * ow].fill(0.0);
        return;
    }
    let iy0 = oy0 + j0 + row_off - g.pad[0];
    // Input column of output column `lo`: `lo + kx·d − p ≥ 0` by `lo`'s
    // definition.
    let col0 = lo + kx * g.dilation[1] - g.pad[1];
    let (a, b) = (j0 * ow + lo, (j1 - 1) * ow + hi);
    let start = iy0 * w + col0;
    dst[a..b].copy_from_slice(&plane[start..start + (b - a)]);
    // The copy wrapped the neighbouring rows into the border columns.
    for row in dst[j0 * ow..j1 * ow].chunks_exact_mut(ow) {
        row[..lo].fill(0.0);
        row[hi..].fill(0.0);
    }
}

/// Adds the column matrix `col` (`K` rows of `rows·OW` values, `ld` apart,
/// as built by [`im2col`]) back into one group's input planes `dx`.
fn col2im_add(g: &ConvGeometry, col: &[f32], oy0: usize, rows: usize, dx: &mut [f32], ld: usize) {
    let [kh, kw] = g.kernel;
    let [h, w] = g.input;
    let ow = g.output[1];
    let len = rows * ow;
    for ci in 0..g.cg() {
        let plane = &mut dx[ci * h * w..(ci + 1) * h * w];
        for ky in 0..kh {
            for kx in 0..kw {
                let r = (ci * kh + ky) * kw + kx;
                let src = &col[r * ld..r * ld + len];
                let (lo, hi) = g.valid_cols(kx);
                if lo >= hi {
                    continue;
                }
                for (j, oy) in (oy0..oy0 + rows).enumerate() {
                    let Some(iy) = g.in_row(oy, ky) else {
                        continue;
                    };
                    let row = &src[j * ow + lo..j * ow + hi];
                    let dst = &mut plane[iy * w..(iy + 1) * w];
                    let start = lo * g.stride[1] + kx * g.dilation[1] - g.pad[1];
                    if g.stride[1] == 1 {
                        for (d, v) in dst[start..start + hi - lo].iter_mut().zip(row) {
                            *d += *v;
                        }
                    } else {
                        for (d, v) in dst[start..].iter_mut().step_by(g.stride[1]).zip(row) {
                            *d += *v;
                        }
                    }
                }
            }
        }
    }
}

/// How to spread `tasks` independent jobs: in parallel with single-threaded
/// gemms, or one after another with threaded gemms.
fn plan(tasks: usize) -> (bool, Parallelism) {
    let t = threads();
    if t == 1 {
        (false, Parallelism::None)
    } else if tasks >= t {
        (true, Parallelism::None)
    } else {
        (false, Parallelism::Rayon(t))
    }
}

/// Whether a gemm run with `par` uses the thread pool, so the copies around
/// it should too.
fn threaded(par: Parallelism) -> bool {
    matches!(par, Parallelism::Rayon(t) if t > 1)
}

/// Runs `f(task, chunk)` over the `chunk`-sized pieces of `out`, in parallel
/// or not.
fn for_each_chunk<T, F>(out: &mut [T], chunk: usize, parallel: bool, f: F)
where
    T: Send,
    F: Fn(usize, &mut [T]) + Sync + Send,
{
    if chunk == 0 {
        return;
    }
    if parallel {
        out.par_chunks_mut(chunk)
            .enumerate()
            .for_each(|(i, c)| f(i, c));
    } else {
        out.chunks_mut(chunk).enumerate().for_each(|(i, c)| f(i, c));
    }
}

/// The forward pass: `out = conv(x, weight) + bias`.
///
/// Panics if the slices do not have the sizes of `g` (callers build `g`
/// from the tensors' own shapes).
pub fn conv2d_forward(
    g: &ConvGeometry,
    x: &[f32],
    weight: &[f32],
    bias: Option<&[f32]>,
) -> Vec<f32> {
    let (nx, nw, ny) = g.sizes();
    assert_eq!(
        (x.len(), weight.len()),
        (nx, nw),
        "conv2d_forward: slice sizes"
    );
    let mut out = if g.depthwise() {
        let mut out = zeroed(ny);
        depthwise_forward(g, x, weight, &mut out);
        out
    } else if g.images_per_gemm() > 1 {
        forward_batched(g, x, weight)
    } else {
        let (og, cg, k, np) = (g.og(), g.cg(), g.k(), g.out_plane());
        let (parallel, par) = plan(g.batch * g.groups);
        let rows_block = g.rows_per_block();
        let fill = |task: usize, piece: &mut [std::mem::MaybeUninit<f32>]| {
            let dst = piece.as_mut_ptr().cast::<f32>();
            let (b, grp) = (task / g.groups, task % g.groups);
            let xg = &x[(b * g.c_in + grp * cg) * g.in_plane()..][..cg * g.in_plane()];
            let wg = &weight[grp * og * k..(grp + 1) * og * k];
            let lhs = Mat::new(wg.as_ptr(), k, 1);
            if g.pointwise() {
                let rhs = Mat::new(xg.as_ptr(), np, 1);
                // SAFETY: dst is og×np, wg og×k, xg k×np (k = cg).
                unsafe { gemm_acc(og, np, k, dst, np as isize, lhs, rhs, false, par) };
                return;
            }
            let ow = g.output[1];
            let mut col = Scratch::new(k * rows_block * ow);
            for (oy0, rows) in g.row_blocks() {
                let len = rows * ow;
                im2col(g, xg, oy0, rows, &mut col[..k * len], len);
                let rhs = Mat::new(col.as_ptr(), len, 1);
                // SAFETY: dst block is og×len at row stride np, col k×len.
                unsafe {
                    gemm_acc(
                        og,
                        len,
                        k,
                        dst.add(oy0 * ow),
                        np as isize,
                        lhs,
                        rhs,
                        false,
                        par,
                    )
                };
            }
        };
        // SAFETY: every piece (one image's group of `og` planes) is written
        // whole by its gemms with `accumulate` false: the pointwise one at
        // once, the others block of rows by block. (gemm-common 0.19 copies
        // a partial edge tile of `dst` into its scratch before storing it,
        // but with `accumulate` false, alpha 0, the copied values are never
        // used.)
        unsafe { filled(ny, og * np, parallel, fill) }
    };
    if let Some(bias) = bias {
        assert_eq!(bias.len(), g.c_out, "conv2d_forward: bias size");
        let np = g.out_plane();
        // One task per image: the planes are large enough to amortise it.
        for_each_chunk(&mut out, g.c_out * np, threads() > 1, |_, image| {
            image
                .chunks_mut(np)
                .zip(bias)
                .for_each(|(plane, b)| plane.iter_mut().for_each(|v| *v += b));
        });
    }
    out
}

/// The gradient of the loss with respect to the input, given the gradient
/// `dy` of the output.
pub fn conv2d_input_grad(g: &ConvGeometry, weight: &[f32], dy: &[f32]) -> Vec<f32> {
    let (nx, nw, ny) = g.sizes();
    assert_eq!(
        (weight.len(), dy.len()),
        (nw, ny),
        "conv2d_input_grad: slice sizes"
    );
    if let Some((gt, wt)) = transposed(g, weight) {
        return conv2d_forward(&gt, dy, &wt, None);
    }
    let mut dx = zeroed(nx);
    if g.depthwise() {
        depthwise_input_grad(g, weight, dy, &mut dx);
        return dx;
    }
    if g.images_per_gemm() > 1 {
        input_grad_batched(g, weight, dy, &mut dx);
        return dx;
    }
    let (og, cg, k, np) = (g.og(), g.cg(), g.k(), g.out_plane());
    let (parallel, par) = plan(g.batch * g.groups);
    let rows_block = g.rows_per_block();
    for_each_chunk(&mut dx, cg * g.in_plane(), parallel, |task, dst| {
        let (b, grp) = (task / g.groups, task % g.groups);
        let dyg = &dy[(b * g.c_out + grp * og) * np..][..og * np];
        let wg = &weight[grp * og * k..(grp + 1) * og * k];
        // W_gᵀ: [k, og].
        let lhs = Mat::new(wg.as_ptr(), 1, k);
        if g.pointwise() {
            let rhs = Mat::new(dyg.as_ptr(), np, 1);
            // SAFETY: dst is k×np (k = cg, np = H·W), W_gᵀ k×og, dy og×np.
            unsafe {
                gemm_acc(
                    k,
                    np,
                    og,
                    dst.as_mut_ptr(),
                    np as isize,
                    lhs,
                    rhs,
                    false,
                    par,
                )
            };
            return;
        }
        let ow = g.output[1];
        let mut col = Scratch::new(k * rows_block * ow);
        for (oy0, rows) in g.row_blocks() {
            let len = rows * ow;
            let rhs = Mat::new(dyg[oy0 * ow..].as_ptr(), np, 1);
            // SAFETY: col is k×len, W_gᵀ k×og, dy block og×len at stride np.
            unsafe {
                gemm_acc(
                    k,
                    len,
                    og,
                    col.as_mut_ptr(),
                    len as isize,
                    lhs,
                    rhs,
                    false,
                    par,
                )
            };
            col2im_add(g, &col[..k * len], oy0, rows, dst, len);
        }
    });
    dx
}

/// For a stride-1 convolution whose padding is at most the dilated kernel
/// extent, the input gradient is itself a forward convolution: of `dy`,
/// with the kernel flipped and its channel axes swapped within each group,
/// padded by `extent - 1 - pad`. That runs at forward-pass speed, where
/// gemm + col2im would write and re-read a column matrix of `K` rows.
/// Returns that convolution's geometry and weight.
fn transposed(g: &ConvGeometry, weight: &[f32]) -> Option<(ConvGeometry, Vec<f32>)> {
    if g.stride != [1, 1] {
        return None;
    }
    let [kh, kw] = g.kernel;
    let ext = [g.dilation[0] * (kh - 1), g.dilation[1] * (kw - 1)];
    // Stride 1: output = input + pad_begin + pad_end - extent.
    let pad_end = [
        (g.output[0] + ext[0]).checked_sub(g.input[0] + g.pad[0])?,
        (g.output[1] + ext[1]).checked_sub(g.input[1] + g.pad[1])?,
    ];
    let padding = [
        (
            ext[0].checked_sub(g.pad[0])?,
            ext[0].checked_sub(pad_end[0])?,
        ),
        (
            ext[1].checked_sub(g.pad[1])?,
            ext[1].checked_sub(pad_end[1])?,
        ),
    ];
    let (cg, og, taps) = (g.cg(), g.og(), kh * kw);
    let gt = ConvGeometry::new(
        [g.batch, g.c_out, g.output[0], g.output[1]],
        [g.c_in, og, kh, kw],
        [1, 1],
        padding,
        g.dilation,
        g.groups,
    )
    .ok()?;
    debug_assert_eq!(gt.output, g.input);
    // One task per group and block of `cb` input channels: their `og`
    // flipped kernels each. Per output channel the block's source kernels
    // are one contiguous run, where one input channel at a time read a
    // strided 9 floats per cache line.
    let cb = [32, 16, 8, 4, 2, 1]
        .into_iter()
        .find(|b| cg % b == 0)
        .unwrap_or(1);
    // SAFETY: a piece is `cb` input channels × `og` output channels ×
    // `taps`, and every (i, co, tap) of it is written.
    let wt = unsafe {
        filled(weight.len(), cb * og * taps, true, |task, dst| {
            let (grp, ci0) = (task / (cg / cb), task % (cg / cb) * cb);
            for co in 0..og {
                let src = &weight[((grp * og + co) * cg + ci0) * taps..][..cb * taps];
                for (i, s) in src.chunks_exact(taps).enumerate() {
                    let d = &mut dst[(i * og + co) * taps..][..taps];
                    for (d, s) in d.iter_mut().zip(s.iter().rev()) {
                        d.write(*s);
                    }
                }
            }
        })
    };
    Some((gt, wt))
}

/// The gradients of the loss with respect to the weight and the bias
/// (`Σ dy` over batch and pixels), given the input `x` and the output
/// gradient `dy`.
pub fn conv2d_weight_grad(g: &ConvGeometry, x: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let (nx, nw, ny) = g.sizes();
    assert_eq!(
        (x.len(), dy.len()),
        (nx, ny),
        "conv2d_weight_grad: slice sizes"
    );
    let np = g.out_plane();
    let db: Vec<f32> = (0..g.c_out)
        .into_par_iter()
        .map(|c| {
            (0..g.batch)
                .map(|b| dy[(b * g.c_out + c) * np..][..np].iter().sum::<f32>())
                .sum()
        })
        .collect();
    if g.depthwise() {
        return (depthwise_weight_grad(g, x, dy), db);
    }
    let t = threads();
    let per_gemm = g.images_per_gemm();
    // Split the batch into at most `t` parts, each with its own accumulator,
    // unless the images are batched into wide gemms: those run threaded
    // into one accumulator (the deep layers' weights are the largest, and
    // per-part copies of them cost a pass each to clear and to add).
    let parts = if per_gemm == 1 && t > 1 && g.batch >= t {
        t
    } else {
        1
    };
    let par = if parts == 1 && t > 1 {
        Parallelism::Rayon(t)
    } else {
        Parallelism::None
    };
    let per = g.batch.div_ceil(parts);
    let partial = |p: usize| -> Vec<f32> {
        let mut dw = zeroed(nw);
        let mut started = false;
        let (mut b, end) = (p * per, ((p + 1) * per).min(g.batch));
        while b < end {
            if per_gemm > 1 {
                let n = per_gemm.min(end - b);
                weight_grad_images(g, x, dy, b, n, &mut dw, started, par);
                b += n;
            } else {
                weight_grad_image(g, x, dy, b, &mut dw, started, par);
                b += 1;
            }
            started = true;
        }
        dw
    };
    let mut sums: Vec<Vec<f32>> = if parts > 1 {
        (0..parts).into_par_iter().map(partial).collect()
    } else {
        vec![partial(0)]
    };
    let mut dw = sums.swap_remove(0);
    for s in sums {
        dw.iter_mut().zip(s).for_each(|(a, b)| *a += b);
    }
    (dw, db)
}

/// Adds image `b`'s contribution to `dw` (overwriting it when `accumulate`
/// is false).
fn weight_grad_image(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    b: usize,
    dw: &mut [f32],
    accumulate: bool,
    par: Parallelism,
) {
    let (og, cg, k, np) = (g.og(), g.cg(), g.k(), g.out_plane());
    let ow = g.output[1];
    let rows_block = g.rows_per_block();
    let mut col = Scratch::new(if g.pointwise() {
        0
    } else {
        k * rows_block * ow
    });
    for grp in 0..g.groups {
        let xg = &x[(b * g.c_in + grp * cg) * g.in_plane()..][..cg * g.in_plane()];
        let dyg = &dy[(b * g.c_out + grp * og) * np..][..og * np];
        let dst = dw[grp * og * k..(grp + 1) * og * k].as_mut_ptr();
        if g.pointwise() {
            let lhs = Mat::new(dyg.as_ptr(), np, 1);
            // xᵀ: [np, cg].
            let rhs = Mat::new(xg.as_ptr(), 1, np);
            // SAFETY: dst og×k (k = cg), dy og×np, xᵀ np×k.
            unsafe { gemm_acc(og, k, np, dst, k as isize, lhs, rhs, accumulate, par) };
            continue;
        }
        let mut acc = accumulate;
        for (oy0, rows) in g.row_blocks() {
            let len = rows * ow;
            im2col(g, xg, oy0, rows, &mut col[..k * len], len);
            let lhs = Mat::new(dyg[oy0 * ow..].as_ptr(), np, 1);
            let rhs = Mat::new(col.as_ptr(), 1, len);
            // SAFETY: dst og×k, dy block og×len at stride np, colᵀ len×k.
            unsafe { gemm_acc(og, k, len, dst, k as isize, lhs, rhs, acc, par) };
            acc = true;
        }
    }
}

// ---------------------------------------------------------------------------
// Small output planes: several images per gemm (ungrouped convolutions).

// These copies run on the thread pool (`parallel`) when their gemm does:
// then there is a single task, and a serial copy on the calling thread
// would leave the pool idle (7 % of a ResNet-18 training step's wall time,
// from `perf`, before they did).

/// The `channels` planes of `np` values of images `b0..b0 + n` of `src`
/// (`[N, channels, np]`), as one `[channels, n·np]` matrix.
fn gather_images(
    src: &[f32],
    b0: usize,
    n: usize,
    (channels, np): (usize, usize),
    parallel: bool,
) -> Scratch {
    let cols = n * np;
    let mut dst = Scratch::new(channels * cols);
    for_each_chunk(&mut dst, cols, parallel, |c, row| {
        for (j, seg) in row.chunks_exact_mut(np).enumerate() {
            seg.copy_from_slice(&src[((b0 + j) * channels + c) * np..][..np]);
        }
    });
    dst
}

/// The inverse of [`gather_images`]: a `[channels, n·np]` matrix back into
/// contiguous images `dst` (`[n, channels, np]`), every value written.
fn scatter_images(
    src: &[f32],
    (channels, np): (usize, usize),
    dst: &mut [std::mem::MaybeUninit<f32>],
    parallel: bool,
) {
    let cols = dst.len() / channels;
    for_each_chunk(dst, channels * np, parallel, |j, image| {
        for (c, plane) in image.chunks_exact_mut(np).enumerate() {
            plane.write_copy_of_slice(&src[c * cols + j * np..][..np]);
        }
    });
}

/// The column matrix of images `b0..b0 + n`, side by side: `K` rows of
/// `n·OH·OW` values (whole output planes; the planes are small). In
/// parallel, one task per input channel (its `KH·KW` rows).
fn im2col_images(g: &ConvGeometry, x: &[f32], b0: usize, n: usize, parallel: bool) -> Scratch {
    let (np, plane) = (g.out_plane(), g.in_plane());
    let cols = n * np;
    let taps = g.kernel[0] * g.kernel[1];
    let mut col = Scratch::new(g.k() * cols);
    for_each_chunk(&mut col, taps * cols, parallel, |ci, rows| {
        for j in 0..n {
            let xj = &x[((b0 + j) * g.c_in + ci) * plane..][..plane];
            im2col_channel(g, xj, 0, g.output[0], &mut rows[j * np..], cols);
        }
    });
    col
}

/// [`conv2d_forward`] without the bias for small planes: one gemm per
/// [`ConvGeometry::images_per_gemm`] images.
fn forward_batched(g: &ConvGeometry, x: &[f32], weight: &[f32]) -> Vec<f32> {
    let (k, np, per) = (g.k(), g.out_plane(), g.images_per_gemm());
    let image_out = g.c_out * np;
    let (parallel, par) = plan(g.batch.div_ceil(per));
    let inner = threaded(par);
    let fill = |task: usize, dst: &mut [std::mem::MaybeUninit<f32>]| {
        let lhs = Mat::new(weight.as_ptr(), k, 1);
        let n = dst.len() / image_out;
        let cols = n * np;
        let col = im2col_images(g, x, task * per, n, inner);
        let mut prod = Scratch::new(g.c_out * cols);
        // SAFETY: prod is c_out×cols, weight c_out×k, col k×cols.
        unsafe {
            gemm_acc(
                g.c_out,
                cols,
                k,
                prod.as_mut_ptr(),
                cols as isize,
                lhs,
                Mat::new(col.as_ptr(), cols, 1),
                false,
                par,
            )
        };
        scatter_images(&prod, (g.c_out, np), dst, inner);
    };
    // SAFETY: `scatter_images` writes each piece's `n` images whole.
    unsafe { filled(g.batch * image_out, per * image_out, parallel, fill) }
}

/// [`conv2d_input_grad`]'s gemm + col2im path for small planes: one gemm
/// per [`ConvGeometry::images_per_gemm`] images.
fn input_grad_batched(g: &ConvGeometry, weight: &[f32], dy: &[f32], dx: &mut [f32]) {
    let (k, np, per) = (g.k(), g.out_plane(), g.images_per_gemm());
    let image_in = g.c_in * g.in_plane();
    let (parallel, par) = plan(g.batch.div_ceil(per));
    let inner = threaded(par);
    for_each_chunk(dx, per * image_in, parallel, |task, dst| {
        // Wᵀ: [k, c_out].
        let lhs = Mat::new(weight.as_ptr(), 1, k);
        let n = dst.len() / image_in;
        let cols = n * np;
        let dyc = gather_images(dy, task * per, n, (g.c_out, np), inner);
        let mut col = Scratch::new(k * cols);
        // SAFETY: col is k×cols, Wᵀ k×c_out, dyc c_out×cols.
        unsafe {
            gemm_acc(
                k,
                cols,
                g.c_out,
                col.as_mut_ptr(),
                cols as isize,
                lhs,
                Mat::new(dyc.as_ptr(), cols, 1),
                false,
                par,
            )
        };
        for_each_chunk(dst, image_in, inner, |j, image| {
            col2im_add(g, &col[j * np..], 0, g.output[0], image, cols);
        });
    });
}

/// Adds the contribution of images `b0..b0 + n` to `dw` (overwriting it
/// when `accumulate` is false) with one gemm: the small-plane form of
/// [`weight_grad_image`].
#[allow(clippy::too_many_arguments)]
fn weight_grad_images(
    g: &ConvGeometry,
    x: &[f32],
    dy: &[f32],
    b0: usize,
    n: usize,
    dw: &mut [f32],
    accumulate: bool,
    par: Parallelism,
) {
    let (k, cols) = (g.k(), n * g.out_plane());
    let inner = threaded(par);
    let dyc = gather_images(dy, b0, n, (g.c_out, g.out_plane()), inner);
    let col = im2col_images(g, x, b0, n, inner);
    // SAFETY: dw is c_out×k, dyc c_out×cols, colᵀ cols×k.
    unsafe {
        gemm_acc(
            g.c_out,
            k,
            cols,
            dw.as_mut_ptr(),
            k as isize,
            Mat::new(dyc.as_ptr(), cols, 1),
            Mat::new(col.as_ptr(), 1, cols),
            accumulate,
            par,
        )
    };
}

// ---------------------------------------------------------------------------
// Depthwise: one input and one output channel per group.

/// Calls `f(plane_index, out_plane)` for every (image, channel) plane of
/// `out`, in parallel.
fn planes<F>(out: &mut [f32], plane: usize, f: F)
where
    F: Fn(usize, &mut [f32]) + Sync + Send,
{
    for_each_chunk(out, plane, threads() > 1, f);
}

/// One kernel tap's contiguous run of one output row: output columns
/// `out.start..out.end` of row `oy` read input row `iy` from column `start`
/// on, every `stride` columns.
struct Span {
    tap: usize,
    oy: usize,
    iy: usize,
    out: std::ops::Range<usize>,
    start: usize,
}

/// Calls `f` for every (tap, output row) pair whose input row and columns
/// fall inside the image: the iteration every depthwise stencil shares.
fn for_each_span(g: &ConvGeometry, mut f: impl FnMut(Span)) {
    let [kh, kw] = g.kernel;
    for ky in 0..kh {
        for kx in 0..kw {
            let (lo, hi) = g.valid_cols(kx);
            if lo >= hi {
                continue;
            }
            let start = lo * g.stride[1] + kx * g.dilation[1] - g.pad[1];
            for oy in 0..g.output[0] {
                if let Some(iy) = g.in_row(oy, ky) {
                    f(Span {
                        tap: ky * kw + kx,
                        oy,
                        iy,
                        out: lo..hi,
                        start,
                    });
                }
            }
        }
    }
}

/// `dst[j] += t · src[start + j·stride]`, contiguous when `stride` is 1 (so
/// that it vectorises).
fn axpy_from(dst: &mut [f32], src: &[f32], start: usize, stride: usize, t: f32) {
    if stride == 1 {
        let src = &src[start..start + dst.len()];
        dst.iter_mut().zip(src).for_each(|(o, v)| *o += t * v);
    } else {
        let src = src[start..].iter().step_by(stride);
        dst.iter_mut().zip(src).for_each(|(o, v)| *o += t * v);
    }
}

/// `dst[start + j·stride] += t · src[j]`.
fn axpy_into(dst: &mut [f32], start: usize, stride: usize, src: &[f32], t: f32) {
    if stride == 1 {
        let dst = &mut dst[start..start + src.len()];
        dst.iter_mut().zip(src).for_each(|(o, v)| *o += t * v);
    } else {
        let dst = dst[start..].iter_mut().step_by(stride);
        dst.zip(src).for_each(|(o, v)| *o += t * v);
    }
}

/// `Σ_j a[j] · b[start + j·stride]`.
fn dot_from(a: &[f32], b: &[f32], start: usize, stride: usize) -> f32 {
    if stride == 1 {
        a.iter()
            .zip(&b[start..start + a.len()])
            .map(|(x, y)| x * y)
            .sum()
    } else {
        a.iter()
            .zip(b[start..].iter().step_by(stride))
            .map(|(x, y)| x * y)
            .sum()
    }
}

fn depthwise_forward(g: &ConvGeometry, x: &[f32], weight: &[f32], out: &mut [f32]) {
    let taps = g.kernel[0] * g.kernel[1];
    let (hw, np, ow, w) = (g.in_plane(), g.out_plane(), g.output[1], g.input[1]);
    planes(out, np, |i, dst| {
        let c = i % g.c_out;
        let src = &x[i * hw..(i + 1) * hw];
        let taps = &weight[c * taps..(c + 1) * taps];
        for_each_span(g, |span| {
            let t = taps[span.tap];
            let row = &src[span.iy * w..(span.iy + 1) * w];
            let d = &mut dst[span.oy * ow + span.out.start..span.oy * ow + span.out.end];
            axpy_from(d, row, span.start, g.stride[1], t);
        });
    });
}

fn depthwise_input_grad(g: &ConvGeometry, weight: &[f32], dy: &[f32], dx: &mut [f32]) {
    let taps = g.kernel[0] * g.kernel[1];
    let (hw, np, ow, w) = (g.in_plane(), g.out_plane(), g.output[1], g.input[1]);
    planes(dx, hw, |i, dst| {
        let c = i % g.c_in;
        let src = &dy[i * np..(i + 1) * np];
        let taps = &weight[c * taps..(c + 1) * taps];
        for_each_span(g, |span| {
            let t = taps[span.tap];
            let grad = &src[span.oy * ow + span.out.start..span.oy * ow + span.out.end];
            let row = &mut dst[span.iy * w..(span.iy + 1) * w];
            axpy_into(row, span.start, g.stride[1], grad, t);
        });
    });
}

fn depthwise_weight_grad(g: &ConvGeometry, x: &[f32], dy: &[f32]) -> Vec<f32> {
    let taps = g.kernel[0] * g.kernel[1];
    let (hw, np, ow, w) = (g.in_plane(), g.out_plane(), g.output[1], g.input[1]);
    let mut dw = vec![0.0f32; g.c_out * taps];
    // One task per channel: it sums over the batch itself, so no partial
    // accumulators are needed.
    planes(&mut dw, taps, |c, dst| {
        for b in 0..g.batch {
            let i = b * g.c_in + c;
            let src = &x[i * hw..(i + 1) * hw];
            let grad = &dy[i * np..(i + 1) * np];
            for_each_span(g, |span| {
                let row = &src[span.iy * w..(span.iy + 1) * w];
                let gr = &grad[span.oy * ow + span.out.start..span.oy * ow + span.out.end];
                dst[span.tap] += dot_from(gr, row, span.start, g.stride[1]);
            });
        }
    });
    dw
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Direct loops over every output pixel and kernel tap: the forward
    /// output and, for an output gradient `dy`, the input and weight
    /// gradients by scattering. The reference for every kernel.
    fn naive(g: &ConvGeometry, x: &[f32], w: &[f32], dy: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let [kh, kw] = g.kernel;
        let (cg, og) = (g.cg(), g.og());
        let (nx, nw, ny) = g.sizes();
        let (mut out, mut dx, mut dw) = (vec![0.0f64; ny], vec![0.0f64; nx], vec![0.0f64; nw]);
        for b in 0..g.batch {
            for co in 0..g.c_out {
                let grp = co / og;
                for oy in 0..g.output[0] {
                    for ox in 0..g.output[1] {
                        let oi = ((b * g.c_out + co) * g.output[0] + oy) * g.output[1] + ox;
                        for ci in 0..cg {
                            for ky in 0..kh {
                                for kx in 0..kw {
                                    let (Some(iy), Some(ix)) = (g.in_row(oy, ky), g.in_col(ox, kx))
                                    else {
                                        continue;
                                    };
                                    let xi = ((b * g.c_in + grp * cg + ci) * g.input[0] + iy)
                                        * g.input[1]
                                        + ix;
                                    let wi = ((co * cg + ci) * kh + ky) * kw + kx;
                                    out[oi] += (x[xi] * w[wi]) as f64;
                                    dx[xi] += (w[wi] * dy[oi]) as f64;
                                    dw[wi] += (x[xi] * dy[oi]) as f64;
                                }
                            }
                        }
                    }
                }
            }
        }
        let f = |v: Vec<f64>| v.into_iter().map(|v| v as f32).collect();
        (f(out), f(dx), f(dw))
    }

    fn data(n: usize, seed: u32) -> Vec<f32> {
        // A small LCG: the values only need to be varied and reproducible.
        let mut s = seed.wrapping_mul(2654435761).wrapping_add(12345);
        (0..n)
            .map(|_| {
                s = s.wrapping_mul(1664525).wrapping_add(1013904223);
                (s >> 8) as f32 / (1u32 << 24) as f32 - 0.5
            })
            .collect()
    }

    fn close(a: &[f32], b: &[f32], tol: f32) {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-6);
        for (i, (x, y)) in a.iter().zip(b).enumerate() {
            assert!(
                (x - y).abs() <= tol * scale,
                "element {i}: {x} vs {y} (scale {scale})"
            );
        }
    }

    /// Input shape, weight shape, stride, padding, dilation, groups.
    type Case = (
        [usize; 4],
        [usize; 4],
        [usize; 2],
        [(usize, usize); 2],
        [usize; 2],
        usize,
    );

    /// Checks all three kernels against [`naive`] on varied data.
    fn check((x, w, s, p, d, groups): Case) {
        let g = ConvGeometry::new(x, w, s, p, d, groups).unwrap();
        let (nx, nw, ny) = g.sizes();
        let (xs, ws, bias, dy) = (data(nx, 1), data(nw, 2), data(g.c_out, 3), data(ny, 4));
        let (mut want, want_dx, want_dw) = naive(&g, &xs, &ws, &dy);
        for (i, v) in want.iter_mut().enumerate() {
            *v += bias[(i / g.out_plane()) % g.c_out];
        }
        close(&conv2d_forward(&g, &xs, &ws, Some(&bias)), &want, 1e-5);
        close(&conv2d_input_grad(&g, &ws, &dy), &want_dx, 1e-5);
        let (dw, db) = conv2d_weight_grad(&g, &xs, &dy);
        close(&dw, &want_dw, 1e-5);
        let want_db: Vec<f32> = (0..g.c_out)
            .map(|c| {
                (0..g.batch)
                    .flat_map(|b| dy[(b * g.c_out + c) * g.out_plane()..][..g.out_plane()].iter())
                    .sum()
            })
            .collect();
        close(&db, &want_db, 1e-5);
    }

    const P1: [(usize, usize); 2] = [(1, 1), (1, 1)];
    const P0: [(usize, usize); 2] = [(0, 0), (0, 0)];

    /// What each case covers, and the case.
    #[rustfmt::skip]
    const CASES: &[(&str, Case)] = &[
        ("3×3 padded", ([2, 3, 7, 6], [4, 3, 3, 3], [1, 1], P1, [1, 1], 1)),
        ("stride 2, asymmetric padding", ([3, 2, 9, 8], [5, 2, 3, 2], [2, 2], [(1, 0), (0, 1)], [1, 1], 1)),
        ("7×7, stride (2, 3)", ([1, 2, 8, 9], [3, 2, 7, 7], [2, 3], [(3, 3), (3, 2)], [1, 1], 1)),
        ("dilation 2", ([2, 3, 11, 10], [2, 3, 3, 3], [1, 1], [(2, 2), (2, 2)], [2, 2], 1)),
        ("dilation (1, 4), stride (2, 1)", ([1, 2, 9, 9], [2, 2, 3, 3], [2, 1], [(0, 0), (4, 4)], [1, 4], 1)),
        ("2 groups", ([2, 6, 7, 7], [4, 3, 3, 3], [1, 1], P1, [1, 1], 2)),
        ("2 groups of 8 channels (flipped in blocks of 8)", ([2, 16, 5, 6], [6, 8, 3, 3], [1, 1], P1, [1, 1], 2)),
        ("depthwise, stride 2", ([3, 5, 8, 7], [5, 1, 3, 3], [2, 2], P1, [1, 1], 5)),
        ("depthwise 5×5, dilation 2", ([2, 4, 9, 9], [4, 1, 5, 5], [1, 1], [(2, 2), (2, 2)], [2, 2], 4)),
        ("channel multiplier 2 (grouped, not depthwise)", ([2, 3, 6, 6], [6, 1, 3, 3], [1, 1], P1, [1, 1], 3)),
        ("pointwise", ([3, 5, 4, 6], [7, 5, 1, 1], [1, 1], P0, [1, 1], 1)),
        ("strided pointwise", ([2, 4, 5, 5], [3, 4, 1, 1], [2, 2], P0, [1, 1], 1)),
        ("kernel larger than the input", ([2, 2, 2, 3], [3, 2, 5, 5], [1, 1], [(2, 2), (2, 2)], [1, 1], 1)),
        // Whole output rows see only zeros; the input gradient takes the
        // col2im path.
        ("padding wider than the kernel", ([1, 2, 3, 3], [2, 2, 3, 3], [1, 1], [(4, 4), (4, 4)], [1, 1], 1)),
    ];

    #[test]
    fn kernels_match_the_direct_loops() {
        for (what, case) in CASES {
            println!("{what}");
            check(*case);
        }
    }

    #[test]
    fn blocks_of_output_rows() {
        // K·OW large enough that one column block holds a few rows only.
        let case = ([1, 128, 11, 1100], [2, 128, 3, 3], [1, 1], P1, [1, 1], 1);
        let g = ConvGeometry::new(case.0, case.1, case.2, case.3, case.4, case.5).unwrap();
        assert!(g.rows_per_block() < g.output[0]);
        check(case);
    }

    #[test]
    fn small_planes_share_a_gemm() {
        // (case, images per gemm): chunks of 3, 3, 1 images; strided (the
        // input gradient's gemm + col2im path) in chunks of 2, 2, 1; both
        // again as a single chunk, whose copies run on the pool beside a
        // threaded gemm; and a plane just above the limit, one image per
        // gemm.
        let cases: [(Case, usize); 5] = [
            (([7, 3, 10, 10], [4, 3, 3, 3], [1, 1], P1, [1, 1], 1), 3),
            (([5, 2, 24, 24], [3, 2, 3, 3], [2, 2], P1, [1, 1], 1), 2),
            (([2, 3, 10, 10], [4, 3, 3, 3], [1, 1], P1, [1, 1], 1), 2),
            (([2, 2, 24, 24], [3, 2, 3, 3], [2, 2], P1, [1, 1], 1), 2),
            (([2, 3, 17, 16], [3, 3, 3, 3], [1, 1], P1, [1, 1], 1), 1),
        ];
        for (case, per) in cases {
            let g = ConvGeometry::new(case.0, case.1, case.2, case.3, case.4, case.5).unwrap();
            assert_eq!(g.images_per_gemm(), per, "{case:?}");
            check(case);
        }
    }

    #[test]
    fn shape_errors() {
        let e = ConvGeometry::new([1, 3, 8, 8], [4, 2, 3, 3], [1, 1], [(0, 0); 2], [1, 1], 1);
        assert!(matches!(
            e,
            Err(ConvShapeError::Channels {
                c_in: 3,
                w_in: 2,
                ..
            })
        ));
        let e = ConvGeometry::new([1, 3, 2, 8], [4, 3, 3, 3], [1, 1], [(0, 0); 2], [1, 1], 1);
        assert_eq!(
            e,
            Err(ConvShapeError::TooSmall {
                input: [2, 8],
                kernel: [3, 3]
            })
        );
        let e = ConvGeometry::new([1, 3, 8, 8], [4, 3, 3, 3], [0, 1], [(0, 0); 2], [1, 1], 1);
        assert_eq!(e, Err(ConvShapeError::Zero { what: "stride" }));
    }
}
