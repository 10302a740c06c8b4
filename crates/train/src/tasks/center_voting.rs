//! Inference and loss of the centre-voting network
//! ([`posekit_models::CenterVoting`], shared/specs/seed-004-spec.md §3–4).
//!
//! **Inference** ([`estimate_instances`], a plain function on the
//! network's outputs, §3): per class, the pixels whose arg-max is that
//! class; one RANSAC voting layer over their centre directions finds a
//! centre, its inliers become an instance and leave the pool, and voting
//! repeats (sequential RANSAC, §3.2) until an instance is too weak. Each
//! instance's depth is the mean predicted depth over its inliers (§3.3),
//! its translation the pinhole back-projection of the centre at that depth
//! (Eq. 1), and its rotation the weighted RANSAC of its inliers'
//! quaternions (§3.4), each weighted by the pixel's class probability
//! (\[GAP\]; the spec's proposal).
//!
//! **Loss** ([`center_loss`], §4): `α·CE + β·L_T + γ·L_R` with
//! `L_T = (1/|F|) Σ_F [smoothL1(v̂ − v*) + λ_z·smoothL1(d̂ − T_z*)]` over
//! the ground-truth foreground `F` (\[GAP\]: the paper never defines L_T;
//! the spec's proposal) and `L_R` the shape-match loss with translation
//! (γ = 100) or QLoss (γ = 1). The shape-match loss needs one pose per
//! instance; RANSAC is not differentiable, so training aggregates the dense
//! predictions per ground-truth instance (spec §4.3's proposal): the
//! quaternions of its pixels, sign-aligned to the ground truth and weighted
//! by the class probability, averaged and normalised; the translation is
//! the true centre back-projected at the mean predicted depth, so the loss
//! reaches the depth head too. **NOTE:** Eqs. (3)–(4) print no norm bars;
//! the squared Euclidean norm is meant (spec §10, erratum 1).

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use image::RgbImage;
use nalgebra::{Point2, Point3, Vector2};
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, BopResult, Frame};
use posekit_geometry::points::{FpsStart, farthest_point_sampling};
use posekit_geometry::rotation_voting::{QuaternionRansacConfig, weighted_quaternion_ransac};
use posekit_geometry::voting::{DirectionField, MultiInstanceConfig, VotingConfig, vote_instances};
use posekit_geometry::{Intrinsics, Pose};
use posekit_metrics::model::ObjectModel;
use posekit_metrics::pose_errors::add_or_add_s_m;
use posekit_models::{CenterHeadLayout, CenterVoting, CenterVotingConfig, CenterVotingOutput};
use posekit_nn::losses::{CrossEntropy2dConfig, cross_entropy_2d, shape_match_loss, smooth_l1};
use rand::{SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use super::densefusion::extend_imagenet_planes;
use super::rgbd_unet::{ClassWeighting, class_weights};
use crate::error::TrainError;
use crate::evaluate::load_object_model;
use crate::trainer::{LrSchedule, OptimizerChoice, Stage, TrainConfig, TrainTask};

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
    /// Most instances of one class in an image. \[PROPOSAL\] spec §3.2;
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
    pub fn validate(&self) -> crate::Result<()> {
        let [w, h] = self.size;
        let plane = w * h;
        let bad = |reason: String| {
            Err(TrainError::Config {
                field: "centre-voting outputs".into(),
                reason,
            })
        };
        if plane == 0 || !self.seg.len().is_multiple_of(plane) || self.seg.len() < 2 * plane {
            return bad(format!(
                "{} class logits do not make two or more {w}×{h} planes",
                self.seg.len()
            ));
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
                return bad(format!(
                    "{len} {what} values; {per} × {blocks} planes of {w}×{h} expected"
                ));
            }
        }
        Ok(())
    }

    /// Splits a batch of outputs into one per image.
    pub fn from_batch(out: CenterVotingOutput) -> crate::Result<Vec<Self>> {
        let [b, c, h, w] = out.seg.dims();
        let plane = h * w;
        let host = |t: Tensor<4>, what: &'static str| -> crate::Result<(Vec<f32>, usize)> {
            let ch = t.dims()[1];
            Ok((crate::trainer::host_values(t.into_data(), what)?, ch))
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
) -> crate::Result<Vec<CenterInstance>> {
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

/// Which rotation loss `L_R` is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RotationLoss {
    /// PoseCNN's shape-match loss (PLoss, SLoss for symmetric objects)
    /// on the aggregated pose of each instance. \[PAPER\] the main results.
    ShapeMatch,
    /// QLoss, `log(ε + 1 − |q̂·q|)` per foreground pixel. \[PAPER\] the
    /// alternative.
    QLoss,
}

/// The weights and choices of Eq. (6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CenterLossConfig {
    /// α, the cross-entropy's weight. \[PAPER\] 1.
    pub alpha: f64,
    /// β, L_T's weight. \[PAPER\] 1.
    pub beta: f64,
    /// γ, L_R's weight; `None`: the paper's for the chosen loss (100 for
    /// the shape-match loss, 1 for QLoss). \[PAPER\]
    pub gamma: Option<f64>,
    /// L_R. \[PAPER\] shape match (the main results).
    pub rotation: RotationLoss,
    /// Keep the translation in the shape-match loss (\[PAPER\] on; off is
    /// PoseCNN's rotation-only loss, the paper's Table 4 ablation).
    pub with_translation: bool,
    /// λ_z, the depth term's weight inside L_T. \[GAP\]; spec: 1.
    pub lambda_depth: f64,
    /// Smooth-L1 β of L_T. \[GAP\]; spec: 1.
    pub smooth_l1_beta: f64,
    /// QLoss ε. \[PAPER\] written "e^-4", read as 1e-4 (spec §10,
    /// erratum 3).
    pub q_loss_eps: f64,
    /// Let the aggregation weights (class probabilities) pass gradient to
    /// the segmentation head. \[GAP\]; spec §4.3: configurable, off.
    pub weights_gradient: bool,
}

impl Default for CenterLossConfig {
    fn default() -> Self {
        Self {
            alpha: 1.0,
            beta: 1.0,
            gamma: None,
            rotation: RotationLoss::ShapeMatch,
            with_translation: true,
            lambda_depth: 1.0,
            smooth_l1_beta: 1.0,
            q_loss_eps: 1e-4,
            weights_gradient: false,
        }
    }
}

impl CenterLossConfig {
    /// γ after the paper's default for the chosen loss.
    pub fn gamma(&self) -> f64 {
        self.gamma.unwrap_or(match self.rotation {
            RotationLoss::ShapeMatch => 100.0,
            RotationLoss::QLoss => 1.0,
        })
    }
}

/// A training batch's targets for [`center_loss`] (built on the device).
#[derive(Debug, Clone)]
pub struct CenterTargets {
    /// Class of every pixel `[B, H, W]`.
    pub labels: Tensor<3, Int>,
    /// Foreground `[B, 1, H, W]` (0/1).
    pub mask: Tensor<4>,
    /// For each pixel, its class's channels in the directions head
    /// `[B, 2, H, W]` (0 on the background and class-agnostic).
    pub direction_channels: Tensor<4, Int>,
    /// Its class's depth channel `[B, 1, H, W]`.
    pub depth_channel: Tensor<4, Int>,
    /// Its class's quaternion channels `[B, 4, H, W]`.
    pub quaternion_channels: Tensor<4, Int>,
    /// Unit direction to the instance's centre `[B, 2, H, W]`.
    pub directions: Tensor<4>,
    /// The instance's centre depth, metres `[B, 1, H, W]`.
    pub depth: Tensor<4>,
    /// The instance's unit quaternion `[B, 4, H, W]`.
    pub quaternions: Tensor<4>,
    /// The instances of the batch for the shape-match loss.
    pub instances: InstanceTargets,
}

/// The ground-truth instances of a batch.
#[derive(Debug, Clone)]
pub struct InstanceTargets {
    /// Instance of every pixel of the batch, flattened `[B·H·W]` (−1 for
    /// none); instance `i` is row `i` below.
    pub pixel_instance: Vec<i64>,
    /// Their true quaternions `[N, 4]`.
    pub quaternions: Tensor<2>,
    /// Their true translations `[N, 3]`, metres.
    pub translations: Tensor<2>,
    /// The ray of each true centre, `((c_x − p_x)/f_x, (c_y − p_y)/f_y, 1)`
    /// `[N, 3]`: the translation at depth `z` is `z` times it (Eq. 1).
    pub rays: Tensor<2>,
    /// Model points `[N, M, 3]`, metres.
    pub points: Tensor<3>,
    /// Whether each is symmetric (SLoss).
    pub symmetric: Vec<bool>,
}

/// The terms of the loss of a batch.
#[derive(Debug, Clone)]
pub struct CenterLoss {
    /// The weighted sum.
    pub total: Tensor<1>,
    /// Cross-entropy.
    pub seg: Tensor<1>,
    /// L_T.
    pub translation: Tensor<1>,
    /// L_R (before γ).
    pub rotation: Tensor<1>,
}

/// Eq. (6) on a batch: the network's output `out` against `targets`, the
/// cross-entropy weighted by `class_weights` (empty: none).
///
/// # Errors
/// When the targets do not fit the output (a bug in the caller's batching,
/// reported as a value).
pub fn center_loss(
    out: CenterVotingOutput,
    targets: CenterTargets,
    config: &CenterLossConfig,
    class_weights: &[f32],
) -> crate::Result<CenterLoss> {
    let loss_err = |e: posekit_nn::losses::LossError| TrainError::Config {
        field: "center_loss".into(),
        reason: e.to_string(),
    };
    let [b, _, h, w] = out.seg.dims();
    let ce = CrossEntropy2dConfig::new()
        .with_class_weights((!class_weights.is_empty()).then(|| class_weights.to_vec()));
    let seg = cross_entropy_2d(out.seg.clone(), targets.labels.clone(), &ce).map_err(loss_err)?;
    let mask = targets.mask.clone();
    let count = mask.clone().sum().clamp_min(1.0);
    let dirs = out.directions.gather(1, targets.direction_channels);
    let depth = out.depth.gather(1, targets.depth_channel);
    let beta = config.smooth_l1_beta;
    let l_dir = smooth_l1((dirs - targets.directions) * mask.clone(), beta).sum();
    let l_depth = smooth_l1((depth.clone() - targets.depth) * mask.clone(), beta).sum();
    let translation = (l_dir + l_depth.mul_scalar(config.lambda_depth)) / count.clone();
    let quats = out.quaternions.gather(1, targets.quaternion_channels);
    let rotation = match config.rotation {
        RotationLoss::QLoss => {
            // Mean over the foreground of log(ε + 1 − |q̂·q|); q̂ is unit.
            let dot = (quats * targets.quaternions).sum_dim(1).abs();
            let per_pixel = dot.neg().add_scalar(1.0 + config.q_loss_eps).log();
            (per_pixel * mask).sum() / count
        }
        RotationLoss::ShapeMatch => {
            let inst = &targets.instances;
            let n = inst.symmetric.len();
            if n == 0 {
                seg.zeros_like()
            } else {
                let device = seg.device();
                let pixels = b * h * w;
                if inst.pixel_instance.len() != pixels {
                    return Err(TrainError::Config {
                        field: "center_loss".into(),
                        reason: format!(
                            "{} pixel instances for {pixels} pixels",
                            inst.pixel_instance.len()
                        ),
                    });
                }
                // Assignment matrix [N, B·H·W].
                let mut assign = vec![0f32; n * pixels];
                for (p, &i) in inst.pixel_instance.iter().enumerate() {
                    if let Ok(i) = usize::try_from(i)
                        && i < n
                    {
                        assign[i * pixels + p] = 1.0;
                    }
                }
                let assign = Tensor::<2>::from_data(TensorData::new(assign, [n, pixels]), &device);
                let flat =
                    |t: Tensor<4>, c: usize| t.swap_dims(0, 1).reshape([c, pixels]).swap_dims(0, 1);
                // Class probability of each pixel's true class.
                let probs =
                    softmax(out.seg, 1).gather(1, targets.labels.clone().unsqueeze_dim::<4>(1));
                let probs = if config.weights_gradient {
                    probs
                } else {
                    probs.detach()
                };
                // Sign-align to the true quaternion (detached sign).
                let sign = (quats.clone() * targets.quaternions.clone())
                    .sum_dim(1)
                    .detach()
                    .sign();
                let sign = sign.clone() + sign.equal_elem(0.0).float();
                let weighted = quats * (probs.clone() * sign);
                let q_sum = assign.clone().matmul(flat(weighted, 4));
                let q_norm = q_sum.clone().square().sum_dim(1).add_scalar(1e-12).sqrt();
                let pred_q = q_sum / q_norm;
                let pixels_per = assign.clone().sum_dim(1).clamp_min(1.0);
                let z = assign.matmul(flat(depth, 1)) / pixels_per;
                let pred_t = inst.rays.clone() * z;
                shape_match_loss(
                    pred_q,
                    pred_t,
                    inst.quaternions.clone(),
                    inst.translations.clone(),
                    inst.points.clone(),
                    &inst.symmetric,
                    config.with_translation,
                )
                .map_err(loss_err)?
            }
        }
    };
    let total = seg.clone().mul_scalar(config.alpha)
        + translation.clone().mul_scalar(config.beta)
        + rotation.clone().mul_scalar(config.gamma());
    Ok(CenterLoss {
        total,
        seg,
        translation,
        rotation,
    })
}

/// Input size of the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CenterInputConfig {
    /// Width, pixels. \[PAPER\] 640.
    pub width: usize,
    /// Height, pixels. \[PAPER\] 480.
    pub height: usize,
}

impl Default for CenterInputConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
        }
    }
}

impl CenterInputConfig {
    /// Checks the size.
    pub fn validate(&self) -> crate::Result<()> {
        if self.width == 0 || self.height == 0 || self.width > 4096 || self.height > 4096 {
            return Err(TrainError::Config {
                field: "input".into(),
                reason: format!("{}×{} must be within 1..=4096", self.width, self.height),
            });
        }
        Ok(())
    }
}

/// One instance of a sample.
#[derive(Debug, Clone, PartialEq)]
pub struct CenterSampleInstance {
    /// Its class (1-based; 0 is the background).
    pub class: u8,
    /// Its object.
    pub obj_id: u32,
    /// Its 2D centre (the projected object origin) at the input scale.
    pub centre: Point2<f64>,
    /// Its pose (object → camera, metres).
    pub pose: Pose,
    /// Its visible pixels at the input scale.
    pub pixels: usize,
}

/// One frame at the input size.
#[derive(Debug, Clone)]
pub struct CenterSample {
    /// Colour.
    pub rgb: RgbImage,
    /// Instance of every pixel (0 = none, `i + 1` = `instances[i]`).
    pub instance_map: Vec<u8>,
    /// The visible instances of the run's objects.
    pub instances: Vec<CenterSampleInstance>,
    /// Intrinsics at the input scale.
    pub intrinsics: Intrinsics,
    /// Scene and image ids.
    pub source: (u32, u32),
}

/// The frames of a split with their centre-voting targets.
#[derive(Debug)]
pub struct CenterDataset {
    /// Frames.
    pub samples: Vec<CenterSample>,
    /// Object id of class `k` at `class_ids[k − 1]`.
    pub class_ids: Vec<u32>,
    /// Evaluation model of each class's object.
    pub models: Vec<ObjectModel>,
    /// The shape-match loss's points of each class's object (object
    /// frame, metres).
    pub loss_points: Vec<Vec<Point3<f64>>>,
}

/// Instances smaller than this many visible pixels at the input scale are
/// background in the targets and are not evaluated.
const MIN_INSTANCE_PIXELS: usize = 20;

impl CenterDataset {
    /// Every frame of split `split` of BOP dataset `root`, for the objects
    /// `class_ids`, with `loss_points` points per object for the
    /// shape-match loss (farthest-point samples of its vertices).
    pub fn from_bop(
        root: &Path,
        split: &str,
        class_ids: &[u32],
        input: &CenterInputConfig,
        loss_points: usize,
    ) -> crate::Result<Self> {
        input.validate()?;
        if class_ids.is_empty() || class_ids.len() > 254 {
            return Err(TrainError::Config {
                field: "objects".into(),
                reason: format!("{} objects; 1 to 254 are needed", class_ids.len()),
            });
        }
        let ds = BopDataset::open(root)?;
        let models = class_ids
            .iter()
            .map(|&id| load_object_model(&ds, id))
            .collect::<crate::Result<Vec<_>>>()?;
        let loss_points = models
            .iter()
            .map(|m| {
                let pts = m.points_m();
                let idx =
                    farthest_point_sampling(pts, loss_points.min(pts.len()), FpsStart::Index(0))
                        .map_err(|e| TrainError::Config {
                            field: "loss_points".into(),
                            reason: format!("{}: {e}", m.name()),
                        })?;
                Ok(idx.into_iter().map(|i| pts[i]).collect())
            })
            .collect::<crate::Result<Vec<_>>>()?;
        let mut out = Self {
            samples: Vec::new(),
            class_ids: class_ids.to_vec(),
            models,
            loss_points,
        };
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                out.push_frame(&scene.load_frame(im)?, input)?;
            }
        }
        if out.samples.is_empty() {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: "no frame".into(),
            });
        }
        Ok(out)
    }

    /// Resamples `frame` to the input size and adds it.
    pub fn push_frame(&mut self, frame: &Frame, input: &CenterInputConfig) -> crate::Result<()> {
        let r = super::resample_frame(
            frame,
            &self.class_ids,
            [input.width, input.height],
            MIN_INSTANCE_PIXELS,
            |_, inst, k| {
                let t = inst.pose.translation;
                (t.z > 0.0 && t.iter().all(|v| v.is_finite())).then(|| {
                    (
                        inst.obj_id,
                        k.project_unchecked(&Point3::from(t)),
                        inst.pose,
                    )
                })
            },
        )?;
        self.samples.push(CenterSample {
            instances: r
                .kept
                .into_iter()
                .map(
                    |(class, pixels, (obj_id, centre, pose))| CenterSampleInstance {
                        class,
                        obj_id,
                        centre,
                        pose,
                        pixels,
                    },
                )
                .collect(),
            rgb: r.crop.rgb,
            instance_map: r.instance_map,
            intrinsics: r.crop.intrinsics,
            source: (frame.scene_id, frame.im_id),
        });
        Ok(())
    }

    /// The class of every pixel of every sample, for the class weights.
    pub fn label_maps(&self) -> Vec<Vec<u8>> {
        self.samples
            .iter()
            .map(|s| {
                let classes: Vec<u8> = s.instances.iter().map(|t| t.class).collect();
                super::instance_classes(&s.instance_map, &classes)
            })
            .collect()
    }

    /// Classes with the background.
    pub fn num_classes(&self) -> usize {
        self.class_ids.len() + 1
    }
}

/// A batch on the device.
#[derive(Debug, Clone)]
pub struct CenterBatch {
    /// ImageNet-normalised colour `[B, 3, H, W]`.
    pub rgb: Tensor<4>,
    /// The loss's targets.
    pub targets: CenterTargets,
}

/// The batch of samples `indices` for a network with `layout`, the colour
/// jittered when `color` is given.
pub fn make_batch(
    data: &CenterDataset,
    indices: &[usize],
    layout: CenterHeadLayout,
    color: Option<&PhotometricConfig>,
    rng: &mut StdRng,
    device: &Device,
) -> CenterBatch {
    let first = &data.samples[indices[0]].rgb;
    let (w, h) = (first.width() as usize, first.height() as usize);
    let b = indices.len();
    let plane = w * h;
    let mut rgb = Vec::with_capacity(b * 3 * plane);
    let mut labels = vec![0i64; b * plane];
    let mut mask = vec![0f32; b * plane];
    let mut dch = vec![0i64; b * 2 * plane];
    let mut zch = vec![0i64; b * plane];
    let mut qch = vec![0i64; b * 4 * plane];
    let mut dirs = vec![0f32; b * 2 * plane];
    let mut depth = vec![0f32; b * plane];
    let mut quats = vec![0f32; b * 4 * plane];
    let mut pixel_instance = vec![-1i64; b * plane];
    let (mut gq, mut gt, mut rays, mut points, mut symmetric) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let m = data.loss_points.iter().map(Vec::len).min().unwrap_or(0);
    for (n, &i) in indices.iter().enumerate() {
        let s = &data.samples[i];
        let mut img = s.rgb.clone();
        if let Some(c) = color {
            photometric(&mut img, c, rng);
        }
        extend_imagenet_planes(&mut rgb, &img);
        let first_instance = symmetric.len();
        for inst in &s.instances {
            let class = usize::from(inst.class) - 1;
            let t = inst.pose.translation;
            gq.extend(inst.pose.quat().map(|v| v as f32));
            gt.extend([t.x as f32, t.y as f32, t.z as f32]);
            rays.extend([(t.x / t.z) as f32, (t.y / t.z) as f32, 1.0]);
            points.extend(
                data.loss_points[class][..m]
                    .iter()
                    .flat_map(|p| [p.x as f32, p.y as f32, p.z as f32]),
            );
            symmetric.push(data.models.get(class).is_some_and(ObjectModel::symmetric));
        }
        for q in 0..plane {
            let slot = usize::from(s.instance_map[q]);
            let Some(inst) = slot.checked_sub(1).and_then(|t| s.instances.get(t)) else {
                continue;
            };
            let at = n * plane + q;
            let class = usize::from(inst.class) - 1;
            let block = match layout {
                CenterHeadLayout::ClassSpecific => class,
                CenterHeadLayout::ClassAgnostic => 0,
            };
            labels[at] = i64::from(inst.class);
            mask[at] = 1.0;
            pixel_instance[at] = (first_instance + slot - 1) as i64;
            let d = inst.centre - Point2::new((q % w) as f64, (q / w) as f64);
            let norm = d.norm();
            for c in 0..2 {
                let k = (n * 2 + c) * plane + q;
                dch[k] = (2 * block + c) as i64;
                if norm > 1e-9 {
                    dirs[k] = (d[c] / norm) as f32;
                }
            }
            zch[at] = block as i64;
            depth[at] = inst.pose.translation.z as f32;
            for (c, v) in inst.pose.quat().into_iter().enumerate() {
                let k = (n * 4 + c) * plane + q;
                qch[k] = (4 * block + c) as i64;
                quats[k] = v as f32;
            }
        }
    }
    let n = symmetric.len();
    let t4 =
        |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [b, c, h, w]), device);
    let i4 = |v: Vec<i64>, c: usize| {
        Tensor::<4, Int>::from_data(TensorData::new(v, [b, c, h, w]), device)
    };
    let t2 = |v: Vec<f32>, c: usize| Tensor::<2>::from_data(TensorData::new(v, [n, c]), device);
    CenterBatch {
        rgb: t4(rgb, 3),
        targets: CenterTargets {
            labels: Tensor::from_data(TensorData::new(labels, [b, h, w]), device),
            mask: t4(mask, 1),
            direction_channels: i4(dch, 2),
            depth_channel: i4(zch, 1),
            quaternion_channels: i4(qch, 4),
            directions: t4(dirs, 2),
            depth: t4(depth, 1),
            quaternions: t4(quats, 4),
            instances: InstanceTargets {
                pixel_instance,
                quaternions: t2(gq, 4),
                translations: t2(gt, 3),
                rays: t2(rays, 3),
                points: Tensor::from_data(TensorData::new(points, [n, m, 3]), device),
                symmetric,
            },
        },
    }
}

/// Accuracy of a set of estimates against the ground truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CenterReport {
    /// Instances scored (every visible instance of the run's objects).
    pub instances: usize,
    /// ADD(-S) below 10 % of the diameter, fraction.
    pub add_10: f64,
    /// Instances with no estimate of their class near their centre.
    pub not_found: usize,
    /// Frames' pairs of instances of one object.
    pub pairs: usize,
    /// Share of those pairs whose two instances each got their own
    /// estimate (within `match_radius_px` of their centres).
    pub pairs_separated: f64,
}

/// Matches a frame's estimates to its instances: per class, greedily by
/// centre distance, one estimate per instance, at most `radius` pixels
/// away. `out[i]` is the estimate of `instances[i]`.
pub fn match_instances(
    instances: &[CenterSampleInstance],
    found: &[CenterInstance],
    radius: f64,
) -> Vec<Option<usize>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, inst) in instances.iter().enumerate() {
        for (j, f) in found.iter().enumerate() {
            let d = (f.centre - inst.centre).norm();
            if f.class == usize::from(inst.class) && d <= radius {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![None; instances.len()];
    let mut used = vec![false; found.len()];
    for (_, i, j) in pairs {
        if out[i].is_none() && !used[j] {
            out[i] = Some(j);
            used[j] = true;
        }
    }
    out
}

/// Runs `model` over `data` in batches of 4 and hands each sample, its
/// instances and its share of the batch's wall time to `each`.
pub fn estimate_split(
    model: &CenterVoting,
    data: &CenterDataset,
    config: &CenterInference,
    device: &Device,
    mut each: impl FnMut(&CenterSample, Vec<CenterInstance>, f64),
) -> crate::Result<()> {
    let mut rng = StdRng::seed_from_u64(7);
    let all: Vec<usize> = (0..data.samples.len()).collect();
    for chunk in all.chunks(4) {
        let t = std::time::Instant::now();
        let batch = make_batch(data, chunk, model.layout(), None, &mut rng, device);
        let outs = CenterHostOutput::from_batch(model.forward(batch.rgb))?;
        for (out, &i) in outs.iter().zip(chunk) {
            let s = &data.samples[i];
            let found = estimate_instances(out, &s.intrinsics, config, &mut rng)?;
            each(s, found, t.elapsed().as_secs_f64() / chunk.len() as f64);
        }
    }
    Ok(())
}

/// Estimates every sample of `data` and scores every instance against
/// `data`'s models, and the separation of same-object pairs.
pub fn evaluate(
    model: &CenterVoting,
    data: &CenterDataset,
    config: &CenterInference,
    match_radius_px: f64,
    device: &Device,
) -> crate::Result<CenterReport> {
    let (mut n, mut ok, mut missed, mut pairs, mut separated) =
        (0usize, 0usize, 0usize, 0usize, 0usize);
    estimate_split(model, data, config, device, |s, found, _| {
        let matched = match_instances(&s.instances, &found, match_radius_px);
        for (inst, m) in s.instances.iter().zip(&matched) {
            let Some(model_m) = data.models.get(usize::from(inst.class) - 1) else {
                continue;
            };
            n += 1;
            match m {
                Some(j) => {
                    let e = add_or_add_s_m(&found[*j].pose, &inst.pose, model_m);
                    if e < 0.1 * model_m.diameter_m() {
                        ok += 1;
                    }
                }
                None => missed += 1,
            }
        }
        for a in 0..s.instances.len() {
            for b in a + 1..s.instances.len() {
                if s.instances[a].class == s.instances[b].class {
                    pairs += 1;
                    if matched[a].is_some() && matched[b].is_some() {
                        separated += 1;
                    }
                }
            }
        }
    })?;
    let frac = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    Ok(CenterReport {
        instances: n,
        add_10: frac(ok, n),
        not_found: missed,
        pairs,
        pairs_separated: frac(separated, pairs),
    })
}

/// The validation metric that selects the best checkpoint: ADD(-S) below
/// 10 % of the diameter, fraction.
pub const ADD_METRIC: &str = "add_10";

/// The training task of [`CenterVoting`].
#[derive(Debug)]
pub struct CenterVotingTask {
    /// Training frames.
    pub train: CenterDataset,
    /// Validation frames.
    pub valid: CenterDataset,
    /// Head layout of the network.
    pub layout: CenterHeadLayout,
    /// Colour jitter of the training frames (`None`: off).
    pub color: Option<PhotometricConfig>,
    /// Loss weights.
    pub loss: CenterLossConfig,
    /// Inference settings of the validation.
    pub inference: CenterInference,
    /// Centre distance within which an estimate counts as an instance's.
    pub match_radius_px: f64,
    /// Cross-entropy weight of each class (background first).
    pub class_weights: Vec<f32>,
}

impl TrainTask for CenterVotingTask {
    type Model = CenterVoting;
    type Batch = CenterBatch;

    fn train_len(&self) -> usize {
        self.train.samples.len()
    }

    fn batch(
        &self,
        indices: &[usize],
        _stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> crate::Result<Self::Batch> {
        Ok(make_batch(
            &self.train,
            indices,
            self.layout,
            self.color.as_ref(),
            rng,
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        center_loss(
            model.forward(batch.rgb),
            batch.targets,
            &self.loss,
            &self.class_weights,
        )
        .expect("centre-voting batches are built consistent with the network")
        .total
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        _stage: &Stage,
    ) -> crate::Result<BTreeMap<String, f64>> {
        if self.valid.samples.is_empty() {
            return Ok(BTreeMap::new());
        }
        let r = evaluate(
            model,
            &self.valid,
            &self.inference,
            self.match_radius_px,
            device,
        )?;
        Ok(BTreeMap::from([
            (ADD_METRIC.to_string(), r.add_10),
            ("pairs_separated".to_string(), r.pairs_separated),
        ]))
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((ADD_METRIC, true))
    }
}

/// Everything a `posekit train center-voting` run needs besides the data.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CenterVotingRun {
    /// The network; `num_objects` is set from the data.
    pub model: CenterVotingConfig,
    /// Input size.
    pub input: CenterInputConfig,
    /// Colour jitter (`null` = off). \[PAPER\] colour jittering and
    /// channel shift; the geometric augmentations change the pose label
    /// and are not applied (spec §5).
    pub color: Option<PhotometricConfig>,
    /// Loss weights.
    pub loss: CenterLossConfig,
    /// Model points per object for the shape-match loss. \[GAP\]; spec
    /// 500–3000: 500.
    pub loss_points: usize,
    /// Class weights of the cross-entropy. \[PAPER\] none.
    pub class_weighting: ClassWeighting,
    /// Voting.
    pub inference: CenterInference,
    /// Centre distance within which an estimate counts as an instance's
    /// in evaluation, pixels at the input scale. \[GAP\] 8.
    pub match_radius_px: f64,
    /// Training settings. \[PAPER\] SGD, momentum 0.9, lr 1e-3, 200
    /// epochs; \[GAP\] batch 8, no decay.
    pub train: TrainConfig,
    /// Training split.
    pub train_split: String,
    /// Validation split (skipped when absent).
    pub valid_split: String,
    /// Objects (empty = every object of `models_info.json`).
    pub objects: Vec<u32>,
}

impl Default for CenterVotingRun {
    fn default() -> Self {
        Self {
            model: CenterVotingConfig::new(1),
            input: CenterInputConfig::default(),
            color: Some(PhotometricConfig::default()),
            loss: CenterLossConfig::default(),
            loss_points: 500,
            class_weighting: ClassWeighting::Uniform,
            inference: CenterInference::default(),
            match_radius_px: 8.0,
            train: TrainConfig {
                epochs: 200,
                batch_size: 8,
                learning_rate: 1e-3,
                optimizer: OptimizerChoice::Sgd { momentum: 0.9 },
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
        }
    }
}

impl CenterVotingRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_center_voting`: frames at 160×128 (padded to a multiple of
    /// 32, not 128), B0 with EfficientDet-D0's BiFPN (64 × 3), decoder
    /// 64 → 32, median-frequency class weights, 200 loss points, batch 8,
    /// 5 epochs, the paper's SGD.
    pub fn cpu_tiny() -> Self {
        Self {
            model: CenterVotingConfig::new(1)
                .with_variant(posekit_nn::backbones::EfficientNetVariant::B0)
                .with_decoder_widths([64, 32])
                .with_pad_multiple(32),
            input: CenterInputConfig {
                width: 160,
                height: 128,
            },
            loss_points: 200,
            class_weighting: ClassWeighting::MedianFrequency,
            match_radius_px: 4.0,
            train: TrainConfig {
                epochs: 5,
                ..Self::default().train
            },
            ..Self::default()
        }
    }
}

/// What a run stores in `config.json` besides the training settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SavedTask {
    model: CenterVotingConfig,
    input: CenterInputConfig,
    inference: CenterInference,
    match_radius_px: f64,
    class_ids: Vec<u32>,
    loss_points: usize,
}

/// What [`CenterVotingRun::train`] returns.
#[derive(Debug)]
pub struct CenterVotingRunResult {
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// History and best metric.
    pub state: crate::history::TrainState,
    /// Training frames.
    pub train_samples: usize,
    /// Validation frames.
    pub valid_samples: usize,
}

impl CenterVotingRun {
    /// Trains on BOP dataset `data` into run directory `run`.
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> crate::Result<CenterVotingRunResult> {
        let ds = BopDataset::open(data)?;
        let class_ids: Vec<u32> = if self.objects.is_empty() {
            ds.object_ids()
        } else {
            self.objects.clone()
        };
        let load = |split: &str| {
            CenterDataset::from_bop(data, split, &class_ids, &self.input, self.loss_points)
        };
        let train = load(&self.train_split)?;
        let has_valid = ds.scene_ids(&self.valid_split).is_ok_and(|s| !s.is_empty());
        let valid = if has_valid {
            load(&self.valid_split)?
        } else {
            CenterDataset {
                samples: Vec::new(),
                class_ids: class_ids.clone(),
                models: Vec::new(),
                loss_points: train.loss_points.clone(),
            }
        };
        let mut model = self.model.clone();
        model.num_objects = class_ids.len();
        model.check().map_err(|reason| TrainError::Config {
            field: "model".into(),
            reason,
        })?;
        let saved = SavedTask {
            model: model.clone(),
            input: self.input,
            inference: self.inference,
            match_radius_px: self.match_radius_px,
            class_ids: class_ids.clone(),
            loss_points: self.loss_points,
        };
        let maps = train.label_maps();
        let refs: Vec<&[u8]> = maps.iter().map(Vec::as_slice).collect();
        let class_weights = class_weights(self.class_weighting, &refs, train.num_classes());
        let task = CenterVotingTask {
            train,
            valid,
            layout: model.head_layout,
            color: self.color,
            loss: self.loss,
            inference: self.inference,
            match_radius_px: self.match_radius_px,
            class_weights,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let net = model.init(&device);
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, net, task_json, resume)?;
        Ok(CenterVotingRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
        })
    }
}

/// A trained centre-voting network with its run's settings.
#[derive(Debug)]
pub struct TrainedCenterVoting {
    /// The network (best checkpoint, or the latest without validation).
    pub model: CenterVoting,
    /// Object id of each class `k ≥ 1`.
    pub class_ids: Vec<u32>,
    /// Input size of the run.
    pub input: CenterInputConfig,
    /// Voting.
    pub inference: CenterInference,
    /// Evaluation's matching radius.
    pub match_radius_px: f64,
    loss_points: usize,
}

impl TrainedCenterVoting {
    /// Loads the best checkpoint of `run` (falling back to the latest).
    pub fn load(run: &Path, device: &Device) -> crate::Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask = dir.read_task("a centre-voting")?;
        task.model
            .check()
            .map_err(|reason| TrainError::Checkpoint {
                path: run.join("config.json"),
                reason,
            })?;
        if task.class_ids.len() != task.model.num_objects {
            return Err(TrainError::Checkpoint {
                path: run.join("config.json"),
                reason: format!(
                    "{} objects for a network of {}",
                    task.class_ids.len(),
                    task.model.num_objects
                ),
            });
        }
        let model = dir.load_best_model(task.model.init(device))?;
        Ok(Self {
            model,
            class_ids: task.class_ids,
            input: task.input,
            inference: task.inference,
            match_radius_px: task.match_radius_px,
            loss_points: task.loss_points,
        })
    }

    /// The frames of a BOP split as this run makes them.
    pub fn samples(&self, data: &Path, split: &str) -> crate::Result<CenterDataset> {
        CenterDataset::from_bop(data, split, &self.class_ids, &self.input, self.loss_points)
    }

    /// ADD(-S) accuracy and pair separation on a BOP split.
    pub fn evaluate_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> crate::Result<CenterReport> {
        evaluate(
            &self.model,
            &self.samples(data, split)?,
            &self.inference,
            self.match_radius_px,
            device,
        )
    }

    /// BOP result rows (one per found instance) for split `split`.
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> crate::Result<Vec<BopResult>> {
        let samples = self.samples(data, split)?;
        let mut rows = Vec::new();
        estimate_split(
            &self.model,
            &samples,
            &self.inference,
            device,
            |s, found, time_s| {
                for f in found {
                    rows.push(BopResult {
                        scene_id: s.source.0,
                        im_id: s.source.1,
                        obj_id: self.class_ids[f.class - 1],
                        score: f.score,
                        pose: f.pose,
                        time_s,
                    });
                }
            },
        )?;
        Ok(rows)
    }
}

#[cfg(test)]
mod tests;
