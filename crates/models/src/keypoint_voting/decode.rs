//! From the network's outputs to poses: pure functions on host values,
//! with a typed outcome for every object that gets none.

use nalgebra::{Matrix2, Point2, Point3};
use posekit_geometry::pnp::{LmConfig, epnp, refine_pose};
use posekit_geometry::voting::{DirectionField, VotingConfig, vote_point};
use posekit_geometry::{Intrinsics, Pose};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

/// Settings of [`estimate_poses`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointInference {
    /// Fewest pixels of a class for an object to be found. \[MISSING\];
    /// \[EXT\] 30.
    pub min_mask_pixels: usize,
    /// RANSAC hypotheses per round. \[EXT\] PVNet 128.
    pub hypotheses: usize,
    /// Cosine threshold of a vote. \[EXT\] PVNet 0.99.
    pub inlier_cos_threshold: f64,
    /// Most RANSAC rounds. \[EXT\] PVNet 20.
    pub max_rounds: usize,
    /// Refine EPnP's pose by Levenberg–Marquardt weighted with each
    /// keypoint's vote covariance. \[PAPER\] no refinement: off.
    pub refine: bool,
    /// Vote over the largest 8-connected region of a class's pixels only
    /// (one instance per class, as in LINEMOD's frames): stray pixels of the
    /// class elsewhere in the frame then cast no votes. \[EXT\]; \[PAPER\]
    /// every pixel of the class: off.
    pub largest_region: bool,
}

impl Default for KeypointInference {
    fn default() -> Self {
        Self {
            min_mask_pixels: 30,
            hypotheses: 128,
            inlier_cos_threshold: 0.99,
            max_rounds: 20,
            refine: false,
            largest_region: false,
        }
    }
}

/// Why an object got no pose.
#[derive(Debug, Clone, PartialEq)]
pub enum NotFound {
    /// Fewer pixels of its class than `min_mask_pixels`.
    MaskTooSmall {
        /// Pixels of the class.
        pixels: usize,
        /// Needed.
        needed: usize,
    },
    /// Voting or PnP failed (degenerate directions or keypoints).
    Degenerate(String),
}

impl std::fmt::Display for NotFound {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NotFound::MaskTooSmall { pixels, needed } => {
                write!(
                    f,
                    "{pixels} pixels of the class; at least {needed} are needed"
                )
            }
            NotFound::Degenerate(why) => write!(f, "degenerate: {why}"),
        }
    }
}

/// A pose from the keypoints.
#[derive(Debug, Clone, PartialEq)]
pub struct KeypointPose {
    /// Object → camera, metres.
    pub pose: Pose,
    /// The voted keypoints, pixels of the network's input.
    pub keypoints: Vec<Point2<f64>>,
    /// Pixels of the class.
    pub mask_pixels: usize,
    /// Mean inlier share of the votes, a confidence in `[0, 1]`.
    pub score: f64,
}

/// Clears every pixel of `mask` (`w × h`, row-major) outside its largest
/// 8-connected region.
pub(crate) fn keep_largest_region(mask: &mut [bool], w: usize, h: usize) {
    let (Ok(wu), Ok(hu)) = (u32::try_from(w), u32::try_from(h)) else {
        return;
    };
    let Some(img) = image::GrayImage::from_raw(
        wu,
        hu,
        mask.iter().map(|&m| if m { 255 } else { 0 }).collect(),
    ) else {
        return;
    };
    let labels = imageproc::region_labelling::connected_components(
        &img,
        imageproc::region_labelling::Connectivity::Eight,
        image::Luma([0u8]),
    );
    let mut sizes: std::collections::HashMap<u32, usize> = std::collections::HashMap::new();
    for p in labels.pixels().filter(|p| p.0[0] > 0) {
        *sizes.entry(p.0[0]).or_default() += 1;
    }
    // The largest region; the lowest label among equals, so the choice
    // does not depend on the map's order.
    let Some(best) = sizes
        .iter()
        .max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(a.0)))
        .map(|(&label, _)| label)
    else {
        return;
    };
    for (m, p) in mask.iter_mut().zip(labels.pixels()) {
        *m = p.0[0] == best;
    }
}

/// The network's outputs for one image on the host.
#[derive(Debug, Clone)]
pub struct HostOutput {
    /// Width and height.
    pub size: [usize; 2],
    /// Class logits `[C, H, W]`.
    pub seg: Vec<f32>,
    /// Vectors `[m·2K, H, W]`.
    pub vectors: Vec<f32>,
}

/// The pose of each class's object in one image (`keypoints[c]` the object
/// keypoints of class `c + 1`), through RANSAC voting and EPnP.
pub fn estimate_poses(
    out: &HostOutput,
    keypoints: &[Vec<Point3<f64>>],
    intrinsics: &Intrinsics,
    config: &KeypointInference,
    rng: &mut StdRng,
) -> Vec<std::result::Result<KeypointPose, NotFound>> {
    let [w, h] = out.size;
    let plane = w * h;
    let classes = out.seg.len() / plane.max(1);
    let arg: Vec<usize> = (0..plane)
        .map(|q| {
            (0..classes)
                .max_by(|&a, &b| out.seg[a * plane + q].total_cmp(&out.seg[b * plane + q]))
                .unwrap_or(0)
        })
        .collect();
    let voting = VotingConfig {
        hypotheses_per_round: config.hypotheses,
        inlier_cos_threshold: config.inlier_cos_threshold,
        max_rounds: config.max_rounds,
        // The vote covariance weights only the refinement; scoring its 512
        // hypotheses costs four times the RANSAC rounds.
        covariance_hypotheses: if config.refine {
            VotingConfig::default().covariance_hypotheses
        } else {
            0
        },
        ..VotingConfig::default()
    };
    keypoints
        .iter()
        .enumerate()
        .map(|(c, kps3)| {
            let mut mask: Vec<bool> = arg.iter().map(|&a| a == c + 1).collect();
            if config.largest_region {
                keep_largest_region(&mut mask, w, h);
            }
            let pixels = mask.iter().filter(|&&m| m).count();
            if pixels < config.min_mask_pixels {
                return Err(NotFound::MaskTooSmall {
                    pixels,
                    needed: config.min_mask_pixels,
                });
            }
            let k = kps3.len();
            let mut points = Vec::with_capacity(k);
            let mut covariances: Vec<Option<Matrix2<f64>>> = Vec::with_capacity(k);
            let mut score = 0.0;
            for j in 0..k {
                let ch = |xy: usize| {
                    let at = (c * 2 * k + 2 * j + xy) * plane;
                    &out.vectors[at..at + plane]
                };
                let field = DirectionField::from_dense(w, h, &mask, ch(0), ch(1))
                    .map_err(|e| NotFound::Degenerate(e.to_string()))?;
                let voted = vote_point(&field, &voting, rng)
                    .map_err(|e| NotFound::Degenerate(e.to_string()))?;
                score += voted.inlier_ratio / k as f64;
                points.push(voted.point);
                covariances.push(voted.covariance);
            }
            let initial =
                epnp(kps3, &points, intrinsics).map_err(|e| NotFound::Degenerate(e.to_string()))?;
            let pose = if config.refine {
                let weights: Vec<Matrix2<f64>> = covariances
                    .iter()
                    .map(|c| {
                        c.and_then(|c| c.try_inverse())
                            .unwrap_or_else(Matrix2::identity)
                    })
                    .collect();
                refine_pose(
                    &initial,
                    kps3,
                    &points,
                    intrinsics,
                    Some(&weights),
                    &LmConfig::default(),
                )
                .map(|r| r.pose)
                .unwrap_or(initial)
            } else {
                initial
            };
            Ok(KeypointPose {
                pose,
                keypoints: points,
                mask_pixels: pixels,
                score,
            })
        })
        .collect()
}
