//! Training and running the UAV system's pose network
//! ([`posekit_models::DenseFusion`], seed 000 §3.5) on DenseFusion's
//! schedule (Wang et al., CVPR 2019; reference `tools/train.py` and
//! `datasets/ycb/dataset.py` at
//! <https://github.com/j96w/DenseFusion/blob/cb3de3f/tools/train.py>).
//!
//! Samples are annotated instances: the visible box, made square and
//! enlarged by `context`, resampled to `crop_size`; the visible mask pixels
//! with depth, back-projected with the crop's intrinsics, are the cloud.
//! Each batch draws `num_points` of them per sample (all of them repeated
//! cyclically when there are fewer, \[DF\]), `num_model_points` model
//! points, and in training a translation jitter added to both the cloud and
//! the target (\[DF\] `noise_trans`) and a colour jitter.
//!
//! The schedule is DenseFusion's: the estimator trains with the
//! confidence-weighted loss until the validation distance (ADD for
//! asymmetric objects, ADD-S for symmetric ones, metres) first drops under
//! `decay_margin_m`, when the learning rate and the confidence weight `w`
//! are multiplied by their rates; once it drops under `refine_margin_m` the
//! refiner phase starts: the estimator is frozen (run in evaluation mode,
//! without gradients) and the refiner trains on its iterations' summed
//! loss. These switches are a [`Stage`] derived from the epoch history, so
//! a resumed run switches at the same epochs. This fits posekit's trainer,
//! not burn-train's `Learner`, whose schedules cannot depend on validation
//! results (docs/training.md).
//!
//! The task, the run and the trained network are generic over the network
//! ([`DensePoseModel`], [`DensePoseArch`]): the seed-001 CBAM pose network
//! trains on the same schedule with its mask crops and adaptive point
//! counts ([`super::three_stream`]).
//!
//! **NOTE:** DenseFusion trains on full-resolution crops of varying size
//! with batch size 1 and gradient accumulation; here crops are resampled to
//! one size so batches hold several samples. In the refiner phase
//! DenseFusion makes a new optimizer over the refiner; here the one Adam
//! continues, and the estimator's weights stay unchanged because they get
//! no gradients.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use nalgebra::{Point2, Point3, Vector3};
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, BopResult, Frame};
use posekit_data::image_io::{DepthImage, Mask, RgbImage};
use posekit_data::targets::{choose_wrapped, crop_frame};
use posekit_geometry::{DepthScale, Intrinsics, Pose};
use posekit_models::densefusion::{
    ColorStreamConfig, DenseFusion, DenseFusionPoseNetConfig, DensePoseInput, DensePoseModel,
    PoseBatch, PoseRefineNetConfig, best_hypotheses,
};
use posekit_nn::blocks::DenseFusionFeatConfig;
use posekit_nn::losses::{
    DenseFusionLossConfig, inverse_transform_points, point_matching_distance, refiner_loss,
    transform_points,
};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::history::EpochRecord;
use crate::trainer::{Stage, TrainConfig, TrainTask, host_values};

/// ImageNet normalisation of the colour stream's input. \[DF\]
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviations. \[DF\]
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Appends `image` to `out` as three ImageNet-normalised planes (R, G, B;
/// `[3, H, W]` row-major), the colour input of every RGB network here.
pub fn extend_imagenet_planes(out: &mut Vec<f32>, image: &image::RgbImage) {
    for c in 0..3 {
        out.extend(
            image
                .pixels()
                .map(|p| (p.0[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]),
        );
    }
}

/// Spacing of the surface samples an object's model points are drawn
/// from, metres.
const MODEL_SAMPLE_SPACING_M: f64 = 0.002;
/// At most this many surface samples per object.
const MODEL_SAMPLES_MAX: usize = 20_000;

/// How instances become DenseFusion samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseCropConfig {
    /// Side of the resampled square crop, pixels. \[EXT\]: DenseFusion keeps
    /// the crop's own size (batch size 1).
    pub crop_size: usize,
    /// Crop side as a multiple of the visible box's longer side. \[EXT\]
    pub context: f64,
    /// Points drawn per sample. \[DF\] 1000 on YCB-Video (500 on LINEMOD).
    pub num_points: usize,
    /// Model points in the estimator's loss. \[DF\] 500.
    pub num_model_points: usize,
    /// Model points in the refiner phase. \[DF\] 2600.
    pub refine_model_points: usize,
    /// Fewest visible pixels with depth for a usable instance. \[DF\] 50.
    pub min_points: usize,
    /// Smallest visible fraction of a usable instance (BOP `visib_fract`).
    /// \[DF\] none (0).
    pub min_visib_fract: f64,
    /// Points by box size, the seed-001 paper's rule (its Table 1); `null`
    /// (the default, DenseFusion) draws `num_points` for every instance.
    #[serde(default)]
    pub adaptive_points: Option<AdaptivePoints>,
}

/// The seed-001 paper's adaptive point count (§4.2, Table 1): instances
/// with a small box get more points, "to fully represent the spatial
/// information of small-volume objects".
///
/// A box smaller than the threshold holds fewer mask pixels than the
/// small-box count, so those points are mostly repetitions (DenseFusion's
/// wrap padding); this is reproduced, not "fixed" (spec §1.3).
///
/// In a batch every sample has the batch's largest count: a sample's own
/// draw is repeated cyclically up to it. With counts that divide each other
/// (the paper's 1000 and 2000; checked) every point appears equally often,
/// so the per-point hypotheses, the global mean feature, the attention
/// pools and the loss's mean over the points are exactly those of the
/// sample's own count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdaptivePoints {
    /// Area of the box (the visible mask's tight box in the frame, pixels)
    /// from which the large-box count applies. \[PAPER\] 2000 (Table 1:
    /// "≥ 2000"; the text says "greater than"; \[P?\] which box: the
    /// tight one here).
    pub area_threshold_px: usize,
    /// Points for boxes of at least that area. \[PAPER\] 1000.
    pub large_box_points: usize,
    /// Points for smaller boxes. \[PAPER\] 2000.
    pub small_box_points: usize,
}

impl Default for AdaptivePoints {
    fn default() -> Self {
        Self {
            area_threshold_px: 2000,
            large_box_points: 1000,
            small_box_points: 2000,
        }
    }
}

impl AdaptivePoints {
    /// The count for a box of `area_px` pixels.
    pub fn points_for(&self, area_px: usize) -> usize {
        if area_px >= self.area_threshold_px {
            self.large_box_points
        } else {
            self.small_box_points
        }
    }
}

impl Default for PoseCropConfig {
    fn default() -> Self {
        Self {
            crop_size: 80,
            context: 1.2,
            num_points: 1000,
            num_model_points: 500,
            refine_model_points: 2600,
            min_points: 50,
            min_visib_fract: 0.0,
            adaptive_points: None,
        }
    }
}

impl PoseCropConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(TrainError::Config {
                field: format!("crop.{field}"),
                reason,
            })
        };
        if self.crop_size < 8 {
            return bad("crop_size", format!("{} is below 8", self.crop_size));
        }
        if !(self.context.is_finite() && self.context >= 1.0) {
            return bad("context", format!("{} must be ≥ 1", self.context));
        }
        for (name, v) in [
            ("num_points", self.num_points),
            ("num_model_points", self.num_model_points),
            ("refine_model_points", self.refine_model_points),
            ("min_points", self.min_points),
        ] {
            if v == 0 {
                return bad(name, "must be at least 1".into());
            }
        }
        if let Some(a) = &self.adaptive_points {
            let (lo, hi) = (
                a.large_box_points.min(a.small_box_points),
                a.large_box_points.max(a.small_box_points),
            );
            if lo == 0 || !hi.is_multiple_of(lo) {
                return bad(
                    "adaptive_points",
                    format!(
                        "point counts {} and {} must be positive and one a multiple of the \
                         other (so that batching repeats every point equally often)",
                        a.large_box_points, a.small_box_points
                    ),
                );
            }
        }
        if !(0.0..=1.0).contains(&self.min_visib_fract) {
            return bad(
                "min_visib_fract",
                format!("{} is outside [0, 1]", self.min_visib_fract),
            );
        }
        Ok(())
    }
}

/// Training-time augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PoseAugment {
    /// Largest translation jitter per axis, metres, added to the cloud and
    /// the target alike. \[DF\] 0.03.
    pub noise_trans_m: f64,
    /// Colour jitter (`null` = off). \[DF\] torchvision
    /// `ColorJitter(0.2, 0.2, 0.2, 0.05)`: brightness, contrast, saturation
    /// 0.2, hue 0.05, no noise or blur.
    pub color: Option<PhotometricConfig>,
}

impl Default for PoseAugment {
    fn default() -> Self {
        Self {
            noise_trans_m: 0.03,
            color: Some(PhotometricConfig {
                brightness: 0.2,
                contrast: 0.2,
                saturation: 0.2,
                hue: 0.05,
                noise_std: 0.0,
                blur_probability: 0.0,
                max_blur_sigma: 0.0,
            }),
        }
    }
}

/// DenseFusion's margin-driven schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DenseFusionSchedule {
    /// Confidence weight `w` of the estimator's loss. \[DF\] 0.015.
    pub w: f64,
    /// Factor on `w` at the decay. \[DF\] 0.3.
    pub w_rate: f64,
    /// Factor on the learning rate at the decay. \[DF\] 0.3.
    pub lr_rate: f64,
    /// The decay fires once the validation distance drops under this,
    /// metres. \[DF\] 0.016.
    pub decay_margin_m: f64,
    /// The refiner phase starts once it drops under this, metres. \[DF\]
    /// 0.013.
    pub refine_margin_m: f64,
    /// Also decay after this many epochs whatever the distance (`null` =
    /// margins only, \[DF\]). \[EXT\] for short CPU runs.
    pub decay_after_epochs: Option<usize>,
    /// Also start the refiner after this many epochs (`null` = margin
    /// only, \[DF\]). \[EXT\] for short CPU runs.
    pub refine_after_epochs: Option<usize>,
    /// Refinement iterations, in training and at inference. \[DF\] 2.
    pub refine_iterations: usize,
}

impl Default for DenseFusionSchedule {
    fn default() -> Self {
        Self {
            w: 0.015,
            w_rate: 0.3,
            lr_rate: 0.3,
            decay_margin_m: 0.016,
            refine_margin_m: 0.013,
            decay_after_epochs: None,
            refine_after_epochs: None,
            refine_iterations: 2,
        }
    }
}

/// Stage phase of the refiner.
pub const REFINER_PHASE: usize = 1;

/// The validation metric that drives the schedule and selects the best
/// checkpoint: mean ADD(-S), metres (after refinement in the refiner phase).
pub const DISTANCE_METRIC: &str = "distance_m";

impl DenseFusionSchedule {
    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(TrainError::Config {
                field: format!("schedule.{field}"),
                reason,
            })
        };
        for (name, v) in [
            ("w", self.w),
            ("w_rate", self.w_rate),
            ("lr_rate", self.lr_rate),
            ("decay_margin_m", self.decay_margin_m),
            ("refine_margin_m", self.refine_margin_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, format!("{v} must be finite and ≥ 0"));
            }
        }
        if self.w == 0.0 {
            return bad(
                "w",
                "must be positive (the confidences would grow unbounded)".into(),
            );
        }
        if self.refine_iterations == 0 {
            return bad(
                "refine_iterations",
                "must be at least 1 (the refiner phase would have no loss)".into(),
            );
        }
        Ok(())
    }

    /// The stage after `epochs`: decayed once the best validation distance
    /// is under the decay margin (or after `decay_after_epochs`), refiner
    /// phase once it is under the refine margin (or after
    /// `refine_after_epochs`).
    pub fn stage(&self, epochs: &[EpochRecord]) -> Stage {
        let best = epochs
            .iter()
            .filter_map(|e| e.valid.get(DISTANCE_METRIC).copied())
            .fold(f64::INFINITY, f64::min);
        let done = epochs.len();
        let reached = |after: Option<usize>| after.is_some_and(|a| done >= a);
        let decays = usize::from(best < self.decay_margin_m || reached(self.decay_after_epochs));
        let refine = best < self.refine_margin_m || reached(self.refine_after_epochs);
        Stage {
            phase: if refine { REFINER_PHASE } else { 0 },
            decays,
            lr_factor: self.lr_rate.powi(decays as i32),
            ..Stage::default()
        }
    }

    /// The confidence weight in `stage`.
    pub fn w_at(&self, stage: &Stage) -> f64 {
        self.w * self.w_rate.powi(stage.decays as i32)
    }
}

/// An object's model points and symmetry.
#[derive(Debug, Clone)]
pub struct ObjectModel {
    /// Object id.
    pub obj_id: u32,
    /// Whether ADD-S scores it (the dataset's `models_info`).
    pub symmetric: bool,
    /// Model diameter, metres.
    pub diameter_m: f64,
    /// Surface samples (vertices plus area-uniform points), metres, object
    /// frame.
    pub points: Vec<[f32; 3]>,
}

/// One usable instance.
#[derive(Debug, Clone)]
pub struct PoseSample {
    /// The crop.
    pub rgb: RgbImage,
    /// Crop pixel indices (`y·S + x`) of the visible mask with depth.
    pub pixels: Vec<u32>,
    /// Their camera-frame points, metres.
    pub cloud: Vec<[f32; 3]>,
    /// Visible pixels with depth in the frame itself (before resampling;
    /// what `min_points` counts, as DenseFusion does).
    pub frame_points: usize,
    /// The object's mask in the crop (`S × S`, row-major): the seed-001
    /// network's mask input.
    pub mask: Vec<bool>,
    /// Area of the visible mask's tight box in the frame, pixels.
    pub box_area_px: usize,
    /// Class index.
    pub class: usize,
    /// Ground-truth pose, object → camera, metres.
    pub pose: Pose,
    /// Scene, image and the instance's index in the frame's annotations.
    pub source: (u32, u32, usize),
}

/// The samples of one split, with the objects' models.
#[derive(Debug, Clone, Default)]
pub struct PoseDataset {
    /// Samples.
    pub samples: Vec<PoseSample>,
    /// Model of each class.
    pub objects: Vec<ObjectModel>,
    /// Crop side.
    pub crop_size: usize,
}

impl ObjectModel {
    /// Loads object `obj_id` of a BOP dataset (mm → m).
    pub fn load(ds: &BopDataset, obj_id: u32) -> Result<Self> {
        let info = crate::evaluate::model_info(ds, obj_id)?;
        let mut mesh = ds.load_model(obj_id)?;
        mesh.positions.iter_mut().for_each(|p| *p *= 1e-3);
        // Seeded: the same samples on every run.
        let mut rng = StdRng::seed_from_u64(u64::from(obj_id));
        let points: Vec<[f32; 3]> = mesh
            .surface_points(MODEL_SAMPLE_SPACING_M, MODEL_SAMPLES_MAX, &mut rng)
            .iter()
            .map(|p| [p.x as f32, p.y as f32, p.z as f32])
            .collect();
        if points.is_empty() || points.iter().flatten().any(|v| !v.is_finite()) {
            return Err(TrainError::Config {
                field: "objects".into(),
                reason: format!(
                    "{}: the model has no points or non-finite ones",
                    ds.model_path(obj_id).display()
                ),
            });
        }
        Ok(Self {
            obj_id,
            symmetric: info.is_symmetric(),
            diameter_m: info.diameter * 1e-3,
            points,
        })
    }
}

/// The sample of instance `index` of `frame`, or `None` when it is too
/// occluded or has fewer than `min_points` visible pixels with depth.
pub fn pose_sample(
    frame: &Frame,
    index: usize,
    class: usize,
    config: &PoseCropConfig,
) -> Result<Option<PoseSample>> {
    if let Some(info) = &frame.instances[index].info
        && info.visib_fract < config.min_visib_fract
    {
        return Ok(None);
    }
    Ok(crop_sample(frame, index, class, config)?
        .filter(|s| s.frame_points >= config.min_points && !s.pixels.is_empty()))
}

/// The crop of instance `index` of `frame` with every visible pixel that
/// has depth (however few); `None` when the instance has no mask or an
/// empty one.
pub fn crop_sample(
    frame: &Frame,
    index: usize,
    class: usize,
    config: &PoseCropConfig,
) -> Result<Option<PoseSample>> {
    let inst = &frame.instances[index];
    let Some(mask) = inst.mask_visib.as_ref().or(inst.mask.as_ref()) else {
        return Ok(None);
    };
    let Some([x, y, w, h]) = mask.bbox_xywh() else {
        return Ok(None);
    };
    let frame_points = mask
        .data
        .iter()
        .zip(&frame.depth.data)
        .filter(|&(&inside, &d)| inside && d > 0)
        .count();
    let side = (w.max(h) as f64 * config.context).max(1.0);
    let (cx, cy) = (x as f64 + w as f64 / 2.0, y as f64 + h as f64 / 2.0);
    let s = config.crop_size;
    let crop = crop_frame(frame, [cx - side / 2.0, cy - side / 2.0, side, side], s, s)?;
    let m = &crop.masks[index];
    let scale = frame.depth_scale.metres_per_unit;
    let mut pixels = Vec::new();
    let mut cloud = Vec::new();
    for (i, (&inside, &d)) in m.data.iter().zip(&crop.depth.data).enumerate() {
        if !inside || d == 0 {
            continue;
        }
        let p = crop.intrinsics.back_project(
            &Point2::new((i % s) as f64, (i / s) as f64),
            d as f64 * scale,
        );
        pixels.push(i as u32);
        cloud.push([p.x as f32, p.y as f32, p.z as f32]);
    }
    Ok(Some(PoseSample {
        rgb: crop.rgb,
        pixels,
        cloud,
        frame_points,
        mask: m.data.clone(),
        box_area_px: usize::try_from(w * h).unwrap_or(0),
        class,
        pose: inst.pose,
        source: (frame.scene_id, frame.im_id, index),
    }))
}

impl PoseDataset {
    /// The usable instances of a BOP split whose objects are in
    /// `class_ids` (class `i` = object `class_ids[i]`).
    pub fn from_bop(
        root: &Path,
        split: &str,
        class_ids: &[u32],
        config: &PoseCropConfig,
    ) -> Result<Self> {
        config.validate()?;
        let ds = BopDataset::open(root)?;
        let objects = class_ids
            .iter()
            .map(|&id| ObjectModel::load(&ds, id))
            .collect::<Result<Vec<_>>>()?;
        let class_of: BTreeMap<u32, usize> =
            class_ids.iter().enumerate().map(|(i, &o)| (o, i)).collect();
        let mut samples = Vec::new();
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                let frame = scene.load_frame(im)?;
                for (i, inst) in frame.instances.iter().enumerate() {
                    if let Some(&class) = class_of.get(&inst.obj_id)
                        && let Some(sample) = pose_sample(&frame, i, class, config)?
                    {
                        samples.push(sample);
                    }
                }
            }
        }
        if samples.is_empty() {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: format!(
                    "no instance of the objects has {} visible pixels with depth",
                    config.min_points
                ),
            });
        }
        Ok(Self {
            samples,
            objects,
            crop_size: config.crop_size,
        })
    }
}

/// A batch on one device.
#[derive(Debug, Clone)]
pub struct DenseFusionBatch {
    /// ImageNet-normalised crops, `[B, 3, S, S]`.
    pub image: Tensor<4>,
    /// The objects' masks in the crops (1 inside), `[B, 1, S, S]`, for
    /// networks that read them.
    pub mask: Option<Tensor<4>>,
    /// Chosen points, camera frame, metres, `[B, N, 3]`.
    pub points: Tensor<3>,
    /// Their crop pixel indices, `[B, N]`.
    pub choose: Tensor<2, Int>,
    /// Class indices, `[B]`.
    pub obj: Tensor<1, Int>,
    /// Model points, object frame, `[B, M, 3]`.
    pub model_points: Tensor<3>,
    /// Model points under the true pose, `[B, M, 3]`.
    pub target: Tensor<3>,
    /// ADD-S (true) or ADD per sample.
    pub symmetric: Vec<bool>,
}

impl DenseFusionBatch {
    /// The estimator's inputs.
    pub fn input(&self) -> DensePoseInput {
        DensePoseInput {
            image: self.image.clone(),
            mask: self.mask.clone(),
            points: self.points.clone(),
            choose: self.choose.clone(),
            obj: self.obj.clone(),
        }
    }
}

/// How a batch is drawn.
#[derive(Debug, Clone, Copy)]
pub struct BatchSpec<'a> {
    /// Points per sample (without `adaptive`).
    pub num_points: usize,
    /// Points by box size (the seed-001 rule, [`AdaptivePoints`]).
    pub adaptive: Option<AdaptivePoints>,
    /// Build the mask tensor.
    pub with_mask: bool,
    /// Model points per sample.
    pub num_model_points: usize,
    /// Augmentation (`None` in validation and inference).
    pub augment: Option<&'a PoseAugment>,
}

/// Stacks samples `indices` of `data` into a batch. With
/// `num_model_points` 0 (inference) the model and target tensors are empty
/// and `data.objects` is not used.
pub fn make_batch(
    data: &PoseDataset,
    indices: &[usize],
    spec: BatchSpec<'_>,
    rng: &mut StdRng,
    device: &Device,
) -> DenseFusionBatch {
    let s = data.crop_size;
    let points_of = |i: usize| match &spec.adaptive {
        Some(a) => a.points_for(data.samples[i].box_area_px),
        None => spec.num_points,
    };
    let n = indices.iter().map(|&i| points_of(i)).max().unwrap_or(0);
    let (b, m) = (indices.len(), spec.num_model_points);
    let mut mask = Vec::with_capacity(if spec.with_mask { b * s * s } else { 0 });
    let mut image = Vec::with_capacity(b * 3 * s * s);
    let mut points = Vec::with_capacity(b * n * 3);
    let mut choose = Vec::with_capacity(b * n);
    let mut obj = Vec::with_capacity(b);
    let mut model_points = Vec::with_capacity(b * m * 3);
    let mut target = Vec::with_capacity(b * m * 3);
    let mut symmetric = Vec::with_capacity(b);
    for &i in indices {
        let sample = &data.samples[i];
        let mut rgb = sample.rgb.clone();
        let mut shift = Vector3::zeros();
        if let Some(aug) = spec.augment {
            if let Some(color) = &aug.color {
                photometric(&mut rgb, color, rng);
            }
            let t = aug.noise_trans_m;
            if t > 0.0 {
                shift = Vector3::from_fn(|_, _| rng.random_range(-t..=t));
            }
        }
        extend_imagenet_planes(&mut image, &rgb);
        if spec.with_mask {
            mask.extend(sample.mask.iter().map(|&v| f32::from(u8::from(v))));
        }
        // The sample's own draw, repeated cyclically to the batch's count.
        let own = choose_wrapped(sample.pixels.len(), points_of(i), rng);
        for k in (0..n).map(|j| own[j % own.len()]) {
            let [x, y, z] = sample.cloud[k];
            points.extend([x + shift.x as f32, y + shift.y as f32, z + shift.z as f32]);
            choose.push(i64::from(sample.pixels[k]));
        }
        // Inference batches have no model points (and may have no models).
        let model = data.objects.get(sample.class).filter(|_| m > 0);
        if let Some(o) = model {
            for k in choose_wrapped(o.points.len(), m, rng) {
                let [x, y, z] = o.points[k];
                model_points.extend([x, y, z]);
                let p = sample
                    .pose
                    .transform_point(&Point3::new(x as f64, y as f64, z as f64))
                    + shift;
                target.extend([p.x as f32, p.y as f32, p.z as f32]);
            }
        }
        obj.push(sample.class as i64);
        symmetric.push(model.is_some_and(|o| o.symmetric));
    }
    let t3 = |v: Vec<f32>, c: usize| Tensor::<3>::from_data(TensorData::new(v, [b, c, 3]), device);
    DenseFusionBatch {
        image: Tensor::from_data(TensorData::new(image, [b, 3, s, s]), device),
        mask: spec
            .with_mask
            .then(|| Tensor::from_data(TensorData::new(mask, [b, 1, s, s]), device)),
        points: t3(points, n),
        choose: Tensor::from_data(TensorData::new(choose, [b, n]), device),
        obj: Tensor::from_data(TensorData::new(obj, [b]), device),
        model_points: t3(model_points, m),
        target: t3(target, m),
        symmetric,
    }
}

/// The estimator's and (in the refiner phase) the refiner's loss of a
/// batch.
///
/// # Panics
/// On inconsistent batch shapes (a bug: [`make_batch`] builds them).
pub fn densefusion_loss<M: DensePoseModel>(
    model: &M,
    batch: DenseFusionBatch,
    schedule: &DenseFusionSchedule,
    stage: &Stage,
) -> Tensor<1> {
    const SHAPES: &str = "DenseFusion batches are built consistent";
    if stage.phase < REFINER_PHASE {
        let out = model.hypotheses(batch.input());
        let pred_t = batch.points + out.translation_offset;
        return DenseFusionLossConfig::new()
            .with_w(schedule.w_at(stage))
            .init()
            .forward(
                out.rotation_quat,
                pred_t,
                out.confidence,
                batch.model_points,
                batch.target,
                &batch.symmetric,
            )
            .expect(SHAPES)
            .loss;
    }
    // Refiner phase: the estimator runs frozen (evaluation mode, no graph).
    let out = model.valid().hypotheses(batch.input().inner());
    let best = best_hypotheses(&out, batch.points.clone().inner());
    let embedding = Tensor::from_inner(out.color_embedding);
    let (r, t) = (
        Tensor::from_inner(best.rotation),
        Tensor::from_inner(best.translation),
    );
    let mut points = inverse_transform_points(r.clone(), t.clone(), batch.points);
    let mut target = inverse_transform_points(r, t, batch.target);
    let mut total: Option<Tensor<1>> = None;
    for _ in 0..schedule.refine_iterations {
        let delta = model
            .refiner()
            .forward(points.clone(), embedding.clone(), batch.obj.clone());
        let step = refiner_loss(
            delta.rotation_quat,
            delta.translation,
            batch.model_points.clone(),
            target.clone(),
            &batch.symmetric,
        )
        .expect(SHAPES);
        // Each iteration's input is detached, so the sum's gradient is the
        // sum of DenseFusion's per-iteration backward passes.
        points = inverse_transform_points(step.rotation.clone(), step.translation.clone(), points);
        target = inverse_transform_points(step.rotation, step.translation, target);
        total = Some(match total {
            None => step.loss,
            Some(sum) => sum + step.loss,
        });
    }
    total.unwrap_or_else(|| Tensor::zeros([1], &embedding.device()))
}

/// Estimates of every sample, by the estimator alone ("per" in the paper)
/// and after refinement ("iter").
#[derive(Debug, Clone, Default)]
pub struct PoseEstimates {
    /// The most confident hypothesis of each sample.
    pub estimator: Vec<Pose>,
    /// Its confidence.
    pub confidence: Vec<f64>,
    /// ADD(-S) of `estimator` on the sample's model points, metres.
    pub estimator_distance_m: Vec<f64>,
    /// After `refine_iterations` (empty when not refined).
    pub refined: Vec<Pose>,
    /// ADD(-S) of `refined`, metres.
    pub refined_distance_m: Vec<f64>,
}

/// Samples per validation / inference batch.
const EVAL_BATCH: usize = 16;

/// Host copies of a batch of poses.
fn host_poses(pose: PoseBatch) -> Result<Vec<Pose>> {
    let r: Vec<f32> = host_values(pose.rotation.into_data(), "rotations")?;
    let t: Vec<f32> = host_values(pose.translation.into_data(), "translations")?;
    Ok(r.chunks(9)
        .zip(t.chunks(3))
        .map(|(r, t)| {
            let m = nalgebra::Matrix3::from_fn(|a, b| f64::from(r[a * 3 + b]));
            Pose::new(
                nalgebra::Rotation3::from_matrix(&m),
                Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2])),
            )
        })
        .collect())
}

/// Runs `model` over `data` (no augmentation, points drawn with a fixed
/// seed) and scores every sample with ADD(-S) on its model points;
/// `refine_iterations` of 0 skips the refiner.
pub fn evaluate_poses<M: DensePoseModel>(
    model: &M,
    data: &PoseDataset,
    crop: &PoseCropConfig,
    refine_iterations: usize,
    device: &Device,
) -> Result<PoseEstimates> {
    let mut out = PoseEstimates::default();
    let all: Vec<usize> = (0..data.samples.len()).collect();
    let spec = BatchSpec {
        num_points: crop.num_points,
        adaptive: crop.adaptive_points,
        with_mask: model.uses_mask(),
        num_model_points: crop.num_model_points,
        augment: None,
    };
    for (k, chunk) in all.chunks(EVAL_BATCH).enumerate() {
        let mut rng = StdRng::seed_from_u64(k as u64);
        let batch = make_batch(data, chunk, spec, &mut rng, device);
        let run = run_batch(model, &batch, refine_iterations);
        let distance = |pose: &PoseBatch| -> Result<Vec<f64>> {
            let d = point_matching_distance(
                transform_points(
                    pose.rotation.clone(),
                    pose.translation.clone(),
                    batch.model_points.clone(),
                ),
                batch.target.clone(),
                &batch.symmetric,
            )
            .map_err(|e| TrainError::Tensor {
                what: "pose distances",
                reason: e.to_string(),
            })?;
            Ok(host_values::<f32>(d.into_data(), "pose distances")?
                .into_iter()
                .map(f64::from)
                .collect())
        };
        let confidence: Vec<f32> = host_values(run.confidence.into_data(), "confidences")?;
        out.confidence.extend(confidence.into_iter().map(f64::from));
        out.estimator_distance_m.extend(distance(&run.estimator)?);
        out.estimator.extend(host_poses(run.estimator)?);
        if let Some(refined) = run.refined {
            out.refined_distance_m.extend(distance(&refined)?);
            out.refined.extend(host_poses(refined)?);
        }
    }
    Ok(out)
}

/// The estimator's and (with iterations) the refiner's poses of a batch.
struct BatchRun {
    estimator: PoseBatch,
    confidence: Tensor<1>,
    refined: Option<PoseBatch>,
}

fn run_batch<M: DensePoseModel>(
    model: &M,
    batch: &DenseFusionBatch,
    refine_iterations: usize,
) -> BatchRun {
    let est = model.hypotheses(batch.input());
    let best = best_hypotheses(&est, batch.points.clone());
    let estimator = PoseBatch {
        rotation: best.rotation,
        translation: best.translation,
    };
    let refined = (refine_iterations > 0).then(|| {
        model.refiner().refine(
            batch.points.clone(),
            est.color_embedding,
            batch.obj.clone(),
            estimator.clone(),
            refine_iterations,
        )
    });
    BatchRun {
        estimator,
        confidence: best.confidence,
        refined,
    }
}

/// BOP result rows of `poses` (one per sample of `data`, in order),
/// scored by `confidence`.
pub fn bop_results(
    data: &PoseDataset,
    class_ids: &[u32],
    poses: &[Pose],
    confidence: &[f64],
) -> Vec<BopResult> {
    data.samples
        .iter()
        .zip(poses.iter().zip(confidence))
        .map(|(s, (pose, &score))| BopResult {
            scene_id: s.source.0,
            im_id: s.source.1,
            obj_id: class_ids[s.class],
            score,
            pose: *pose,
            time_s: -1.0,
        })
        .collect()
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

/// The [`TrainTask`] of a network on DenseFusion's schedule: DenseFusion
/// itself (seed 000) or the seed-001 CBAM pose network.
#[derive(Debug, Clone)]
pub struct DensePoseTask<M> {
    /// Training samples.
    pub train: PoseDataset,
    /// Validation samples (may be empty: then the schedule runs on the
    /// `*_after_epochs` settings alone).
    pub valid: PoseDataset,
    /// Cropping and point counts.
    pub crop: PoseCropConfig,
    /// Augmentation (`None` = off).
    pub augment: Option<PoseAugment>,
    /// The schedule.
    pub schedule: DenseFusionSchedule,
    /// Whether the network reads the mask crops.
    pub with_mask: bool,
    /// The network type.
    pub model: std::marker::PhantomData<fn() -> M>,
}

/// DenseFusion's [`TrainTask`].
pub type DenseFusionTask = DensePoseTask<DenseFusion>;

impl<M: DensePoseModel> TrainTask for DensePoseTask<M> {
    type Model = M;
    type Batch = DenseFusionBatch;

    fn train_len(&self) -> usize {
        self.train.samples.len()
    }

    fn batch(
        &self,
        indices: &[usize],
        stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self::Batch> {
        // The refiner phase scores with more model points. [DF]
        let num_model_points = if stage.phase >= REFINER_PHASE {
            self.crop.refine_model_points
        } else {
            self.crop.num_model_points
        };
        Ok(make_batch(
            &self.train,
            indices,
            BatchSpec {
                num_points: self.crop.num_points,
                adaptive: self.crop.adaptive_points,
                with_mask: self.with_mask,
                num_model_points,
                augment: self.augment.as_ref(),
            },
            rng,
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, stage: &Stage) -> Tensor<1> {
        densefusion_loss(model, batch, &self.schedule, stage)
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        stage: &Stage,
    ) -> Result<BTreeMap<String, f64>> {
        if self.valid.samples.is_empty() {
            return Ok(BTreeMap::new());
        }
        let iterations = if stage.phase >= REFINER_PHASE {
            self.schedule.refine_iterations
        } else {
            0
        };
        let d = evaluate_poses(model, &self.valid, &self.crop, iterations, device)?;
        let mut out = BTreeMap::new();
        let estimator = mean(&d.estimator_distance_m);
        out.insert("estimator_distance_m".to_string(), estimator);
        if d.refined.is_empty() {
            out.insert(DISTANCE_METRIC.to_string(), estimator);
        } else {
            let refined = mean(&d.refined_distance_m);
            out.insert("refined_distance_m".to_string(), refined);
            out.insert(DISTANCE_METRIC.to_string(), refined);
        }
        Ok(out)
    }

    fn stage(&self, epochs: &[EpochRecord]) -> Stage {
        self.schedule.stage(epochs)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((DISTANCE_METRIC, false))
    }
}

/// The architecture fields of the estimator's and the refiner's configs
/// that a run sets (the object count comes from the dataset).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DenseFusionArch {
    /// The colour stream (variant, widths, dropout).
    pub color: ColorStreamConfig,
    /// The estimator's per-point fusion.
    pub fusion: DenseFusionFeatConfig,
    /// Hidden widths of the estimator's heads. \[DF\] 640, 256, 128.
    pub head_widths: [usize; 3],
    /// The refiner's features.
    pub refiner_feat: DenseFusionFeatConfig,
    /// Hidden widths of the refiner's heads. \[DF\] 512, 128.
    pub refiner_head_widths: [usize; 2],
    /// The estimator's geometry input: `None` (DenseFusion) the points in
    /// camera-frame metres, `Some(s)` centred on their mean and divided by
    /// `s` metres (`DenseFusionPoseNetConfig::centred_point_scale_m`).
    /// \[DF\] none; \[EXT\]
    pub centred_point_scale_m: Option<f64>,
    /// The refiner's point and translation unit, metres
    /// (`PoseRefineNetConfig::point_scale_m`; `None`: metres, DenseFusion).
    /// \[DF\] none; \[EXT\]
    pub refiner_point_scale_m: Option<f64>,
}

impl Default for DenseFusionArch {
    fn default() -> Self {
        Self {
            color: ColorStreamConfig::new(),
            fusion: DenseFusionFeatConfig::new(),
            head_widths: [640, 256, 128],
            refiner_feat: DenseFusionFeatConfig::new(),
            refiner_head_widths: [512, 128],
            centred_point_scale_m: None,
            refiner_point_scale_m: None,
        }
    }
}

impl DenseFusionArch {
    /// A small network for CPU runs and tests: the same ResNet-18, narrower
    /// PPM / RRB / decoder, a 16-d embedding and quarter-width point
    /// networks and heads. \[EXT\]
    pub fn tiny() -> Self {
        Self {
            color: ColorStreamConfig::new()
                .with_psp_channels(256)
                .with_rrb_channels(64)
                .with_decoder_widths([64, 32, 32])
                .with_embedding_dim(16),
            fusion: DenseFusionFeatConfig::new()
                .with_emb_channels(16)
                .with_width1(32)
                .with_width2(64)
                .with_global_hidden(128)
                .with_global_width(256),
            head_widths: [160, 64, 32],
            refiner_feat: DenseFusionFeatConfig::new()
                .with_emb_channels(16)
                .with_width1(32)
                .with_width2(64)
                .with_global_hidden(128)
                .with_global_width(256),
            refiner_head_widths: [128, 32],
            centred_point_scale_m: None,
            refiner_point_scale_m: None,
        }
    }

    /// Builds the network for `num_objects` classes.
    pub fn init(&self, num_objects: usize, device: &Device) -> DenseFusion {
        DenseFusion::new(
            DenseFusionPoseNetConfig::new(num_objects)
                .with_color(self.color.clone())
                .with_fusion(self.fusion.clone())
                .with_head_widths(self.head_widths)
                .with_centred_point_scale_m(self.centred_point_scale_m)
                .init(device),
            PoseRefineNetConfig::new(num_objects)
                .with_feat(self.refiner_feat.clone())
                .with_head_widths(self.refiner_head_widths)
                .with_point_scale_m(self.refiner_point_scale_m)
                .init(device),
        )
    }
}

/// The architecture section of a run on DenseFusion's schedule: what
/// builds the network once the object count is known.
pub trait DensePoseArch:
    Clone + std::fmt::Debug + Serialize + serde::de::DeserializeOwned + Send + Sync + 'static
{
    /// The network.
    type Model: DensePoseModel;
    /// Builds the network for `num_objects` classes.
    ///
    /// # Errors
    /// An inconsistent architecture (named).
    fn build(&self, num_objects: usize, device: &Device) -> Result<Self::Model>;
    /// The name runs of this network are stored under (`config.json`'s
    /// task kind, in error messages).
    fn kind() -> &'static str;
}

impl DensePoseArch for DenseFusionArch {
    type Model = DenseFusion;
    fn build(&self, num_objects: usize, device: &Device) -> Result<DenseFusion> {
        for (field, scale) in [
            ("model.centred_point_scale_m", self.centred_point_scale_m),
            ("model.refiner_point_scale_m", self.refiner_point_scale_m),
        ] {
            if let Some(s) = scale.filter(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(TrainError::Config {
                    field: field.into(),
                    reason: format!("{s} m: must be a positive length (or null for metres)"),
                });
            }
        }
        Ok(self.init(num_objects, device))
    }
    fn kind() -> &'static str {
        "a densefusion"
    }
}

/// Everything a run on DenseFusion's schedule is configured by (the task
/// section of the run's `config.json`; settable from a JSON or TOML file):
/// DenseFusion's ([`DenseFusionRun`]) and the seed-001 CBAM pose network's
/// (`three_stream::ThreeStreamPoseRun`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(
    default,
    deny_unknown_fields,
    bound(deserialize = "A: DensePoseArch, DensePoseRun<A>: Default")
)]
pub struct DensePoseRun<A> {
    /// Architecture.
    pub model: A,
    /// Cropping and point counts.
    pub crop: PoseCropConfig,
    /// Augmentation (`null` = off).
    pub augment: Option<PoseAugment>,
    /// DenseFusion's schedule.
    pub schedule: DenseFusionSchedule,
    /// Optimisation. \[DF\] Adam, learning rate 1e-4, constant until the
    /// decay.
    pub train: TrainConfig,
    /// BOP split to train on.
    pub train_split: String,
    /// BOP split that drives the schedule and selects the best checkpoint
    /// (`""` = none).
    pub valid_split: String,
    /// Object ids to train on (`[]` = every object of the dataset).
    pub objects: Vec<u32>,
}

/// DenseFusion's run.
pub type DenseFusionRun = DensePoseRun<DenseFusionArch>;

impl Default for DenseFusionRun {
    fn default() -> Self {
        Self {
            model: DenseFusionArch::default(),
            crop: PoseCropConfig::default(),
            augment: Some(PoseAugment::default()),
            schedule: DenseFusionSchedule::default(),
            train: TrainConfig {
                epochs: 100,
                batch_size: 8,
                learning_rate: 1e-4,
                lr_schedule: crate::trainer::LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
        }
    }
}

impl DenseFusionRun {
    /// The small CPU configuration of `cargo run --example
    /// train_densefusion`: [`DenseFusionArch::tiny`] with output stride 16
    /// and the geometry stream on centred points (5 cm to the unit),
    /// 48-pixel crops, 256 points, 100 model points (500 for the refiner),
    /// a larger learning rate with batch 8, and the decay (after 8 epochs)
    /// and the refiner phase (after 12, then 5 refiner epochs) forced when
    /// the margins are not reached. \[EXT\]
    pub fn cpu_tiny() -> Self {
        let mut model = DenseFusionArch::tiny();
        model.color.dilation = [false, false, true];
        model.centred_point_scale_m = Some(0.05);
        Self {
            model,
            crop: PoseCropConfig {
                crop_size: 48,
                num_points: 256,
                num_model_points: 100,
                refine_model_points: 500,
                ..PoseCropConfig::default()
            },
            schedule: DenseFusionSchedule {
                decay_after_epochs: Some(8),
                refine_after_epochs: Some(12),
                ..DenseFusionSchedule::default()
            },
            train: TrainConfig {
                epochs: 17,
                batch_size: 8,
                learning_rate: 1e-3,
                lr_schedule: crate::trainer::LrSchedule::Constant,
                ..TrainConfig::default()
            },
            ..Self::default()
        }
    }
}

/// The task section of a run's `config.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(bound(deserialize = "A: DensePoseArch"))]
struct SavedTask<A> {
    model: A,
    crop: PoseCropConfig,
    augment: Option<PoseAugment>,
    schedule: DenseFusionSchedule,
    train_split: String,
    valid_split: String,
    /// Object id of each class index.
    class_ids: Vec<u32>,
}

/// A finished DenseFusion run.
#[derive(Debug)]
pub struct DenseFusionRunResult {
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// History.
    pub state: crate::history::TrainState,
    /// Training samples.
    pub train_samples: usize,
    /// Validation samples.
    pub valid_samples: usize,
}

impl<A: DensePoseArch> DensePoseRun<A> {
    /// Trains on the BOP dataset at `data` into `run` (see
    /// [`crate::Trainer::fit`] for `resume`).
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<DenseFusionRunResult> {
        self.crop.validate()?;
        self.schedule.validate()?;
        let class_ids: Vec<u32> = if self.objects.is_empty() {
            BopDataset::open(data)?
                .models_info()
                .keys()
                .copied()
                .collect()
        } else {
            self.objects.clone()
        };
        let train = PoseDataset::from_bop(data, &self.train_split, &class_ids, &self.crop)?;
        let valid = if self.valid_split.is_empty() {
            PoseDataset::default()
        } else {
            PoseDataset::from_bop(data, &self.valid_split, &class_ids, &self.crop)?
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let model = self.model.build(class_ids.len(), &device)?;
        let task = DensePoseTask::<A::Model> {
            train,
            valid,
            crop: self.crop.clone(),
            augment: self.augment.clone(),
            schedule: self.schedule.clone(),
            with_mask: model.uses_mask(),
            model: std::marker::PhantomData,
        };
        let saved = SavedTask {
            model: self.model.clone(),
            crop: self.crop.clone(),
            augment: self.augment.clone(),
            schedule: self.schedule.clone(),
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
        };
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, model, task_json, resume)?;
        Ok(DenseFusionRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
        })
    }
}

/// A colour-and-depth view to estimate poses in.
#[derive(Debug, Clone, Copy)]
pub struct RgbdView<'a> {
    /// Colour.
    pub rgb: &'a RgbImage,
    /// Raw depth, the colour image's size (0 = missing).
    pub depth: &'a DepthImage,
    /// Raw depth → metres.
    pub depth_scale: DepthScale,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

/// An estimated pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    /// The refined pose, object → camera, metres.
    pub pose: Pose,
    /// The estimator's pose before refinement.
    pub estimator_pose: Pose,
    /// Confidence of the chosen hypothesis, in `(0, 1)`.
    pub confidence: f64,
}

/// Why an object got no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoPose {
    /// The mask is empty.
    EmptyMask,
    /// Fewer visible pixels with depth under the mask than the run's
    /// `min_points`.
    TooFewPoints {
        /// Pixels with depth.
        valid: usize,
        /// Needed.
        needed: usize,
    },
}

impl std::fmt::Display for NoPose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NoPose::EmptyMask => f.write_str("the mask is empty"),
            NoPose::TooFewPoints { valid, needed } => write!(
                f,
                "{valid} visible pixels have depth; at least {needed} are needed"
            ),
        }
    }
}

/// A trained network on DenseFusion's schedule loaded from a run
/// directory.
#[derive(Debug)]
pub struct TrainedDensePose<M> {
    /// The network (best checkpoint, or the latest without validation).
    pub model: M,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Cropping and point counts of the run.
    pub crop: PoseCropConfig,
    /// The run's schedule (its refinement iterations).
    pub schedule: DenseFusionSchedule,
}

/// A trained DenseFusion.
pub type TrainedDenseFusion = TrainedDensePose<DenseFusion>;

impl TrainedDenseFusion {
    /// Loads the best checkpoint of a `densefusion` run (falling back to
    /// the latest) onto `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Self::load_as::<DenseFusionArch>(run, device)
    }
}

impl<M: DensePoseModel> TrainedDensePose<M> {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`; `A` is the run's architecture type (its kind).
    pub fn load_as<A: DensePoseArch<Model = M>>(run: &Path, device: &Device) -> Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask<A> = dir.read_task(A::kind())?;
        let model = task
            .model
            .build(task.class_ids.len(), device)
            .map_err(|e| TrainError::Checkpoint {
                path: run.join("config.json"),
                reason: e.to_string(),
            })?;
        Ok(Self {
            model: dir.load_best_model(model)?,
            class_ids: task.class_ids,
            crop: task.crop,
            schedule: task.schedule,
        })
    }

    /// The samples of a BOP split as this run makes them.
    pub fn samples(&self, data: &Path, split: &str) -> Result<PoseDataset> {
        PoseDataset::from_bop(data, split, &self.class_ids, &self.crop)
    }

    /// The pose of object `obj_id` under `mask` in `view`, or why there is
    /// none. Errors: a mask or depth image of another size than the colour
    /// image, invalid intrinsics, an object the run was not trained on.
    pub fn estimate(
        &self,
        view: &RgbdView<'_>,
        mask: &Mask,
        obj_id: u32,
        device: &Device,
    ) -> Result<std::result::Result<PoseEstimate, NoPose>> {
        Ok(self
            .estimate_batch(view, &[(mask, obj_id)], device)?
            .pop()
            .unwrap_or(Err(NoPose::EmptyMask)))
    }

    /// [`Self::estimate`] for several objects of one view, batched.
    pub fn estimate_batch(
        &self,
        view: &RgbdView<'_>,
        queries: &[(&Mask, u32)],
        device: &Device,
    ) -> Result<Vec<std::result::Result<PoseEstimate, NoPose>>> {
        let (w, h) = (view.rgb.width() as usize, view.rgb.height() as usize);
        let bad = |field: &str, reason: String| TrainError::Config {
            field: field.into(),
            reason,
        };
        if (view.depth.width, view.depth.height) != (w, h) {
            return Err(bad(
                "depth",
                format!(
                    "{}×{} does not match the {w}×{h} colour image",
                    view.depth.width, view.depth.height
                ),
            ));
        }
        view.intrinsics
            .validate()
            .map_err(|e| bad("intrinsics", e.to_string()))?;
        let mut instances = Vec::with_capacity(queries.len());
        let mut classes = Vec::with_capacity(queries.len());
        for (k, (mask, obj_id)) in queries.iter().enumerate() {
            if (mask.width, mask.height) != (w, h) {
                return Err(bad(
                    "mask",
                    format!(
                        "mask {k} is {}×{}, the image {w}×{h}",
                        mask.width, mask.height
                    ),
                ));
            }
            let class = self
                .class_ids
                .iter()
                .position(|id| id == obj_id)
                .ok_or_else(|| {
                    bad(
                        "obj_id",
                        format!(
                            "object {obj_id} is not one of the run's objects {:?}",
                            self.class_ids
                        ),
                    )
                })?;
            classes.push(class);
            instances.push(posekit_data::bop::Instance {
                obj_id: *obj_id,
                pose: Pose::identity(),
                mask: None,
                mask_visib: Some((*mask).clone()),
                info: None,
            });
        }
        let frame = Frame {
            scene_id: 0,
            im_id: 0,
            rgb: view.rgb.clone(),
            depth: view.depth.clone(),
            depth_scale: view.depth_scale,
            intrinsics: view.intrinsics,
            instances,
        };
        let mut out: Vec<std::result::Result<PoseEstimate, NoPose>> =
            vec![Err(NoPose::EmptyMask); queries.len()];
        let mut data = PoseDataset {
            samples: Vec::new(),
            objects: Vec::new(),
            crop_size: self.crop.crop_size,
        };
        let mut slots = Vec::new();
        for (k, &class) in classes.iter().enumerate() {
            match crop_sample(&frame, k, class, &self.crop)? {
                None => {}
                Some(s) if s.frame_points < self.crop.min_points || s.pixels.is_empty() => {
                    out[k] = Err(NoPose::TooFewPoints {
                        valid: if s.pixels.is_empty() {
                            0
                        } else {
                            s.frame_points
                        },
                        needed: self.crop.min_points,
                    });
                }
                Some(s) => {
                    data.samples.push(s);
                    slots.push(k);
                }
            }
        }
        let spec = BatchSpec {
            num_points: self.crop.num_points,
            adaptive: self.crop.adaptive_points,
            with_mask: self.model.uses_mask(),
            num_model_points: 0,
            augment: None,
        };
        let all: Vec<usize> = (0..data.samples.len()).collect();
        let mut done = 0;
        for (b, chunk) in all.chunks(EVAL_BATCH).enumerate() {
            let mut rng = StdRng::seed_from_u64(b as u64);
            let batch = make_batch(&data, chunk, spec, &mut rng, device);
            let run = run_batch(&self.model, &batch, self.schedule.refine_iterations);
            let confidence: Vec<f32> = host_values(run.confidence.into_data(), "confidences")?;
            let estimator = host_poses(run.estimator)?;
            let refined = match run.refined {
                Some(r) => host_poses(r)?,
                None => estimator.clone(),
            };
            for j in 0..chunk.len() {
                let estimate = PoseEstimate {
                    pose: refined[j],
                    estimator_pose: estimator[j],
                    confidence: f64::from(confidence[j]),
                };
                if !(estimate.pose.is_finite() && estimate.confidence.is_finite()) {
                    return Err(TrainError::Tensor {
                        what: "pose estimates",
                        reason: format!("non-finite estimate for query {}", slots[done + j]),
                    });
                }
                out[slots[done + j]] = Ok(estimate);
            }
            done += chunk.len();
        }
        Ok(out)
    }

    /// BOP result rows for every usable instance of split `split`: the
    /// estimator's poses ("per") and the refined ones ("iter"). Instances
    /// with fewer than `min_points` visible pixels with depth get no row
    /// (the evaluation counts them as missed).
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<(Vec<BopResult>, Vec<BopResult>)> {
        let samples = self.samples(data, split)?;
        let e = self.evaluate(&samples, device)?;
        Ok((
            bop_results(&samples, &self.class_ids, &e.estimator, &e.confidence),
            bop_results(&samples, &self.class_ids, &e.refined, &e.confidence),
        ))
    }

    /// Estimates and scores every sample of `data`, without and with
    /// refinement.
    pub fn evaluate(&self, data: &PoseDataset, device: &Device) -> Result<PoseEstimates> {
        evaluate_poses(
            &self.model,
            data,
            &self.crop,
            self.schedule.refine_iterations,
            device,
        )
    }
}

#[cfg(test)]
mod tests;
