//! RANSAC over EPnP minimal sets with an adaptive iteration count, then
//! EPnP + Levenberg–Marquardt on the consensus set (refit once more on the
//! inliers of the refined pose).

use nalgebra::{Point2, Point3};
use rand::Rng;

use super::{LmConfig, check_correspondences, epnp, refine_pose, reprojection_errors_px};
use crate::camera::Intrinsics;
use crate::error::{GeometryError, Result, check_positive, check_range};
use crate::pose::Pose;

/// RANSAC-PnP settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PnpRansacConfig {
    /// Points per hypothesis; at least 4. \[EXT\] OpenCV's `solvePnPRansac`
    /// uses 5 for EPnP, which is markedly stabler under noise than 4.
    pub sample_size: usize,
    /// Inlier threshold on the reprojection error, pixels. \[EXT\] OpenCV's
    /// default, 8 px.
    pub reprojection_threshold_px: f64,
    /// Stop once an all-inlier sample has been drawn with this probability.
    pub confidence: f64,
    /// Hard cap on hypotheses. \[EXT\] OpenCV's default, 100.
    pub max_iterations: usize,
    /// Refinement of the final pose on the inliers.
    pub lm: LmConfig,
}

impl Default for PnpRansacConfig {
    fn default() -> Self {
        Self {
            sample_size: 5,
            reprojection_threshold_px: 8.0,
            confidence: 0.99,
            max_iterations: 100,
            lm: LmConfig::default(),
        }
    }
}

/// The RANSAC-PnP estimate.
#[derive(Debug, Clone, PartialEq)]
pub struct PnpRansacResult {
    /// The pose refitted on the inliers.
    pub pose: Pose,
    /// Indices of the correspondences within the threshold under `pose`.
    pub inliers: Vec<usize>,
    /// Hypotheses drawn.
    pub iterations: usize,
}

/// Robust PnP. Fails with [`GeometryError::NoConsensus`] when no
/// hypothesis gathers `sample_size` inliers.
pub fn solve_pnp_ransac<R: Rng + ?Sized>(
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    intrinsics: &Intrinsics,
    config: &PnpRansacConfig,
    rng: &mut R,
) -> Result<PnpRansacResult> {
    if config.sample_size < 4 {
        return Err(GeometryError::InvalidParameter {
            name: "sample_size",
            reason: format!("EPnP needs at least 4 points, got {}", config.sample_size),
        });
    }
    check_positive(
        "reprojection_threshold_px",
        config.reprojection_threshold_px,
    )?;
    check_range("confidence", config.confidence, 0.0, 1.0 - f64::EPSILON)?;
    check_correspondences("solve_pnp_ransac", points_3d, points_2d, config.sample_size)?;
    let n = points_3d.len();
    let s = config.sample_size;
    let threshold = config.reprojection_threshold_px;
    let inliers_of = |pose: &Pose| -> Vec<usize> {
        reprojection_errors_px(pose, points_3d, points_2d, intrinsics)
            .iter()
            .enumerate()
            .filter(|(_, e)| **e < threshold)
            .map(|(i, _)| i)
            .collect()
    };

    let mut best: Vec<usize> = Vec::new();
    let mut needed = config.max_iterations;
    let mut iterations = 0;
    let mut sample_3d = Vec::with_capacity(s);
    let mut sample_2d = Vec::with_capacity(s);
    while iterations < needed.min(config.max_iterations) {
        iterations += 1;
        sample_3d.clear();
        sample_2d.clear();
        for i in rand::seq::index::sample(rng, n, s) {
            sample_3d.push(points_3d[i]);
            sample_2d.push(points_2d[i]);
        }
        let Ok(pose) = epnp(&sample_3d, &sample_2d, intrinsics) else {
            continue;
        };
        let inliers = inliers_of(&pose);
        if inliers.len() > best.len() {
            best = inliers;
            let w = best.len() as f64 / n as f64;
            needed = adaptive_iterations(w, s, config.confidence);
        }
    }
    if best.len() < s {
        return Err(GeometryError::NoConsensus {
            what: "solve_pnp_ransac",
            reason: format!("best hypothesis has {} inliers, need {s}", best.len()),
        });
    }
    // Refit on the consensus set, then once more on the refit's inliers.
    let mut pose = refit(&best, points_3d, points_2d, intrinsics, &config.lm)?;
    let inliers = inliers_of(&pose);
    if inliers.len() >= s && inliers != best {
        pose = refit(&inliers, points_3d, points_2d, intrinsics, &config.lm)?;
    }
    let inliers = inliers_of(&pose);
    Ok(PnpRansacResult {
        pose,
        inliers,
        iterations,
    })
}

fn refit(
    subset: &[usize],
    points_3d: &[Point3<f64>],
    points_2d: &[Point2<f64>],
    intrinsics: &Intrinsics,
    lm: &LmConfig,
) -> Result<Pose> {
    let p3: Vec<_> = subset.iter().map(|&i| points_3d[i]).collect();
    let p2: Vec<_> = subset.iter().map(|&i| points_2d[i]).collect();
    let initial = epnp(&p3, &p2, intrinsics)?;
    Ok(refine_pose(&initial, &p3, &p2, intrinsics, None, lm)?.pose)
}

/// Iterations needed to draw one all-inlier sample of size `s` with
/// probability `confidence` when the inlier ratio is `w`.
pub(crate) fn adaptive_iterations(w: f64, s: usize, confidence: f64) -> usize {
    let all_inlier = w.powi(s.min(i32::MAX as usize) as i32);
    if all_inlier >= 1.0 {
        return 1;
    }
    if all_inlier <= 0.0 {
        return usize::MAX;
    }
    let k = (1.0 - confidence).ln() / (1.0 - all_inlier).ln();
    if k.is_finite() {
        k.ceil().max(1.0) as usize
    } else {
        usize::MAX
    }
}
