//! Training data, loss and inference of the keypoint-voting network
//! ([`posekit_models::KeypointVoting`], shared/specs/seed-003-spec.md).
//!
//! **Keypoints** (§3.1): per object, `num_keypoints` points farthest-point
//! sampled on the model's vertices from its bounding-box centre (\[VAGUE\]
//! which centre; clean-pvnet's), the centre itself left out
//! (`include_centre`: \[VAGUE\], PVNet keeps it as a 9th).
//!
//! **Samples**: a whole frame resampled to the input size, the class of
//! every pixel (its visible instance's object, 0 = background), and the 2D
//! keypoints of every instance. At each pixel of an instance the targets are
//! the unit directions to that instance's keypoints (Eq. 1) and the
//! keypoints themselves (for the voting loss), in the channels of its
//! class; a frame may hold several objects and several instances.
//!
//! **Augmentation** (§4, "following PVNet"): a random rotation, scale and
//! shift of the whole frame, applied to the colour (bilinear), the instance
//! map (nearest) and the keypoints (exactly); the directions are computed
//! afterwards from the moved keypoints, never warped. Colour jitter. No
//! horizontal flip (it mirrors chiral objects: the pose of a mirrored
//! image is not a rotation of the model).
//!
//! **Loss** (Eq. 7): `λ₁·CE + L_vf + λ₂·L_pv`, the cross-entropy over all
//! pixels, PVNet's masked smooth-L1 vector loss, and the distance-
//! regularised voting loss in its stable form
//! ([`posekit_nn::losses::voting_loss_dense`]); **NOTE:** Eq. (4) sums the
//! cross-entropy over the object mask only, which cannot learn the
//! background; posekit sums over all pixels (spec §2.3). λ₂ follows the
//! paper's schedule: from 1e-3, × 1.1 per epoch, up to 1e-2.
//!
//! **Inference** ([`estimate_poses`], a plain function on the network's
//! outputs): per class, the pixels whose arg-max is that class; fewer than
//! `min_mask_pixels` is "not found"; RANSAC voting per keypoint (PVNet's
//! defaults); EPnP (\[PAPER\], no refinement), or with `refine` a
//! Levenberg–Marquardt refinement weighted by each keypoint's vote
//! covariance (PVNet's uncertainty PnP, \[EXT\]).

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use image::{Luma, Rgb, RgbImage};
use imageproc::geometric_transformations::{Border, Interpolation, Projection, warp};
use nalgebra::{Matrix2, Point2, Point3};
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, BopResult, Frame};
use posekit_geometry::pnp::{LmConfig, epnp, refine_pose};
use posekit_geometry::points::{FpsStart, farthest_point_sampling};
use posekit_geometry::voting::{DirectionField, VotingConfig, vote_point};
use posekit_geometry::{Intrinsics, Pose};
use posekit_metrics::model::ObjectModel;
use posekit_metrics::pose_errors::{add_or_add_s_m, proj_2d_px};
use posekit_models::{KeypointVoting, KeypointVotingConfig};
use posekit_nn::losses::{
    CrossEntropy2dConfig, VectorFieldNorm, cross_entropy_2d, vector_field_loss, voting_loss_dense,
};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use super::densefusion::extend_imagenet_planes;
use super::rgbd_unet::{ClassWeighting, class_weights};
use crate::error::{Result, TrainError};
use crate::evaluate::load_object_model;
use crate::trainer::{LrSchedule, Stage, TrainConfig, TrainTask, host_values};

/// How keypoints are chosen on each model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointSettings {
    /// Keypoints per object. \[PAPER\] 8.
    pub num_keypoints: usize,
    /// Add the bounding-box centre as a last keypoint. \[VAGUE\]; the
    /// paper's `k × 2 × m` with 8 keypoints: off.
    pub include_centre: bool,
}

impl Default for KeypointSettings {
    fn default() -> Self {
        Self {
            num_keypoints: 8,
            include_centre: false,
        }
    }
}

impl KeypointSettings {
    /// The keypoints of a model (`points` in metres, object frame).
    pub fn keypoints(&self, points: &[Point3<f64>]) -> Result<Vec<Point3<f64>>> {
        let fps = if self.include_centre {
            self.num_keypoints - 1
        } else {
            self.num_keypoints
        };
        let geom = |e: posekit_geometry::GeometryError| TrainError::Config {
            field: "keypoints".into(),
            reason: format!("the model's points: {e}"),
        };
        let idx =
            farthest_point_sampling(points, fps, FpsStart::BoundingBoxCentre).map_err(geom)?;
        let mut out: Vec<Point3<f64>> = idx.into_iter().map(|i| points[i]).collect();
        if self.include_centre {
            let bb = posekit_geometry::points::Aabb::from_points(points).map_err(geom)?;
            out.push(bb.centre());
        }
        Ok(out)
    }

    /// Checks the value ranges.
    pub fn validate(&self) -> Result<()> {
        if self.num_keypoints < 4 {
            return Err(TrainError::Config {
                field: "keypoints.num_keypoints".into(),
                reason: format!("{} is too few for PnP (at least 4)", self.num_keypoints),
            });
        }
        Ok(())
    }
}

/// The input size frames are resampled to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointInputConfig {
    /// Width, a multiple of 32. \[PAPER\] 640.
    pub width: usize,
    /// Height, a multiple of 32. \[PAPER\] 480.
    pub height: usize,
}

impl Default for KeypointInputConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
        }
    }
}

impl KeypointInputConfig {
    /// Checks that the sizes suit the pyramid.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0
            || self.height == 0
            || !self.width.is_multiple_of(32)
            || !self.height.is_multiple_of(32)
        {
            return Err(TrainError::Config {
                field: "input".into(),
                reason: format!(
                    "{}×{} must be positive multiples of 32 (the pyramid's 1/32 level)",
                    self.width, self.height
                ),
            });
        }
        Ok(())
    }
}

/// One instance of a sample.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleInstance {
    /// Its class (1-based; 0 is the background).
    pub class: u8,
    /// Its object.
    pub obj_id: u32,
    /// Its keypoints at the input scale, pixels.
    pub keypoints: Vec<Point2<f64>>,
    /// Its pose (object → camera, metres).
    pub pose: Pose,
}

/// One frame at the input size.
#[derive(Debug, Clone)]
pub struct KeypointSample {
    /// Colour.
    pub rgb: RgbImage,
    /// Instance of every pixel (0 = none, `i + 1` = `instances[i]`).
    pub instance_map: Vec<u8>,
    /// The visible instances of the run's objects.
    pub instances: Vec<SampleInstance>,
    /// Intrinsics at the input scale.
    pub intrinsics: Intrinsics,
    /// Input width over the frame's own width.
    pub scale: f64,
    /// Scene and image ids.
    pub source: (u32, u32),
}

/// The frames of a split with their keypoint targets.
#[derive(Debug)]
pub struct KeypointDataset {
    /// Frames.
    pub samples: Vec<KeypointSample>,
    /// Object id of class `k` at `class_ids[k − 1]`.
    pub class_ids: Vec<u32>,
    /// Keypoints of each class's object (object frame, metres).
    pub keypoints: Vec<Vec<Point3<f64>>>,
    /// Evaluation model of each class's object (empty for a set made
    /// without a dataset).
    pub models: Vec<ObjectModel>,
}

/// Instances smaller than this many visible pixels at the input scale are
/// background in the targets and are not evaluated.
const MIN_INSTANCE_PIXELS: usize = 20;

impl KeypointDataset {
    /// Every frame of split `split` of BOP dataset `root`, for the objects
    /// `class_ids`.
    pub fn from_bop(
        root: &Path,
        split: &str,
        class_ids: &[u32],
        settings: &KeypointSettings,
        input: &KeypointInputConfig,
    ) -> Result<Self> {
        settings.validate()?;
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
            .collect::<Result<Vec<_>>>()?;
        let keypoints = models
            .iter()
            .map(|m| settings.keypoints(m.points_m()))
            .collect::<Result<Vec<_>>>()?;
        let mut out = Self {
            samples: Vec::new(),
            class_ids: class_ids.to_vec(),
            keypoints,
            models,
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
    pub fn push_frame(&mut self, frame: &Frame, input: &KeypointInputConfig) -> Result<()> {
        let keypoints = &self.keypoints;
        let r = super::resample_frame(
            frame,
            &self.class_ids,
            [input.width, input.height],
            MIN_INSTANCE_PIXELS,
            |class, inst, k| {
                let cam = inst.pose.transform_points(&keypoints[class]);
                (cam.iter().all(|p| p.z > 0.0)).then(|| {
                    let kps: Vec<Point2<f64>> =
                        cam.iter().map(|p| k.project_unchecked(p)).collect();
                    (inst.obj_id, kps, inst.pose)
                })
            },
        )?;
        self.samples.push(KeypointSample {
            instances: r
                .kept
                .into_iter()
                .map(|(class, _, (obj_id, keypoints, pose))| SampleInstance {
                    class,
                    obj_id,
                    keypoints,
                    pose,
                })
                .collect(),
            rgb: r.crop.rgb,
            instance_map: r.instance_map,
            intrinsics: r.crop.intrinsics,
            scale: input.width as f64 / frame.width() as f64,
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

    /// Keypoints per object.
    pub fn num_keypoints(&self) -> usize {
        self.keypoints.first().map_or(0, Vec::len)
    }
}

/// Label-consistent augmentation of training frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointAugment {
    /// Largest rotation about the image centre, degrees. \[EXT\] PVNet: 30.
    pub max_rotation_deg: f64,
    /// Scale range. \[EXT\] PVNet-like: 0.8–1.2.
    pub scale: (f64, f64),
    /// Largest shift, as a share of the image size. \[EXT\] 0.1.
    pub max_shift: f64,
    /// Colour jitter (`null` = off). \[EXT\]
    pub color: Option<PhotometricConfig>,
}

impl Default for KeypointAugment {
    fn default() -> Self {
        Self {
            max_rotation_deg: 30.0,
            scale: (0.8, 1.2),
            max_shift: 0.1,
            color: Some(PhotometricConfig::default()),
        }
    }
}

/// A batch on the device.
#[derive(Debug, Clone)]
pub struct KeypointBatch {
    /// ImageNet-normalised colour `[B, 3, H, W]`.
    pub rgb: Tensor<4>,
    /// Class labels `[B, H, W]`.
    pub labels: Tensor<3, Int>,
    /// For each pixel, the channels of its class in the vector output:
    /// `(class − 1)·2K + j`, `[B, 2K, H, W]` (0 on the background).
    pub channels: Tensor<4, Int>,
    /// Object pixels `[B, 1, H, W]` (0/1).
    pub mask: Tensor<4>,
    /// Unit directions to the pixel's instance keypoints `[B, 2K, H, W]`.
    pub directions: Tensor<4>,
    /// The pixel's instance keypoints `[B, 2K, H, W]`, pixels.
    pub keypoints: Tensor<4>,
}

/// The 3×3 matrix (row-major, source → output pixels) of a random
/// rotation about the image centre, scale and shift.
fn random_affine(aug: &KeypointAugment, w: usize, h: usize, rng: &mut StdRng) -> [f64; 9] {
    let a = aug.max_rotation_deg.to_radians() * rng.random_range(-1.0..=1.0);
    let (lo, hi) = aug.scale;
    let s = if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    };
    let tx = aug.max_shift * w as f64 * rng.random_range(-1.0..=1.0);
    let ty = aug.max_shift * h as f64 * rng.random_range(-1.0..=1.0);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    let (c, sn) = (s * a.cos(), s * a.sin());
    // p' = R·S·(p − c) + c + t
    [
        c,
        -sn,
        cx + tx - c * cx + sn * cy,
        sn,
        c,
        cy + ty - sn * cx - c * cy,
        0.0,
        0.0,
        1.0,
    ]
}

/// The batch of samples `indices`, augmented when `augment` is given.
pub fn make_batch(
    data: &KeypointDataset,
    indices: &[usize],
    augment: Option<&KeypointAugment>,
    rng: &mut StdRng,
    device: &Device,
) -> KeypointBatch {
    let first = &data.samples[indices[0]].rgb;
    let (w, h) = (first.width() as usize, first.height() as usize);
    let (b, k) = (indices.len(), data.num_keypoints());
    let plane = w * h;
    let mut rgb = Vec::with_capacity(b * 3 * plane);
    let mut labels = Vec::with_capacity(b * plane);
    let mut channels = vec![0i64; b * 2 * k * plane];
    let mut mask = vec![0f32; b * plane];
    let mut directions = vec![0f32; b * 2 * k * plane];
    let mut keypoints = vec![0f32; b * 2 * k * plane];
    for (n, &i) in indices.iter().enumerate() {
        let s = &data.samples[i];
        let mut img = s.rgb.clone();
        let mut map = s.instance_map.clone();
        let mut kps: Vec<Vec<Point2<f64>>> =
            s.instances.iter().map(|t| t.keypoints.clone()).collect();
        if let Some(a) = augment {
            if let Some(color) = &a.color {
                photometric(&mut img, color, rng);
            }
            let m = random_affine(a, w, h, rng);
            let proj = Projection::from_matrix(m.map(|v| v as f32));
            if let Some(proj) = proj {
                img = warp(
                    &img,
                    proj,
                    Interpolation::Bilinear,
                    Border::Constant(Rgb([0, 0, 0])),
                );
                let gray = image::GrayImage::from_raw(w as u32, h as u32, map)
                    .expect("the instance map has the image's size");
                map = warp(
                    &gray,
                    proj,
                    Interpolation::Nearest,
                    Border::Constant(Luma([0u8])),
                )
                .into_raw();
                for p in kps.iter_mut().flatten() {
                    *p = Point2::new(
                        m[0] * p.x + m[1] * p.y + m[2],
                        m[3] * p.x + m[4] * p.y + m[5],
                    );
                }
            }
        }
        extend_imagenet_planes(&mut rgb, &img);
        for q in 0..plane {
            let slot = usize::from(map[q]);
            let Some(inst) = slot.checked_sub(1).and_then(|t| s.instances.get(t)) else {
                labels.push(0i64);
                continue;
            };
            labels.push(i64::from(inst.class));
            mask[n * plane + q] = 1.0;
            let (px, py) = ((q % w) as f64, (q / w) as f64);
            let base = usize::from(inst.class - 1) * 2 * k;
            for (j, kp) in kps[slot - 1].iter().enumerate() {
                let (dx, dy) = (kp.x - px, kp.y - py);
                let norm = (dx * dx + dy * dy).sqrt();
                for (c, (d, v)) in [(dx, kp.x), (dy, kp.y)].into_iter().enumerate() {
                    let at = (n * 2 * k + 2 * j + c) * plane + q;
                    channels[at] = (base + 2 * j + c) as i64;
                    keypoints[at] = v as f32;
                    if norm > 1e-9 {
                        directions[at] = (d / norm) as f32;
                    }
                }
            }
        }
    }
    let t4 =
        |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [b, c, h, w]), device);
    KeypointBatch {
        rgb: t4(rgb, 3),
        labels: Tensor::from_data(TensorData::new(labels, [b, h, w]), device),
        channels: Tensor::from_data(TensorData::new(channels, [b, 2 * k, h, w]), device),
        mask: t4(mask, 1),
        directions: t4(directions, 2 * k),
        keypoints: t4(keypoints, 2 * k),
    }
}

/// The loss weights of Eq. (7) and their schedule.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointLossConfig {
    /// λ₁, the cross-entropy's weight. \[PAPER\] 1.
    pub lambda_seg: f64,
    /// λ₂ at the first epoch. \[PAPER\] 1e-3.
    pub lambda_pv_start: f64,
    /// λ₂'s factor per epoch. \[PAPER\] 1.1.
    pub lambda_pv_growth: f64,
    /// λ₂'s ceiling. \[PAPER\] 1e-2.
    pub lambda_pv_max: f64,
    /// Use the distance-regularised voting loss (`false`: PVNet's loss,
    /// the ablation).
    pub voting_loss: bool,
    /// How the vector loss compares vectors. \[VAGUE\]; spec: per
    /// component.
    pub vector_norm: VectorFieldNorm,
    /// Smooth-L1 β of both vector terms. \[EXT\] 1.
    pub beta: f64,
    /// How the vector and voting terms are reduced. \[VAGUE\]; spec §2.3:
    /// the paper's sums over keypoints, normalised by the mask pixels.
    pub reduction: VectorLossReduction,
    /// Class weights of the cross-entropy, computed once from the training
    /// frames. \[PAPER\] none (`uniform`); `cpu_tiny`: median frequency, as
    /// the segmentation U-Net's (on these frames 96 % of the pixels are
    /// background, and a short run with the plain cross-entropy labels
    /// every pixel background).
    pub class_weighting: ClassWeighting,
}

impl Default for KeypointLossConfig {
    fn default() -> Self {
        Self {
            lambda_seg: 1.0,
            lambda_pv_start: 1e-3,
            lambda_pv_growth: 1.1,
            lambda_pv_max: 1e-2,
            voting_loss: true,
            vector_norm: VectorFieldNorm::PerComponent,
            beta: 1.0,
            reduction: VectorLossReduction::SumOverKeypoints,
            class_weighting: ClassWeighting::Uniform,
        }
    }
}

/// The reduction of the vector-field and voting terms over keypoints.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VectorLossReduction {
    /// Eqs. (3) and (5) as written: summed over the keypoints (and, per
    /// component, over `x` and `y`), averaged over the mask pixels (spec
    /// §2.3's recommendation).
    SumOverKeypoints,
    /// clean-pvnet's: also averaged over the keypoints (and components), so
    /// the vector term is `2K` times smaller than
    /// [`VectorLossReduction::SumOverKeypoints`] (`K` times for the voting
    /// term and for [`VectorFieldNorm::L2`]).
    MeanOverKeypoints,
}

impl VectorLossReduction {
    /// The factors that turn the per-term means of
    /// `posekit_nn::losses::vector_field_loss` and `voting_loss_dense` into
    /// this reduction, for `k` keypoints: (vector term, voting term).
    pub fn factors(self, k: usize, norm: VectorFieldNorm) -> (f64, f64) {
        match self {
            VectorLossReduction::MeanOverKeypoints => (1.0, 1.0),
            VectorLossReduction::SumOverKeypoints => {
                let terms = match norm {
                    VectorFieldNorm::PerComponent => 2 * k,
                    VectorFieldNorm::L2 => k,
                };
                (terms as f64, k as f64)
            }
        }
    }
}

impl KeypointLossConfig {
    /// λ₂ after `epochs_done` epochs.
    pub fn lambda_pv(&self, epochs_done: usize) -> f64 {
        (self.lambda_pv_start * self.lambda_pv_growth.powi(epochs_done as i32))
            .min(self.lambda_pv_max)
    }
}

/// The terms of the loss of a batch.
#[derive(Debug, Clone)]
pub struct KeypointLoss {
    /// The weighted sum.
    pub total: Tensor<1>,
    /// Cross-entropy.
    pub seg: Tensor<1>,
    /// Vector-field loss (reduced as the config says).
    pub vector: Tensor<1>,
    /// Voting loss (reduced as the config says, before λ₂; zero when off).
    pub voting: Tensor<1>,
}

/// Eq. (7) on a batch, with λ₂ = `lambda_pv` and the cross-entropy's
/// class weights `weights` (empty: none).
pub fn keypoint_loss(
    model: &KeypointVoting,
    batch: KeypointBatch,
    config: &KeypointLossConfig,
    lambda_pv: f64,
    weights: &[f32],
) -> KeypointLoss {
    const CONSISTENT: &str = "keypoint batches are built consistent with the network";
    let out = model.forward(batch.rgb);
    let ce = CrossEntropy2dConfig::new()
        .with_class_weights((!weights.is_empty()).then(|| weights.to_vec()));
    let seg = cross_entropy_2d(out.seg, batch.labels, &ce).expect(CONSISTENT);
    let pred = out.vectors.gather(1, batch.channels);
    let (vector_factor, voting_factor) = config
        .reduction
        .factors(pred.dims()[1] / 2, config.vector_norm);
    let vector = vector_field_loss(
        pred.clone(),
        batch.directions,
        batch.mask.clone(),
        config.vector_norm,
        config.beta,
    )
    .expect(CONSISTENT)
    .mul_scalar(vector_factor);
    let voting = if config.voting_loss {
        voting_loss_dense(pred, batch.keypoints, batch.mask, 1e-6, config.beta)
            .expect(CONSISTENT)
            .mul_scalar(voting_factor)
    } else {
        vector.zeros_like()
    };
    let total = seg.clone().mul_scalar(config.lambda_seg)
        + vector.clone()
        + voting.clone().mul_scalar(lambda_pv);
    KeypointLoss {
        total,
        seg,
        vector,
        voting,
    }
}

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
}

impl Default for KeypointInference {
    fn default() -> Self {
        Self {
            min_mask_pixels: 30,
            hypotheses: 128,
            inlier_cos_threshold: 0.99,
            max_rounds: 20,
            refine: false,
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
            let mask: Vec<bool> = arg.iter().map(|&a| a == c + 1).collect();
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

/// Runs `model` on samples `indices` and moves its outputs to the host.
pub fn host_outputs(
    model: &KeypointVoting,
    data: &KeypointDataset,
    indices: &[usize],
    device: &Device,
) -> Result<Vec<HostOutput>> {
    let mut rng = StdRng::seed_from_u64(0);
    let batch = make_batch(data, indices, None, &mut rng, device);
    let out = model.forward(batch.rgb);
    let [b, c, h, w] = out.seg.dims();
    let v = out.vectors.dims()[1];
    let seg: Vec<f32> = host_values(out.seg.into_data(), "class logits")?;
    let vectors: Vec<f32> = host_values(out.vectors.into_data(), "direction vectors")?;
    Ok((0..b)
        .map(|n| HostOutput {
            size: [w, h],
            seg: seg[n * c * h * w..(n + 1) * c * h * w].to_vec(),
            vectors: vectors[n * v * h * w..(n + 1) * v * h * w].to_vec(),
        })
        .collect())
}

/// Accuracy of a set of estimates against the ground truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct KeypointReport {
    /// Instances scored.
    pub instances: usize,
    /// ADD(-S) below 10 % of the diameter, fraction.
    pub add_10: f64,
    /// 2D projection error below 5 px (at the frame's own resolution),
    /// fraction.
    pub proj_5px: f64,
    /// Instances with no pose.
    pub not_found: usize,
}

/// Runs `model` over every sample of `data` (batches of 4) and hands each
/// sample, its pose per class (from the object keypoints `keypoints`) and
/// its share of the batch's wall time to `each`.
pub fn estimate_split(
    model: &KeypointVoting,
    data: &KeypointDataset,
    keypoints: &[Vec<Point3<f64>>],
    config: &KeypointInference,
    device: &Device,
    mut each: impl FnMut(&KeypointSample, Vec<std::result::Result<KeypointPose, NotFound>>, f64),
) -> Result<()> {
    let mut rng = StdRng::seed_from_u64(7);
    let all: Vec<usize> = (0..data.samples.len()).collect();
    for chunk in all.chunks(4) {
        let t = std::time::Instant::now();
        let outs = host_outputs(model, data, chunk, device)?;
        for (out, &i) in outs.iter().zip(chunk) {
            let s = &data.samples[i];
            let poses = estimate_poses(out, keypoints, &s.intrinsics, config, &mut rng);
            each(s, poses, t.elapsed().as_secs_f64() / chunk.len() as f64);
        }
    }
    Ok(())
}

/// Estimates every sample of `data` with the object keypoints `keypoints`
/// and scores the instances against `data`'s models (one per object and
/// frame: the first of each; PVNet's single-instance setting).
pub fn evaluate(
    model: &KeypointVoting,
    data: &KeypointDataset,
    keypoints: &[Vec<Point3<f64>>],
    config: &KeypointInference,
    device: &Device,
) -> Result<KeypointReport> {
    let (mut n, mut add_ok, mut proj_ok, mut missed) = (0usize, 0usize, 0usize, 0usize);
    estimate_split(model, data, keypoints, config, device, |s, poses, _| {
        let mut seen = std::collections::BTreeSet::new();
        for inst in s.instances.iter().filter(|t| seen.insert(t.class)) {
            let class = usize::from(inst.class) - 1;
            let Some(model_m) = data.models.get(class) else {
                continue;
            };
            n += 1;
            match &poses[class] {
                Ok(est) => {
                    let d = add_or_add_s_m(&est.pose, &inst.pose, model_m);
                    add_ok += usize::from(d < 0.1 * model_m.diameter_m());
                    let px = proj_2d_px(&est.pose, &inst.pose, model_m, &s.intrinsics)
                        .unwrap_or(f64::INFINITY);
                    // Pixels of the input; the frame's are 1/scale.
                    proj_ok += usize::from(px / s.scale < 5.0);
                }
                Err(_) => missed += 1,
            }
        }
    })?;
    let frac = |k: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Ok(KeypointReport {
        instances: n,
        add_10: frac(add_ok),
        proj_5px: frac(proj_ok),
        not_found: missed,
    })
}

/// The network's config for `data`'s objects and keypoints.
pub fn model_config(base: &KeypointVotingConfig, data: &KeypointDataset) -> KeypointVotingConfig {
    let mut c = base.clone();
    c.num_objects = data.class_ids.len();
    c.num_keypoints = data.num_keypoints();
    c
}

/// The validation metric that selects the best checkpoint: ADD(-S) below
/// 10 % of the diameter, fraction.
pub const ADD_METRIC: &str = "add_10";

/// The training task of [`KeypointVoting`].
#[derive(Debug)]
pub struct KeypointVotingTask {
    /// Training frames.
    pub train: KeypointDataset,
    /// Validation frames.
    pub valid: KeypointDataset,
    /// Augmentation (`None`: off).
    pub augment: Option<KeypointAugment>,
    /// Loss weights.
    pub loss: KeypointLossConfig,
    /// Inference settings of the validation.
    pub inference: KeypointInference,
    /// Cross-entropy weight of each class (background first).
    pub class_weights: Vec<f32>,
}

impl TrainTask for KeypointVotingTask {
    type Model = KeypointVoting;
    type Batch = KeypointBatch;

    fn train_len(&self) -> usize {
        self.train.samples.len()
    }

    fn batch(
        &self,
        indices: &[usize],
        _stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self::Batch> {
        Ok(make_batch(
            &self.train,
            indices,
            self.augment.as_ref(),
            rng,
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, stage: &Stage) -> Tensor<1> {
        keypoint_loss(
            model,
            batch,
            &self.loss,
            self.loss.lambda_pv(stage.epochs_done),
            &self.class_weights,
        )
        .total
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        _stage: &Stage,
    ) -> Result<BTreeMap<String, f64>> {
        if self.valid.samples.is_empty() {
            return Ok(BTreeMap::new());
        }
        let r = evaluate(
            model,
            &self.valid,
            &self.valid.keypoints,
            &self.inference,
            device,
        )?;
        Ok(BTreeMap::from([
            (ADD_METRIC.to_string(), r.add_10),
            ("proj_5px".to_string(), r.proj_5px),
        ]))
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((ADD_METRIC, true))
    }
}

/// Everything a `posekit train keypoint-voting` run needs besides the data.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointVotingRun {
    /// The network; `num_objects` and `num_keypoints` are set from the data
    /// and `keypoints`.
    pub model: KeypointVotingConfig,
    /// Keypoint choice.
    pub keypoints: KeypointSettings,
    /// Input size.
    pub input: KeypointInputConfig,
    /// Augmentation (`null` = off).
    pub augment: Option<KeypointAugment>,
    /// Loss weights and schedule.
    pub loss: KeypointLossConfig,
    /// Voting and PnP.
    pub inference: KeypointInference,
    /// Training settings. \[PAPER\] Adam 1e-3, × 0.75 steps down to 1e-5,
    /// 100 epochs; \[MISSING\] the step: every 6 epochs, which reaches 1e-5
    /// at epoch 97; \[MISSING\] batch: 8.
    pub train: TrainConfig,
    /// Training split.
    pub train_split: String,
    /// Validation split (skipped when absent).
    pub valid_split: String,
    /// Objects (empty = every object of `models_info.json`).
    pub objects: Vec<u32>,
}

impl Default for KeypointVotingRun {
    fn default() -> Self {
        Self {
            model: KeypointVotingConfig::new(1),
            keypoints: KeypointSettings::default(),
            input: KeypointInputConfig::default(),
            augment: Some(KeypointAugment::default()),
            loss: KeypointLossConfig::default(),
            inference: KeypointInference::default(),
            train: TrainConfig {
                epochs: 100,
                batch_size: 8,
                learning_rate: 1e-3,
                lr_schedule: LrSchedule::Step {
                    every_epochs: 6,
                    gamma: 0.75,
                },
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
        }
    }
}

impl KeypointVotingRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_keypoint_voting`: frames at 160×128, ResNet-50 v2 to stage 1
    /// with a 64-wide pyramid and 64-filter transposed convolutions,
    /// median-frequency class weights, batch 8, 5 epochs, Adam 1e-3 × 0.75 per epoch (the paper's decay,
    /// compressed into the short run).
    pub fn cpu_tiny() -> Self {
        Self {
            model: KeypointVotingConfig::new(1)
                .with_pyramid_width(64)
                .with_decoder_width(64),
            input: KeypointInputConfig {
                width: 160,
                height: 128,
            },
            loss: KeypointLossConfig {
                class_weighting: ClassWeighting::MedianFrequency,
                ..KeypointLossConfig::default()
            },
            train: TrainConfig {
                epochs: 11,
                lr_schedule: LrSchedule::Step {
                    every_epochs: 1,
                    gamma: 0.75,
                },
                ..Self::default().train
            },
            ..Self::default()
        }
    }
}

/// What a run stores in `config.json` besides the training settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SavedTask {
    model: KeypointVotingConfig,
    keypoints: KeypointSettings,
    input: KeypointInputConfig,
    inference: KeypointInference,
    class_ids: Vec<u32>,
    /// The objects' keypoints (object frame, metres), so a run predicts
    /// without the dataset's models.
    object_keypoints: Vec<Vec<[f64; 3]>>,
}

/// What [`KeypointVotingRun::train`] returns.
#[derive(Debug)]
pub struct KeypointVotingRunResult {
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// History and best metric.
    pub state: crate::history::TrainState,
    /// Training frames.
    pub train_samples: usize,
    /// Validation frames.
    pub valid_samples: usize,
}

impl KeypointVotingRun {
    /// Trains on BOP dataset `data` into run directory `run`.
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<KeypointVotingRunResult> {
        let ds = BopDataset::open(data)?;
        let class_ids: Vec<u32> = if self.objects.is_empty() {
            ds.object_ids()
        } else {
            self.objects.clone()
        };
        let load = |split: &str| {
            KeypointDataset::from_bop(data, split, &class_ids, &self.keypoints, &self.input)
        };
        let train = load(&self.train_split)?;
        let has_valid = ds.scene_ids(&self.valid_split).is_ok_and(|s| !s.is_empty());
        let valid = if has_valid {
            load(&self.valid_split)?
        } else {
            KeypointDataset {
                samples: Vec::new(),
                class_ids: class_ids.clone(),
                keypoints: train.keypoints.clone(),
                models: Vec::new(),
            }
        };
        let model = model_config(&self.model, &train);
        model.check().map_err(|reason| TrainError::Config {
            field: "model".into(),
            reason,
        })?;
        let saved = SavedTask {
            model: model.clone(),
            keypoints: self.keypoints,
            input: self.input,
            inference: self.inference,
            class_ids: class_ids.clone(),
            object_keypoints: train
                .keypoints
                .iter()
                .map(|k| k.iter().map(|p| [p.x, p.y, p.z]).collect())
                .collect(),
        };
        let maps = train.label_maps();
        let refs: Vec<&[u8]> = maps.iter().map(Vec::as_slice).collect();
        let class_weights = class_weights(self.loss.class_weighting, &refs, train.num_classes());
        let task = KeypointVotingTask {
            train,
            valid,
            augment: self.augment.clone(),
            loss: self.loss,
            inference: self.inference,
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
        Ok(KeypointVotingRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
        })
    }
}

/// A trained keypoint-voting network with its run's settings.
#[derive(Debug)]
pub struct TrainedKeypointVoting {
    /// The network (best checkpoint, or the latest without validation).
    pub model: KeypointVoting,
    /// Object id of each class `k ≥ 1`.
    pub class_ids: Vec<u32>,
    /// Keypoints of each class's object (object frame, metres).
    pub keypoints: Vec<Vec<Point3<f64>>>,
    /// Keypoint choice of the run.
    pub settings: KeypointSettings,
    /// Input size of the run.
    pub input: KeypointInputConfig,
    /// Voting and PnP.
    pub inference: KeypointInference,
}

impl TrainedKeypointVoting {
    /// Loads the best checkpoint of `run` (falling back to the latest).
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask = dir.read_task("a keypoint-voting")?;
        task.model
            .check()
            .map_err(|reason| TrainError::Checkpoint {
                path: run.join("config.json"),
                reason,
            })?;
        if task.class_ids.len() != task.model.num_objects
            || task.object_keypoints.len() != task.class_ids.len()
            || task
                .object_keypoints
                .iter()
                .any(|k| k.len() != task.model.num_keypoints)
        {
            return Err(TrainError::Checkpoint {
                path: run.join("config.json"),
                reason: format!(
                    "{} objects and {} keypoint sets for a network of {} objects × {} keypoints",
                    task.class_ids.len(),
                    task.object_keypoints.len(),
                    task.model.num_objects,
                    task.model.num_keypoints
                ),
            });
        }
        let model = dir.load_best_model(task.model.init(device))?;
        Ok(Self {
            model,
            class_ids: task.class_ids,
            keypoints: task
                .object_keypoints
                .iter()
                .map(|k| k.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect())
                .collect(),
            settings: task.keypoints,
            input: task.input,
            inference: task.inference,
        })
    }

    /// The frames of a BOP split as this run makes them.
    pub fn samples(&self, data: &Path, split: &str) -> Result<KeypointDataset> {
        KeypointDataset::from_bop(data, split, &self.class_ids, &self.settings, &self.input)
    }

    /// ADD(-S) and 2D-projection accuracy on a BOP split (poses from the
    /// run's keypoints).
    pub fn evaluate_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<KeypointReport> {
        evaluate(
            &self.model,
            &self.samples(data, split)?,
            &self.keypoints,
            &self.inference,
            device,
        )
    }

    /// BOP result rows (one per found object and frame) for split `split`.
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<Vec<BopResult>> {
        let samples = self.samples(data, split)?;
        let mut rows = Vec::new();
        estimate_split(
            &self.model,
            &samples,
            &self.keypoints,
            &self.inference,
            device,
            |s, poses, time_s| {
                for (c, p) in poses.into_iter().enumerate() {
                    if let Ok(p) = p {
                        rows.push(BopResult {
                            scene_id: s.source.0,
                            im_id: s.source.1,
                            obj_id: self.class_ids[c],
                            score: p.score,
                            pose: p.pose,
                            time_s,
                        });
                    }
                }
            },
        )?;
        Ok(rows)
    }
}

#[cfg(test)]
mod tests;
