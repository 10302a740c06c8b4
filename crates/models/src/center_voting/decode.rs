//! From the network's outputs to poses: pure functions on host values,
//! with a typed outcome for every object that gets none.

use crate::decode_error::{DecodeError, host_values};
use crate::{CenterHeadLayout, CenterVotingOutput};
use burn::tensor::Tensor;
use nalgebra::{Point2, Vector2};
use posekit_geometry::rotation_voting::{QuaternionRansacConfig, weighted_quaternion_ransac};
use posekit_geometry::voting::{DirectionField, MultiInstanceConfig, VotingConfig, vote_instances};
use posekit_geometry::{Intrinsics, Pose};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

/// Settings of [`estimate_instances`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CenterInference {
    /// Fewest pixels of a class for it to be voted on. \[GAP\]; \[EXT\]
    /// PVNet's 5 is for one keypoint of a found object; 30 here, as the
    /// keypoint network's.
    pub min_mask_pixels: usize,
    /// RANSAC hypotheses per round. \[EXT\] PVNet 128.
    pub hypotheses: usize,
    /// Cosine threshold of a vote. \[EXT\] PVNet 0.99.
    pub inlier_cos_threshold: f64,
    /// Most RANSAC rounds. \[EXT\] PVNet 20.
    pub max_rounds: usize,
    /// Most instances of one class in an image. \[PROPOSAL\] docs/papers.md;
    /// 1 would do for LINEMOD, the synthetic scenes hold pairs.
    pub max_instances: usize,
    /// An instance needs this many inlier pixels… \[GAP\]
    pub min_inliers: usize,
    /// …and this share of the class's pixels still unassigned. \[GAP\]
    pub min_inlier_fraction: f64,
    /// Quaternion candidates. \[GAP\]; spec 50–100: 100.
    pub quaternion_iterations: usize,
    /// Quaternion inlier angle, degrees. \[GAP\]; placeholder 10°.
    pub quaternion_inlier_deg: f64,
    /// Return the weighted mean of the winner's inliers instead of the
    /// winner. \[GAP\] off, as the paper.
    pub average_quaternion_inliers: bool,
    /// Give a pixel that votes for several instances' centres to the one
    /// its direction points at most directly (its depth and quaternion
    /// then count for that instance only); off: to the first found, as
    /// sequential RANSAC leaves it. \[GAP\] on.
    pub exclusive_inliers: bool,
}

impl Default for CenterInference {
    fn default() -> Self {
        Self {
            min_mask_pixels: 30,
            hypotheses: 128,
            inlier_cos_threshold: 0.99,
            max_rounds: 20,
            max_instances: 4,
            min_inliers: 20,
            min_inlier_fraction: 0.1,
            quaternion_iterations: 100,
            quaternion_inlier_deg: 10.0,
            average_quaternion_inliers: false,
            exclusive_inliers: true,
        }
    }
}

/// The network's outputs for one image on the host, row-major planes.
#[derive(Debug, Clone)]
pub struct CenterHostOutput {
    /// Width and height.
    pub size: [usize; 2],
    /// Class logits `[K + 1, H, W]`.
    pub seg: Vec<f32>,
    /// Centre directions `[2K, H, W]` (`[2, H, W]` class-agnostic).
    pub directions: Vec<f32>,
    /// Centre depth, metres, `[K, H, W]` (`[1, H, W]`).
    pub depth: Vec<f32>,
    /// Quaternions `[4K, H, W]` (`[4, H, W]`), `w, x, y, z`.
    pub quaternions: Vec<f32>,
    /// Head layout.
    pub layout: CenterHeadLayout,
}

impl CenterHostOutput {
    /// Checks that the planes fit the size and one another: `K + 1 ≥ 2`
    /// class planes, and `2`, `1`, `4` planes per class block (one block
    /// class-agnostic).
    pub fn validate(&self) -> Result<(), DecodeError> {
        let [w, h] = self.size;
        let plane = w * h;

        if plane == 0 || !self.seg.len().is_multiple_of(plane) || self.seg.len() < 2 * plane {
            return Err(DecodeError::Shape {
                what: "centre-voting outputs",
                reason: format!(
                    "{} class logits do not make two or more {w}×{h} planes",
                    self.seg.len()
                ),
            });
        }
        let blocks = match self.layout {
            CenterHeadLayout::ClassSpecific => self.seg.len() / plane - 1,
            CenterHeadLayout::ClassAgnostic => 1,
        };
        for (what, len, per) in [
            ("directions", self.directions.len(), 2),
            ("depth", self.depth.len(), 1),
            ("quaternions", self.quaternions.len(), 4),
        ] {
            if len != per * blocks * plane {
                return Err(DecodeError::Shape {
                    what: "centre-voting outputs",
                    reason: format!(
                        "{len} {what} values; {per} × {blocks} planes of {w}×{h} expected"
                    ),
                });
            }
        }
        Ok(())
    }

    /// Splits a batch of outputs into one per image.
    pub fn from_batch(out: CenterVotingOutput) -> Result<Vec<Self>, DecodeError> {
        let [b, c, h, w] = out.seg.dims();
        let plane = h * w;
        let host = |t: Tensor<4>, what: &'static str| -> Result<(Vec<f32>, usize), DecodeError> {
            let ch = t.dims()[1];
            Ok((host_values(t.into_data(), what)?, ch))
        };
        let (seg, _) = host(out.seg, "class logits")?;
        let (dirs, cd) = host(out.directions, "centre directions")?;
        let (depth, cz) = host(out.depth, "centre depth")?;
        let (quats, cq) = host(out.quaternions, "quaternions")?;
        let part =
            |v: &[f32], ch: usize, n: usize| v[n * ch * plane..(n + 1) * ch * plane].to_vec();
        Ok((0..b)
            .map(|n| Self {
                size: [w, h],
                seg: part(&seg, c, n),
                directions: part(&dirs, cd, n),
                depth: part(&depth, cz, n),
                quaternions: part(&quats, cq, n),
                layout: out.layout,
            })
            .collect())
    }
}

/// One instance found by [`estimate_instances`].
#[derive(Debug, Clone, PartialEq)]
pub struct CenterInstance {
    /// Its class (1-based; 0 is the background).
    pub class: usize,
    /// Its voted 2D centre, pixels.
    pub centre: Point2<f64>,
    /// Object → camera, metres.
    pub pose: Pose,
    /// Pixels whose depth and quaternion make the pose.
    pub inliers: usize,
    /// The quaternion consensus (the winner's share of the inlier
    /// weight) times the mean class probability of its pixels, in
    /// `[0, 1]`.
    pub score: f64,
}

/// Every instance of every class in one image, most supported first within
/// a class, through the one RANSAC voting layer. A class with too few
/// pixels, or whose voting finds no consensus, contributes none; a
/// geometric failure (a non-positive or non-finite depth, degenerate or
/// non-finite quaternions or class scores) drops that instance, never the
/// image.
///
/// # Errors
/// When the output's planes do not fit ([`CenterHostOutput::validate`]).
pub fn estimate_instances(
    out: &CenterHostOutput,
    intrinsics: &Intrinsics,
    config: &CenterInference,
    rng: &mut StdRng,
) -> Result<Vec<CenterInstance>, DecodeError> {
    out.validate()?;
    let [w, h] = out.size;
    let plane = w * h;
    let classes = out.seg.len() / plane;
    // Arg-max and the soft-max probability of the winning class.
    let mut arg = vec![0usize; plane];
    let mut prob = vec![0f64; plane];
    for q in 0..plane {
        let logit = |c: usize| f64::from(out.seg[c * plane + q]);
        let best = (0..classes)
            .max_by(|&a, &b| logit(a).total_cmp(&logit(b)))
            .unwrap_or(0);
        let z: f64 = (0..classes).map(|c| (logit(c) - logit(best)).exp()).sum();
        arg[q] = best;
        prob[q] = 1.0 / z;
    }
    let voting = VotingConfig {
        hypotheses_per_round: config.hypotheses,
        inlier_cos_threshold: config.inlier_cos_threshold,
        max_rounds: config.max_rounds,
        covariance_hypotheses: 0,
        ..VotingConfig::default()
    };
    let multi = MultiInstanceConfig {
        max_instances: config.max_instances,
        min_inliers: config.min_inliers,
        min_inlier_fraction: config.min_inlier_fraction,
    };
    let quat_cfg = QuaternionRansacConfig {
        iterations: config.quaternion_iterations,
        inlier_angle_rad: config.quaternion_inlier_deg.to_radians(),
        average_inliers: config.average_quaternion_inliers,
    };
    let mut found = Vec::new();
    for class in 1..classes {
        let block = match out.layout {
            CenterHeadLayout::ClassSpecific => class - 1,
            CenterHeadLayout::ClassAgnostic => 0,
        };
        let at = |head: &[f32], per: usize, ch: usize, q: usize| {
            f64::from(head[(block * per + ch) * plane + q])
        };
        // Keep the pixel index of every voter: DirectionField drops pixels
        // with zero or non-finite directions.
        let (mut pixels, mut dirs, mut index) = (Vec::new(), Vec::new(), Vec::new());
        for q in (0..plane).filter(|&q| arg[q] == class) {
            let d = Vector2::new(at(&out.directions, 2, 0, q), at(&out.directions, 2, 1, q));
            let n = d.norm();
            if n.is_finite() && n > 1e-12 {
                pixels.push(Point2::new((q % w) as f64, (q / w) as f64));
                dirs.push(d);
                index.push(q);
            }
        }
        if pixels.len() < config.min_mask_pixels {
            continue;
        }
        let Ok(field) = DirectionField::new(&pixels, &dirs) else {
            continue;
        };
        let Ok(instances) = vote_instances(&field, &voting, &multi, rng) else {
            continue;
        };
        let members = if config.exclusive_inliers {
            nearest_direction_members(&field, &instances, config.inlier_cos_threshold)
        } else {
            instances.iter().map(|v| v.inliers.clone()).collect()
        };
        for (voted, members) in instances.into_iter().zip(members) {
            if members.is_empty() {
                continue;
            }
            let qs: Vec<usize> = members.iter().map(|&i| index[i]).collect();
            let depths: Vec<f64> = qs
                .iter()
                .map(|&q| at(&out.depth, 1, 0, q))
                .filter(|z| z.is_finite())
                .collect();
            if depths.is_empty() {
                continue;
            }
            let z = depths.iter().sum::<f64>() / depths.len() as f64;
            if z <= 0.0 {
                continue;
            }
            let quats: Vec<[f64; 4]> = qs
                .iter()
                .map(|&q| std::array::from_fn(|c| at(&out.quaternions, 4, c, q)))
                .collect();
            let weights: Vec<f64> = qs.iter().map(|&q| prob[q]).collect();
            let Ok(rot) = weighted_quaternion_ransac(&quats, &weights, &quat_cfg, rng) else {
                continue;
            };
            let t = intrinsics.back_project(&voted.point, z).coords;
            let Ok(pose) = Pose::from_quat_translation(rot.quat, t) else {
                continue;
            };
            found.push(CenterInstance {
                class,
                centre: voted.point,
                pose,
                inliers: qs.len(),
                score: rot.weight_fraction * weights.iter().sum::<f64>() / weights.len() as f64,
            });
        }
    }
    Ok(found)
}

/// Each pixel of `field` that votes for one or more of `instances`' centres
/// (cosine at least `cos`), given to the centre its direction points at
/// most directly; `out[i]` holds instance `i`'s pixels. Sequential RANSAC
/// gives a pixel to the first centre it votes for, and a pixel on the far
/// side of one instance often also votes for a neighbour's centre.
fn nearest_direction_members(
    field: &DirectionField,
    instances: &[posekit_geometry::voting::VotedPoint],
    cos: f64,
) -> Vec<Vec<usize>> {
    let mut out = vec![Vec::new(); instances.len()];
    for (i, (p, d)) in field.pixels.iter().zip(&field.directions).enumerate() {
        let best = instances
            .iter()
            .enumerate()
            .filter_map(|(k, v)| {
                let e = v.point - p;
                let n = e.norm();
                (n > 1e-9).then(|| (k, e.dot(d) / n))
            })
            .filter(|&(_, c)| c >= cos)
            .max_by(|a, b| a.1.total_cmp(&b.1));
        if let Some((k, _)) = best {
            out[k].push(i);
        }
    }
    out
}
