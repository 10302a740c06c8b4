//! Levenberg–Marquardt refinement of a pose on the reprojection error.
//!
//! The cost is `Σᵢ rᵢᵀ Wᵢ rᵢ` with `rᵢ = π(K(R·Xᵢ + t)) − xᵢ` in pixels and
//! `Wᵢ` an optional 2×2 information matrix per point (the inverse of a voted
//! keypoint's covariance gives PVNet's uncertainty-driven PnP; identity by
//! default). Updates are `R ← exp([ω]×)·R`, `t ← t + δ`.

use nalgebra::{
    Matrix2, Matrix2x3, Matrix3, Matrix3x6, Matrix6, Point2, Point3, Rotation3, Vector6,
};

use super::check_correspondences;
use crate::camera::{Intrinsics, MIN_PROJECTION_DEPTH_M};
use crate::error::{GeometryError, Result};
use crate::pose::Pose;

/// Levenberg–Marquardt settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LmConfig {
    /// Maximum accepted steps.
    pub max_iterations: usize,
    /// Stop when a step lowers the cost by less than this fraction.
    pub relative_tolerance: f64,
    /// Initial damping λ (relative to the diagonal of JᵀWJ).
    pub initial_damping: f64,
}

impl Default for LmConfig {
    fn default() -> Self {
        Self {
            max_iterations: 50,
            relative_tolerance: 1e-14,
            initial_damping: 1e-3,
        }
    }
}

/// The refined pose and how the cost changed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineResult {
    /// The refined pose.
    pub pose: Pose,
    /// Root-mean-square weighted reprojection error before refinement, pixels.
    pub initial_rms_px: f64,
    /// The same after refinement.
    pub final_rms_px: f64,
    /// Accepted steps.
    pub iterations: usize,
}

/// Refines `initial` by Levenberg–Marquardt (n ≥ 3 points, all in front of
/// the camera under `initial`). `weights`, if given, holds one symmetric
/// positive semi-definite 2×2 information matrix per point.
pub fn refine_pose(
    initial: &Pose,
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    intrinsics: &Intrinsics,
    weights: Option<&[Matrix2<f64>]>,
    config: &LmConfig,
) -> Result<RefineResult> {
    check_correspondences("refine_pose", points_3d, points_2d, 3)?;
    if let Some(w) = weights {
        if w.len() != points_3d.len() {
            return Err(GeometryError::LengthMismatch {
                what: "refine_pose (weights vs points)",
                left: w.len(),
                right: points_3d.len(),
            });
        }
        if let Some(index) = w.iter().position(|m| {
            m.iter().any(|c| !c.is_finite())
                || m[(0, 1)] != m[(1, 0)]
                || m[(0, 0)] < 0.0
                || m.determinant() < 0.0
        }) {
            return Err(GeometryError::InvalidParameter {
                name: "refine_pose weights",
                reason: format!("matrix {index} is not symmetric positive semi-definite"),
            });
        }
    }
    if !initial.is_finite() {
        return Err(GeometryError::NonFinite {
            what: "refine_pose initial pose",
            index: 0,
        });
    }
    let weight = |i: usize| weights.map_or(Matrix2::identity(), |w| w[i]);
    let cost_of = |pose: &Pose| -> f64 {
        let mut total = 0.0;
        for (i, (p, uv)) in points_3d.iter().zip(points_2d).enumerate() {
            let c = pose.transform_point(p);
            if c.z <= MIN_PROJECTION_DEPTH_M {
                return f64::INFINITY;
            }
            let r = intrinsics.project_unchecked(&c) - uv;
            total += r.dot(&(weight(i) * r));
        }
        total
    };
    let n = points_3d.len() as f64;
    let mut pose = *initial;
    let mut cost = cost_of(&pose);
    if !cost.is_finite() {
        return Err(GeometryError::BehindCamera {
            what: "refine_pose initial pose",
            index: 0,
            depth: points_3d
                .iter()
                .map(|p| pose.transform_point(p).z)
                .fold(f64::INFINITY, f64::min),
        });
    }
    let initial_cost = cost;
    let mut damping = config.initial_damping;
    let mut iterations = 0;
    while iterations < config.max_iterations && cost > 0.0 {
        let (h, g) = normal_equations(&pose, points_3d, points_2d, intrinsics, &weight);
        let mut accepted = false;
        while damping < 1e12 {
            let mut a = h;
            for k in 0..6 {
                a[(k, k)] += damping * h[(k, k)].max(1e-12);
            }
            let Some(chol) = a.cholesky() else {
                damping *= 10.0;
                continue;
            };
            let step = chol.solve(&(-g));
            let candidate = Pose::new(
                Rotation3::new(step.fixed_rows::<3>(0).into_owned()) * pose.rotation,
                pose.translation + step.fixed_rows::<3>(3),
            );
            let new_cost = cost_of(&candidate);
            if new_cost < cost {
                let decrease = (cost - new_cost) / cost;
                pose = candidate;
                cost = new_cost;
                damping = (damping * 0.1).max(1e-15);
                accepted = true;
                iterations += 1;
                if decrease < config.relative_tolerance {
                    return Ok(result(pose, initial_cost, cost, n, iterations));
                }
                break;
            }
            damping *= 10.0;
        }
        if !accepted {
            break;
        }
    }
    Ok(result(pose, initial_cost, cost, n, iterations))
}

fn result(pose: Pose, initial_cost: f64, cost: f64, n: f64, iterations: usize) -> RefineResult {
    RefineResult {
        pose,
        initial_rms_px: (initial_cost / n).sqrt(),
        final_rms_px: (cost / n).sqrt(),
        iterations,
    }
}

/// `JᵀWJ` and `JᵀWr` for the current pose.
fn normal_equations(
    pose: &Pose,
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    k: &Intrinsics,
    weight: &dyn Fn(usize) -> Matrix2<f64>,
) -> (Matrix6<f64>, Vector6<f64>) {
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    for (i, (p, uv)) in points_3d.iter().zip(points_2d).enumerate() {
        let rotated = pose.rotation * p;
        let c = rotated + pose.translation;
        let r = k.project_unchecked(&Point3::from(c.coords)) - uv;
        let iz = 1.0 / c.z;
        let d_proj = Matrix2x3::new(
            k.fx * iz,
            k.skew * iz,
            -(k.fx * c.x + k.skew * c.y) * iz * iz,
            0.0,
            k.fy * iz,
            -k.fy * c.y * iz * iz,
        );
        // ∂c/∂ω = −[R·X]×, ∂c/∂δ = I.
        let mut d_point = Matrix3x6::zeros();
        d_point
            .fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-skew(&rotated.coords)));
        d_point
            .fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        let j = d_proj * d_point;
        let w = weight(i);
        let jt_w = j.transpose() * w;
        h += jt_w * j;
        g += jt_w * r;
    }
    (h, g)
}

fn skew(v: &nalgebra::Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}
