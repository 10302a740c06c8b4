//! Perspective-n-Point: pose from 2D–3D correspondences.
//!
//! - [`epnp`]: EPnP (Lepetit, Moreno-Noguer & Fua, IJCV 2009,
//!   <https://doi.org/10.1007/s11263-008-0152-6>), closed form, n ≥ 4; planar
//!   point sets are initialised from a homography instead (EPnP's four
//!   control points are ill-posed there).
//! - [`refine_pose`]: Levenberg–Marquardt on the (optionally
//!   covariance-weighted) reprojection error in pixels.
//! - [`solve_pnp`]: EPnP followed by refinement.
//! - [`solve_pnp_ransac`]: RANSAC over EPnP minimal sets, then a refit on the
//!   inliers.
//!
//! All functions return an error value for degenerate input (fewer than 4
//! points, collinear points, NaN, no consensus); none panics.

mod epnp;
mod ransac;
mod refine;

pub use epnp::epnp;
pub use ransac::{PnpRansacConfig, PnpRansacResult, solve_pnp_ransac};
pub use refine::{LmConfig, RefineResult, refine_pose};

use nalgebra::{Point2, Point3};

use crate::camera::{Intrinsics, MIN_PROJECTION_DEPTH_M};
use crate::error::{GeometryError, Result, check_finite};
use crate::pose::Pose;

/// Checks matching lengths, a minimum count and finiteness.
pub(crate) fn check_correspondences(
    what: &'static str,
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    needed: usize,
) -> Result<()> {
    if points_3d.len() != points_2d.len() {
        return Err(GeometryError::LengthMismatch {
            what,
            left: points_3d.len(),
            right: points_2d.len(),
        });
    }
    if points_3d.len() < needed {
        return Err(GeometryError::TooFewPoints {
            what,
            needed,
            got: points_3d.len(),
        });
    }
    check_finite(what, points_3d)?;
    check_finite(what, points_2d)
}

/// Per-point reprojection error in pixels of `pose`; points that land at or
/// behind the camera get `f64::INFINITY`.
pub fn reprojection_errors_px(
    pose: &Pose,
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    intrinsics: &Intrinsics,
) -> Vec<f64> {
    points_3d
        .iter()
        .zip(points_2d)
        .map(|(p, uv)| {
            let pc = pose.transform_point(p);
            if pc.z > MIN_PROJECTION_DEPTH_M {
                (intrinsics.project_unchecked(&pc) - uv).norm()
            } else {
                f64::INFINITY
            }
        })
        .collect()
}

/// EPnP followed by Levenberg–Marquardt refinement of the reprojection error.
pub fn solve_pnp(
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    intrinsics: &Intrinsics,
    lm: &LmConfig,
) -> Result<Pose> {
    let initial = epnp(points_3d, points_2d, intrinsics)?;
    Ok(refine_pose(&initial, points_3d, points_2d, intrinsics, None, lm)?.pose)
}
