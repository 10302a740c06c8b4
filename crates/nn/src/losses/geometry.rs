//! Differentiable rigid-body helpers for the pose losses.

use burn::tensor::Tensor;

/// Rotation matrices from quaternions `[w, x, y, z]` (normalised here, so the
/// network's raw 4-vectors can go in).
///
/// # Shapes
/// - input `[N, 4]`, output `[N, 3, 3]`
pub fn quaternion_to_rotation(q: Tensor<2>) -> Tensor<3> {
    let n = q.dims()[0];
    let norm = q.clone().square().sum_dim(1).add_scalar(1e-12).sqrt();
    let q = q / norm;
    let c = |i: usize| q.clone().narrow(1, i, 1); // [N, 1]
    let (w, x, y, z) = (c(0), c(1), c(2), c(3));
    let two = |a: Tensor<2>, b: Tensor<2>| (a * b).mul_scalar(2.0);
    let entries = vec![
        (y.clone().square() + z.clone().square())
            .mul_scalar(-2.0)
            .add_scalar(1.0),
        two(x.clone(), y.clone()) - two(w.clone(), z.clone()),
        two(x.clone(), z.clone()) + two(w.clone(), y.clone()),
        two(x.clone(), y.clone()) + two(w.clone(), z.clone()),
        (x.clone().square() + z.clone().square())
            .mul_scalar(-2.0)
            .add_scalar(1.0),
        two(y.clone(), z.clone()) - two(w.clone(), x.clone()),
        two(x.clone(), z.clone()) - two(w.clone(), y.clone()),
        two(y.clone(), z.clone()) + two(w, x.clone()),
        (x.square() + y.square()).mul_scalar(-2.0).add_scalar(1.0),
    ];
    Tensor::cat(entries, 1).reshape([n, 3, 3])
}

/// `R p + t` for every point of every sample.
///
/// # Shapes
/// - `rotation` `[N, 3, 3]`, `translation` `[N, 3]`, `points` `[N, M, 3]`
/// - output `[N, M, 3]`
pub fn transform_points(
    rotation: Tensor<3>,
    translation: Tensor<2>,
    points: Tensor<3>,
) -> Tensor<3> {
    points.matmul(rotation.swap_dims(1, 2)) + translation.unsqueeze_dim::<3>(1)
}

/// For each point of `a`, the Euclidean distance to its nearest point in `b`
/// (per sample), computed `chunk` rows of `a` at a time so that
/// `N · chunk · K` squared distances are in memory at once. The neighbour is
/// chosen without gradient and the distance to it is exact and
/// differentiable, as DenseFusion's KNN-gathered target.
///
/// # Shapes
/// - `a` `[N, M, 3]`, `b` `[N, K, 3]`, output `[N, M]`
pub fn nearest_distance(a: Tensor<3>, b: Tensor<3>, chunk: usize) -> Tensor<2> {
    let [_, m, _] = a.dims();
    let chunk = chunk.max(1);
    // The neighbour search runs on detached copies: no autodiff graph for
    // the N·chunk·K matrix.
    let b_det = b.clone().detach();
    let b_sq = b_det.clone().square().sum_dim(2).swap_dims(1, 2); // [N, 1, K]
    let bt = b_det.swap_dims(1, 2); // [N, 3, K]
    let mut parts = Vec::with_capacity(m.div_ceil(chunk));
    let mut start = 0;
    while start < m {
        let len = chunk.min(m - start);
        let a_c = a.clone().narrow(1, start, len); // [N, c, 3]
        let a_det = a_c.clone().detach();
        let a_sq = a_det.clone().square().sum_dim(2); // [N, c, 1]
        let d2 = a_sq + b_sq.clone() - a_det.matmul(bt.clone()).mul_scalar(2.0); // [N, c, K]
        // The expansion only picks the neighbour; the distance itself is
        // taken exactly (no cancellation near zero).
        let [n, _, _] = d2.dims();
        let idx = d2.argmin(2).expand([n, len, 3]); // [N, c, 3]
        let nearest = b.clone().gather(1, idx);
        parts.push(
            (a_c - nearest)
                .square()
                .sum_dim(2)
                .squeeze_dim::<2>(2)
                .add_scalar(1e-12)
                .sqrt(),
        );
        start += len;
    }
    Tensor::cat(parts, 1)
}

/// `Rᵀ (p − t)` for every point: points expressed in the frame of the pose
/// `(R, t)`. DenseFusion's refiner re-frames the observed cloud and the
/// target this way after each iteration.
///
/// # Shapes
/// - `rotation` `[N, 3, 3]`, `translation` `[N, 3]`, `points` `[N, M, 3]`
/// - output `[N, M, 3]`
pub fn inverse_transform_points(
    rotation: Tensor<3>,
    translation: Tensor<2>,
    points: Tensor<3>,
) -> Tensor<3> {
    (points - translation.unsqueeze_dim::<3>(1)).matmul(rotation)
}
