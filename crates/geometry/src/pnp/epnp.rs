//! EPnP, written from the paper (Lepetit et al., IJCV 2009, §3): world
//! points as barycentric combinations of four control points, the 12-vector
//! of camera-frame control points in the null space of `M`, the betas from
//! the inter-control-point distances (the paper's N = 1, 2, 3 linearisations
//! followed by Gauss–Newton), and the pose by absolute orientation. The
//! solution with the lowest reprojection error wins.
//!
//! **NOTE:** planar point sets (smallest principal variance below
//! [`PLANARITY_RATIO`] of the largest) are solved from a plane-to-image
//! homography instead, since the fourth control point is then undetermined;
//! the result is refined the same way by the caller.

use nalgebra::{
    DMatrix, DVector, Matrix3, Point2, Point3, SMatrix, SVector, SymmetricEigen, Vector3,
};

use super::check_correspondences;
use crate::camera::{Intrinsics, MIN_PROJECTION_DEPTH_M};
use crate::error::{GeometryError, Result};
use crate::kabsch::rigid_transform;
use crate::points::centroid;
use crate::pose::Pose;
use crate::rotation::orthonormalize;

/// Below this ratio of principal variances (second / first) the points are
/// treated as collinear.
const COLLINEARITY_RATIO: f64 = 1e-10;
/// Below this ratio (third / first) the points are treated as planar.
pub const PLANARITY_RATIO: f64 = 1e-8;
/// Gauss–Newton iterations on the betas (the paper uses 4–5).
const GAUSS_NEWTON_ITERATIONS: usize = 10;
/// Pairs of control points whose distances constrain the betas.
const PAIRS: [(usize, usize); 6] = [(0, 1), (0, 2), (0, 3), (1, 2), (1, 3), (2, 3)];

/// Pose from n ≥ 4 2D–3D correspondences by EPnP (no iterative refinement;
/// see [`super::solve_pnp`]). `points_2d` are pixels, `points_3d` object
/// coordinates.
pub fn epnp(
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    intrinsics: &Intrinsics,
) -> Result<Pose> {
    check_correspondences("epnp", points_3d, points_2d, 4)?;
    let n = points_3d.len();
    let normalized: Vec<Point2<f64>> = points_2d.iter().map(|p| intrinsics.normalize(p)).collect();

    // Principal axes of the world points.
    let c0 = centroid(points_3d)?;
    let mut scatter = Matrix3::zeros();
    for p in points_3d {
        let d = p - c0;
        scatter += d * d.transpose();
    }
    let eig = SymmetricEigen::new(scatter);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let lambda = order.map(|i| eig.eigenvalues[i].max(0.0));
    let axes = order.map(|i| eig.eigenvectors.column(i).into_owned());
    if lambda[0] <= f64::MIN_POSITIVE {
        return Err(GeometryError::Degenerate {
            what: "epnp",
            reason: "all 3D points coincide".into(),
        });
    }
    if lambda[1] <= COLLINEARITY_RATIO * lambda[0] {
        return Err(GeometryError::Degenerate {
            what: "epnp",
            reason: "3D points are collinear".into(),
        });
    }
    if lambda[2] <= PLANARITY_RATIO * lambda[0] {
        return planar_pose(points_3d, &normalized, &c0, &axes);
    }

    // Control points: the centroid and one point along each principal axis.
    let mut controls = [c0; 4];
    for j in 0..3 {
        controls[j + 1] = c0 + axes[j] * (lambda[j] / n as f64).sqrt();
    }
    let basis = Matrix3::from_columns(&[controls[1] - c0, controls[2] - c0, controls[3] - c0]);
    let basis_inv = basis.try_inverse().ok_or(GeometryError::Degenerate {
        what: "epnp",
        reason: "control points are singular".into(),
    })?;
    let alphas: Vec<[f64; 4]> = points_3d
        .iter()
        .map(|p| {
            let a = basis_inv * (p - c0);
            [1.0 - a.x - a.y - a.z, a.x, a.y, a.z]
        })
        .collect();

    // MᵀM, accumulated row pair by row pair (M is 2n × 12).
    let mut mtm = SMatrix::<f64, 12, 12>::zeros();
    for (a, uv) in alphas.iter().zip(&normalized) {
        let mut r1 = SVector::<f64, 12>::zeros();
        let mut r2 = SVector::<f64, 12>::zeros();
        for j in 0..4 {
            r1[3 * j] = a[j];
            r1[3 * j + 2] = -a[j] * uv.x;
            r2[3 * j + 1] = a[j];
            r2[3 * j + 2] = -a[j] * uv.y;
        }
        mtm += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eig = SymmetricEigen::new(mtm);
    let mut idx: Vec<usize> = (0..12).collect();
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let kernel: [SVector<f64, 12>; 4] =
        std::array::from_fn(|k| eig.eigenvectors.column(idx[k]).into_owned());

    // L (6 × 10) and ρ: |c_a − c_b|² in the camera equals that in the world.
    // Columns: β11 β12 β22 β13 β23 β33 β14 β24 β34 β44.
    let mut l = SMatrix::<f64, 6, 10>::zeros();
    let mut rho = SVector::<f64, 6>::zeros();
    for (row, &(a, b)) in PAIRS.iter().enumerate() {
        let dv: [Vector3<f64>; 4] = std::array::from_fn(|k| {
            kernel[k].fixed_rows::<3>(3 * a) - kernel[k].fixed_rows::<3>(3 * b)
        });
        let entries = [
            dv[0].dot(&dv[0]),
            2.0 * dv[0].dot(&dv[1]),
            dv[1].dot(&dv[1]),
            2.0 * dv[0].dot(&dv[2]),
            2.0 * dv[1].dot(&dv[2]),
            dv[2].dot(&dv[2]),
            2.0 * dv[0].dot(&dv[3]),
            2.0 * dv[1].dot(&dv[3]),
            2.0 * dv[2].dot(&dv[3]),
            dv[3].dot(&dv[3]),
        ];
        for (c, e) in entries.iter().enumerate() {
            l[(row, c)] = *e;
        }
        rho[row] = (controls[a] - controls[b]).norm_squared();
    }

    let mut best: Option<(f64, Pose)> = None;
    for initial in [betas_n4(&l, &rho), betas_n2(&l, &rho), betas_n3(&l, &rho)]
        .into_iter()
        .flatten()
    {
        let betas = gauss_newton(&l, &rho, initial);
        let Some(pose) = pose_from_betas(&betas, &kernel, &alphas, points_3d) else {
            continue;
        };
        let err = normalized_reprojection_error(&pose, points_3d, &normalized);
        if err.is_finite() && best.as_ref().is_none_or(|(e, _)| err < *e) {
            best = Some((err, pose));
        }
    }
    best.map(|(_, pose)| pose).ok_or(GeometryError::Degenerate {
        what: "epnp",
        reason: "no solution places the points in front of the camera".into(),
    })
}

/// Least-squares solution of `L[:, cols]·x = ρ`.
fn solve_columns(
    l: &SMatrix<f64, 6, 10>,
    rho: &SVector<f64, 6>,
    cols: &[usize],
) -> Option<DVector<f64>> {
    let sub = DMatrix::from_fn(6, cols.len(), |r, c| l[(r, cols[c])]);
    let rhs = DVector::from_column_slice(rho.as_slice());
    sub.svd(true, true).solve(&rhs, 1e-12).ok()
}

/// The paper's N = 4 linearisation: unknowns β11, β12, β13, β14.
fn betas_n4(l: &SMatrix<f64, 6, 10>, rho: &SVector<f64, 6>) -> Option<[f64; 4]> {
    let b = solve_columns(l, rho, &[0, 1, 3, 6])?;
    let (b1, sign) = if b[0] < 0.0 {
        ((-b[0]).sqrt(), -1.0)
    } else {
        (b[0].sqrt(), 1.0)
    };
    if b1 == 0.0 {
        return None;
    }
    Some([b1, sign * b[1] / b1, sign * b[2] / b1, sign * b[3] / b1])
}

/// N = 2: unknowns β11, β12, β22.
fn betas_n2(l: &SMatrix<f64, 6, 10>, rho: &SVector<f64, 6>) -> Option<[f64; 4]> {
    let b = solve_columns(l, rho, &[0, 1, 2])?;
    let (b1, b2) = leading_pair(b[0], b[1], b[2]);
    Some([b1, b2, 0.0, 0.0])
}

/// N = 3: unknowns β11, β12, β22, β13, β23.
fn betas_n3(l: &SMatrix<f64, 6, 10>, rho: &SVector<f64, 6>) -> Option<[f64; 4]> {
    let b = solve_columns(l, rho, &[0, 1, 2, 3, 4])?;
    let (b1, b2) = leading_pair(b[0], b[1], b[2]);
    if b1 == 0.0 {
        return None;
    }
    Some([b1, b2, b[3] / b1, 0.0])
}

/// β1 and β2 from the products β11, β12, β22 (signs from β12).
fn leading_pair(b11: f64, b12: f64, b22: f64) -> (f64, f64) {
    let (mut b1, b2) = if b11 < 0.0 {
        ((-b11).sqrt(), if b22 < 0.0 { (-b22).sqrt() } else { 0.0 })
    } else {
        (b11.sqrt(), if b22 > 0.0 { b22.sqrt() } else { 0.0 })
    };
    if b12 < 0.0 {
        b1 = -b1;
    }
    (b1, b2)
}

/// Gauss–Newton on `Σ (L·b(β) − ρ)²` over the four betas.
fn gauss_newton(l: &SMatrix<f64, 6, 10>, rho: &SVector<f64, 6>, mut beta: [f64; 4]) -> [f64; 4] {
    for _ in 0..GAUSS_NEWTON_ITERATIONS {
        let [b1, b2, b3, b4] = beta;
        let products = SVector::<f64, 10>::from([
            b1 * b1,
            b1 * b2,
            b2 * b2,
            b1 * b3,
            b2 * b3,
            b3 * b3,
            b1 * b4,
            b2 * b4,
            b3 * b4,
            b4 * b4,
        ]);
        // ∂b/∂β, one column per beta.
        let d = SMatrix::<f64, 10, 4>::from_columns(&[
            SVector::<f64, 10>::from([2.0 * b1, b2, 0.0, b3, 0.0, 0.0, b4, 0.0, 0.0, 0.0]),
            SVector::<f64, 10>::from([0.0, b1, 2.0 * b2, 0.0, b3, 0.0, 0.0, b4, 0.0, 0.0]),
            SVector::<f64, 10>::from([0.0, 0.0, 0.0, b1, b2, 2.0 * b3, 0.0, 0.0, b4, 0.0]),
            SVector::<f64, 10>::from([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, b1, b2, b3, 2.0 * b4]),
        ]);
        let residual = rho - l * products;
        let jac = l * d;
        let Ok(step) = jac.svd(true, true).solve(&residual, 1e-14) else {
            break;
        };
        for k in 0..4 {
            beta[k] += step[k];
        }
        if step.norm() <= 1e-15 * (1.0 + beta.iter().map(|b| b * b).sum::<f64>().sqrt()) {
            break;
        }
    }
    beta
}

/// Camera-frame control points from the betas, then the pose by absolute
/// orientation between world and camera points.
fn pose_from_betas(
    beta: &[f64; 4],
    kernel: &[SVector<f64, 12>; 4],
    alphas: &[[f64; 4]],
    points_3d: &[Point3<f64>],
) -> Option<Pose> {
    if beta.iter().any(|b| !b.is_finite()) {
        return None;
    }
    let x: SVector<f64, 12> = (0..4).map(|k| kernel[k] * beta[k]).sum();
    let ccs: [Vector3<f64>; 4] = std::array::from_fn(|j| x.fixed_rows::<3>(3 * j).into_owned());
    let mut camera: Vec<Point3<f64>> = alphas
        .iter()
        .map(|a| Point3::from((0..4).map(|j| ccs[j] * a[j]).sum::<Vector3<f64>>()))
        .collect();
    // The null-space vector is defined up to sign: put the points in front.
    if camera.iter().map(|p| p.z).sum::<f64>() < 0.0 {
        for p in &mut camera {
            p.coords = -p.coords;
        }
    }
    rigid_transform(points_3d, &camera, None).ok()
}

/// Sum of squared reprojection errors in normalised coordinates; infinite
/// when a point is not in front of the camera.
fn normalized_reprojection_error(
    pose: &Pose,
    points_3d: &[Point3<f64>],
    normalized: &[Point2<f64>],
) -> f64 {
    let mut total = 0.0;
    for (p, uv) in points_3d.iter().zip(normalized) {
        let c = pose.transform_point(p);
        if c.z <= MIN_PROJECTION_DEPTH_M {
            return f64::INFINITY;
        }
        total += (Point2::new(c.x / c.z, c.y / c.z) - uv).norm_squared();
    }
    total
}

/// Pose of a planar point set from the plane-to-image homography (DLT with
/// Hartley normalisation), decomposed as `H ∝ [r1 r2 t]`.
fn planar_pose(
    points_3d: &[Point3<f64>],
    normalized: &[Point2<f64>],
    c0: &Point3<f64>,
    axes: &[Vector3<f64>; 3],
) -> Result<Pose> {
    // A right-handed frame on the plane.
    let e1 = axes[0].normalize();
    let e2 = axes[1].normalize();
    let e3 = e1.cross(&e2);
    let frame = Matrix3::from_rows(&[e1.transpose(), e2.transpose(), e3.transpose()]);
    let plane: Vec<Point2<f64>> = points_3d
        .iter()
        .map(|p| {
            let q = frame * (p - c0);
            Point2::new(q.x, q.y)
        })
        .collect();
    let h = homography_dlt(&plane, normalized)?;
    let h1 = h.column(0).into_owned();
    let h2 = h.column(1).into_owned();
    let h3 = h.column(2).into_owned();
    let mut scale = 2.0 / (h1.norm() + h2.norm());
    if (h3 * scale).z < 0.0 {
        scale = -scale;
    }
    let r1 = h1 * scale;
    let r2 = h2 * scale;
    let r_plane = orthonormalize(&Matrix3::from_columns(&[r1, r2, r1.cross(&r2)]))?;
    let t_plane = h3 * scale;
    let rotation = nalgebra::Rotation3::from_matrix_unchecked(r_plane.matrix() * frame);
    let translation = t_plane - rotation * c0.coords;
    Ok(Pose::new(rotation, translation))
}

/// Hartley's similarity normalisation (centroid to 0, mean distance √2).
fn hartley(points: &[Point2<f64>]) -> Result<Matrix3<f64>> {
    let n = points.len() as f64;
    let mean = points
        .iter()
        .map(|p| p.coords)
        .sum::<nalgebra::Vector2<f64>>()
        / n;
    let spread = points.iter().map(|p| (p.coords - mean).norm()).sum::<f64>() / n;
    if spread <= f64::MIN_POSITIVE {
        return Err(GeometryError::Degenerate {
            what: "homography",
            reason: "points coincide".into(),
        });
    }
    let s = std::f64::consts::SQRT_2 / spread;
    Ok(Matrix3::new(
        s,
        0.0,
        -s * mean.x,
        0.0,
        s,
        -s * mean.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// The homography `dst ≃ H·src` from n ≥ 4 correspondences.
fn homography_dlt(src: &[Point2<f64>], dst: &[Point2<f64>]) -> Result<Matrix3<f64>> {
    let ts = hartley(src)?;
    let td = hartley(dst)?;
    let mut ata = SMatrix::<f64, 9, 9>::zeros();
    for (s, d) in src.iter().zip(dst) {
        let s = ts * s.to_homogeneous();
        let d = td * d.to_homogeneous();
        let (x, y) = (s.x / s.z, s.y / s.z);
        let (u, v) = (d.x / d.z, d.y / d.z);
        let r1 = SVector::<f64, 9>::from([-x, -y, -1.0, 0.0, 0.0, 0.0, u * x, u * y, u]);
        let r2 = SVector::<f64, 9>::from([0.0, 0.0, 0.0, -x, -y, -1.0, v * x, v * y, v]);
        ata += r1 * r1.transpose() + r2 * r2.transpose();
    }
    let eig = SymmetricEigen::new(ata);
    let smallest = (0..9)
        .min_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]))
        .unwrap_or(0);
    let v = eig.eigenvectors.column(smallest);
    let hn = Matrix3::new(v[0], v[1], v[2], v[3], v[4], v[5], v[6], v[7], v[8]);
    let td_inv = td.try_inverse().ok_or(GeometryError::Degenerate {
        what: "homography",
        reason: "singular normalisation".into(),
    })?;
    let h = td_inv * hn * ts;
    if h.iter().any(|c| !c.is_finite()) || h.norm() <= f64::MIN_POSITIVE {
        return Err(GeometryError::Degenerate {
            what: "homography",
            reason: "no finite solution".into(),
        });
    }
    Ok(h)
}
