//! Training and evaluating the multi-task VGG16 pose network
//! ([`posekit_models::MultiTaskVgg`], shared/specs/seed-002-spec.md).
//!
//! A sample is one object instance in a whole frame: the frame resampled to
//! the network's input size, the instance's visible mask as the network's
//! mask input (standing in for the paper's Mask R-CNN), and its pose. As in
//! the paper's synthetic training (§4.3):
//! - the input mask is the ground-truth mask under a random dilation or
//!   erosion ([`MaskPerturbation`]), so the network learns to cope with a
//!   segmenter's errors; the decoder's dice target is the unperturbed mask;
//! - the pixels where no object is visible are replaced by a random
//!   background image ([`BackgroundSource`]: the generator's procedural
//!   backgrounds by default, or a folder of images such as VOC2007's
//!   `JPEGImages`, the paper's source).
//!
//! Labels are the translation in metres and the canonical quaternion
//! `[w, x, y, z]` with `w ≥ 0`. For a symmetric object (the dataset's
//! `models_info`), the label is the pose among the symmetric equivalents
//! whose rotation is closest to the identity
//! ([`posekit_geometry::Symmetries::canonical_pose`]), so that the
//! regression target is a function of the image. \[EXT\]: the paper does not
//! say how it handles symmetric objects.
//!
//! The pose loss is the paper's weighted MSE with per-axis weights from the
//! training labels ([`posekit_nn::losses::AxisWeights`], computed once
//! before training and saved in the run's `config.json`; **NOTE:** the
//! corrected form of Eqs. 2–3, see that type), the mask loss soft dice; the
//! total is `λ_T L_T + λ_R L_R + λ_M L_dice` with all λ = 1 \[IMPL-CHOICE\].
//! Evaluation is the paper's Table I: the AUC of ADD (every object, also the
//! symmetric ones) over 0–10 cm.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::activation::sigmoid;
use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::Vector3;
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, BopResult, Frame, Instance};
use posekit_data::image_io::{DepthImage, Mask, RgbImage};
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_data::targets::crop_frame;
use posekit_geometry::rotation::{normalize_quat, quat_to_matrix};
use posekit_geometry::{DepthScale, Intrinsics, Pose, Symmetries};
use posekit_metrics::auc::ycb_auc;
use posekit_metrics::model::ObjectModel;
use posekit_metrics::pose_errors::add_m;
use posekit_models::{MultiTaskVgg, MultiTaskVggConfig};
use posekit_nn::losses::{AxisWeights, soft_dice_loss, weighted_squared_errors};
use posekit_nn::weights::{LoadOptions, LoadReport, TorchWeights};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use super::densefusion::extend_imagenet_planes;
use crate::error::{Result, TrainError, io_err};
use crate::evaluate::{load_object_model, model_info};
use crate::trainer::{LrSchedule, OptimizerChoice, Stage, TrainConfig, TrainTask, host_values};

/// The validation metric that selects the best checkpoint: the mean over
/// objects of the ADD AUC (0–10 cm), %.
pub const AUC_METRIC: &str = "auc_add_mean";

/// Largest distance of the ADD AUC, metres. \[PAPER\] 10 cm.
pub const AUC_MAX_M: f64 = 0.1;

/// How frames and instances become samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FrameInputConfig {
    /// Width the whole frame is resampled to. \[MISSING\] in the paper;
    /// spec: the full 640×480 frame, no crop.
    pub width: usize,
    /// Height the frame is resampled to.
    pub height: usize,
    /// Instances less visible than this are left out.
    pub min_visib_fract: f64,
    /// Instances with fewer visible pixels (in the frame) are left out.
    pub min_visible_pixels: usize,
    /// Label a symmetric object with its canonical pose (see the module
    /// documentation). \[EXT\]
    pub canonical_symmetric: bool,
}

impl Default for FrameInputConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            min_visib_fract: 0.2,
            min_visible_pixels: 200,
            canonical_symmetric: true,
        }
    }
}

impl FrameInputConfig {
    /// Checks the value ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(TrainError::Config {
                field: format!("input.{field}"),
                reason,
            })
        };
        if self.width < 32 || self.height < 32 {
            return bad(
                "width",
                format!("{}×{} must be at least 32×32", self.width, self.height),
            );
        }
        if !(0.0..=1.0).contains(&self.min_visib_fract) {
            return bad(
                "min_visib_fract",
                format!("{} must lie in [0, 1]", self.min_visib_fract),
            );
        }
        Ok(())
    }
}

/// The paper's simulated segmentation errors: "a random and different size
/// kernel expansion and erosion on the Mask provided by ground truth".
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaskPerturbation {
    /// Probability that a sample's mask is perturbed at all.
    pub probability: f64,
    /// Probability of an erosion rather than a dilation. \[IMPL-CHOICE\]
    /// spec: 0.5.
    pub erode_probability: f64,
    /// Smallest square kernel side, pixels of the original frame.
    /// \[IMPL-CHOICE\] spec: odd sizes around 3–15 px.
    pub min_kernel_px: usize,
    /// Largest kernel side, frame pixels.
    pub max_kernel_px: usize,
}

impl Default for MaskPerturbation {
    fn default() -> Self {
        Self {
            probability: 1.0,
            erode_probability: 0.5,
            min_kernel_px: 3,
            max_kernel_px: 15,
        }
    }
}

/// Where the background images come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum BackgroundSource {
    /// `count` object-free frames of the built-in generator (its tilted,
    /// patterned background planes), rendered from `seed`.
    Synthetic {
        /// Images in the bank.
        count: usize,
        /// Seed of the renders (distinct from the dataset's scenes).
        seed: u64,
    },
    /// Every `.jpg`, `.jpeg` and `.png` image of a folder (sorted by name,
    /// at most `max_images`), resampled to the input size: the paper takes
    /// VOC2007's images.
    Directory {
        /// The folder.
        path: PathBuf,
        /// Images read at most.
        max_images: usize,
    },
}

/// Training-time augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiTaskAugment {
    /// Input-mask perturbation (`null` = the ground-truth mask as it is).
    pub mask: Option<MaskPerturbation>,
    /// Probability that the object-free pixels are replaced by a random
    /// background. \[PAPER\]: every synthetic image gets a random VOC2007
    /// background.
    pub background_probability: f64,
    /// Colour jitter (`null` = off). \[EXT\]: the paper names none.
    pub color: Option<PhotometricConfig>,
}

impl Default for MultiTaskAugment {
    fn default() -> Self {
        Self {
            mask: Some(MaskPerturbation::default()),
            background_probability: 1.0,
            color: None,
        }
    }
}

/// How the pose error is weighted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AxisWeighting {
    /// The paper's per-axis weights from the training labels.
    #[default]
    PerAxis,
    /// Plain MSE (Keras' `mse`: the mean over components), the ablation.
    Plain,
}

/// The multi-task loss.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiTaskLoss {
    /// Weighting of the pose error.
    pub weighting: AxisWeighting,
    /// One weight set over the 7-vector `[t, q]` instead of one per head.
    /// \[MISSING\]; spec: separate sets (`false`).
    pub joint: bool,
    /// λ_T. \[IMPL-CHOICE\] 1.
    pub lambda_translation: f64,
    /// λ_R. \[IMPL-CHOICE\] 1.
    pub lambda_rotation: f64,
    /// λ_M of the dice loss. \[IMPL-CHOICE\] 1.
    pub lambda_mask: f64,
    /// Smoothing of the soft dice. \[IMPL-CHOICE\] spec: 1 (the Keras
    /// idiom).
    pub dice_smooth: f64,
    /// Score the quaternion against whichever of `q` and `−q` (the same
    /// rotation) it lies nearer, per sample: `min(Σ ω̃²(q̂ − q)², Σ
    /// ω̃²(q̂ + q)²)` (and likewise for plain MSE). \[IMPL-CHOICE\]; the
    /// paper regresses the label as it is (`false`). With labels on the
    /// `w ≥ 0` hemisphere, rotations near 180° (`w ≈ 0`; 38 % of uniformly
    /// random rotations have `w < 0.3`) flip the sign of `x, y, z` between
    /// nearly equal views, and the fixed-sign MSE pulls those predictions
    /// to zero. On the generator's scenes it made no measurable difference
    /// (docs/performance.md).
    pub quaternion_sign_invariant: bool,
}

impl Default for MultiTaskLoss {
    fn default() -> Self {
        Self {
            weighting: AxisWeighting::PerAxis,
            joint: false,
            lambda_translation: 1.0,
            lambda_rotation: 1.0,
            lambda_mask: 1.0,
            dice_smooth: 1.0,
            quaternion_sign_invariant: false,
        }
    }
}

/// The label weights computed from a training set.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LabelWeights {
    /// `ω̃` of `[tx, ty, tz]` (separate sets), or of the whole
    /// `[tx, ty, tz, qw, qx, qy, qz]` (joint).
    pub translation: Vec<f64>,
    /// `ω̃` of `[qw, qx, qy, qz]` (empty when joint).
    pub rotation: Vec<f64>,
}

impl LabelWeights {
    /// The weights of `labels` (`[t, q]` per sample).
    pub fn from_labels(labels: &[[f64; 7]], joint: bool) -> Result<Self> {
        let err = |e: posekit_nn::losses::LossError| TrainError::Config {
            field: "loss.weighting".into(),
            reason: format!("the per-axis weights cannot be computed: {e}"),
        };
        if joint {
            return Ok(Self {
                translation: AxisWeights::from_labels(labels).map_err(err)?.weights,
                rotation: Vec::new(),
            });
        }
        let t: Vec<[f64; 3]> = labels.iter().map(|l| [l[0], l[1], l[2]]).collect();
        let q: Vec<[f64; 4]> = labels.iter().map(|l| [l[3], l[4], l[5], l[6]]).collect();
        Ok(Self {
            translation: AxisWeights::from_labels(&t).map_err(err)?.weights,
            rotation: AxisWeights::from_labels(&q).map_err(err)?.weights,
        })
    }
}

/// One whole frame at the input size.
#[derive(Debug, Clone)]
pub struct InputFrame {
    /// Colour at the input size.
    pub rgb: RgbImage,
    /// `true` where no object of the frame is visible (what a background
    /// replaces).
    pub object_free: Vec<bool>,
    /// Scene and image ids.
    pub source: (u32, u32),
    /// Input pixels per frame pixel (horizontal).
    pub scale: f64,
}

/// One instance.
#[derive(Debug, Clone)]
pub struct MultiTaskSample {
    /// Index into [`MultiTaskDataset::frames`].
    pub frame: usize,
    /// Visible mask at the input size.
    pub mask: Mask,
    /// Class index.
    pub class: usize,
    /// Ground-truth pose.
    pub pose: Pose,
    /// The regression target `[tx, ty, tz, qw, qx, qy, qz]` (metres;
    /// canonical quaternion, `w ≥ 0`).
    pub label: [f64; 7],
}

/// The samples of one split.
#[derive(Debug, Default)]
pub struct MultiTaskDataset {
    /// Frames.
    pub frames: Vec<InputFrame>,
    /// Instances.
    pub samples: Vec<MultiTaskSample>,
    /// Evaluation model of each class (ADD), as `posekit eval` builds it.
    pub objects: Vec<ObjectModel>,
}

fn label_of(target: &Pose) -> [f64; 7] {
    let t = target.translation;
    let q = target.quat();
    [t.x, t.y, t.z, q[0], q[1], q[2], q[3]]
}

/// Frame `frame` at `width × height`, with its visible masks.
fn input_frame(frame: &Frame, width: usize, height: usize) -> Result<(InputFrame, Vec<Mask>)> {
    let (fw, fh) = (frame.rgb.width() as f64, frame.rgb.height() as f64);
    let crop = crop_frame(frame, [0.0, 0.0, fw, fh], width, height)?;
    let mut object_free = vec![true; width * height];
    for m in &crop.masks {
        for (f, &inside) in object_free.iter_mut().zip(&m.data) {
            *f &= !inside;
        }
    }
    Ok((
        InputFrame {
            rgb: crop.rgb,
            object_free,
            source: (frame.scene_id, frame.im_id),
            scale: width as f64 / fw,
        },
        crop.masks,
    ))
}

impl MultiTaskDataset {
    /// The usable instances of a BOP split whose objects are in
    /// `class_ids` (class `i` = object `class_ids[i]`).
    pub fn from_bop(
        root: &Path,
        split: &str,
        class_ids: &[u32],
        input: &FrameInputConfig,
    ) -> Result<Self> {
        input.validate()?;
        let ds = BopDataset::open(root)?;
        let objects = class_ids
            .iter()
            .map(|&id| load_object_model(&ds, id))
            .collect::<Result<Vec<_>>>()?;
        let symmetries = class_ids
            .iter()
            .map(|&id| {
                model_info(&ds, id)?
                    .symmetries()
                    .map_err(|reason| TrainError::Config {
                        field: "objects".into(),
                        reason: format!(
                            "{}: object {id}: {reason}",
                            ds.root().join("models/models_info.json").display()
                        ),
                    })
            })
            .collect::<Result<Vec<Symmetries>>>()?;
        let class_of: BTreeMap<u32, usize> =
            class_ids.iter().enumerate().map(|(i, &o)| (o, i)).collect();
        let mut out = Self {
            objects,
            ..Self::default()
        };
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                let frame = scene.load_frame(im)?;
                let (input_frame, masks) = input_frame(&frame, input.width, input.height)?;
                let index = out.frames.len();
                let mut any = false;
                for ((inst, mask), full) in frame.instances.iter().zip(masks).zip(
                    frame
                        .instances
                        .iter()
                        .map(|i| i.mask_visib.as_ref().or(i.mask.as_ref())),
                ) {
                    let Some(&class) = class_of.get(&inst.obj_id) else {
                        continue;
                    };
                    if let Some(info) = &inst.info
                        && info.visib_fract < input.min_visib_fract
                    {
                        continue;
                    }
                    let visible = full.map_or(0, |m| m.data.iter().filter(|&&v| v).count());
                    if visible < input.min_visible_pixels || !mask.data.iter().any(|&v| v) {
                        continue;
                    }
                    if !inst.pose.is_finite() {
                        return Err(TrainError::EmptyData {
                            path: root.join(split),
                            reason: format!(
                                "scene {scene_id} image {im}: object {} has a non-finite pose",
                                inst.obj_id
                            ),
                        });
                    }
                    let target = if input.canonical_symmetric {
                        symmetries[class].canonical_pose(&inst.pose)
                    } else {
                        inst.pose
                    };
                    out.samples.push(MultiTaskSample {
                        frame: index,
                        mask,
                        class,
                        pose: inst.pose,
                        label: label_of(&target),
                    });
                    any = true;
                }
                if any {
                    out.frames.push(input_frame);
                }
            }
        }
        if out.samples.is_empty() {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: format!(
                    "no instance of the objects has {} visible pixels",
                    input.min_visible_pixels
                ),
            });
        }
        Ok(out)
    }
}

/// Square binary dilation (`erode = false`) or erosion with a `k × k` box,
/// as two separable running counts (outside the image counts as
/// background).
pub fn morph_box(mask: &Mask, k: usize, erode: bool) -> Mask {
    let (w, h) = (mask.width, mask.height);
    if k <= 1 || w == 0 || h == 0 {
        return mask.clone();
    }
    let r = k / 2;
    let pass = |src: &[bool], len: usize, stride: usize, lines: usize, step: usize| {
        let mut out = vec![false; src.len()];
        for line in 0..lines {
            let base = line * step;
            let at = |i: usize| src[base + i * stride];
            // Count of set pixels in the window [i − r, i + r].
            let mut count = (0..=r.min(len - 1)).filter(|&i| at(i)).count();
            for i in 0..len {
                let window = (i + r).min(len - 1) + 1 - i.saturating_sub(r);
                let full = if erode {
                    count == window && window == 2 * r + 1
                } else {
                    count > 0
                };
                out[base + i * stride] = full;
                if i + r + 1 < len && at(i + r + 1) {
                    count += 1;
                }
                if i >= r && at(i - r) {
                    count -= 1;
                }
            }
        }
        out
    };
    let rows = pass(&mask.data, w, 1, h, w);
    let data = pass(&rows, h, w, w, 1);
    Mask {
        width: w,
        height: h,
        data,
    }
}

/// The perturbed input mask of `mask` (input pixels = frame pixels ×
/// `scale`); an erosion that would empty the mask is not applied.
pub fn perturb_mask(mask: &Mask, p: &MaskPerturbation, scale: f64, rng: &mut StdRng) -> Mask {
    if rng.random::<f64>() >= p.probability {
        return mask.clone();
    }
    let lo = p.min_kernel_px.min(p.max_kernel_px);
    let k_frame = rng.random_range(lo..=p.max_kernel_px.max(lo));
    // Odd kernel at the input size, at least 1.
    let k = ((k_frame as f64 * scale).round() as usize) | 1;
    let erode = rng.random::<f64>() < p.erode_probability;
    let out = morph_box(mask, k, erode);
    if out.data.iter().any(|&v| v) {
        out
    } else {
        mask.clone()
    }
}

/// Loads or renders the background bank at `width × height`.
pub fn load_backgrounds(
    source: &BackgroundSource,
    width: usize,
    height: usize,
) -> Result<Vec<RgbImage>> {
    match source {
        BackgroundSource::Synthetic { count, seed } => {
            let base = SynthConfig::default();
            let sx = width as f64 / base.width as f64;
            let sy = height as f64 / base.height as f64;
            let mut k = base.intrinsics;
            k.fx *= sx;
            k.cx = (k.cx + 0.5) * sx - 0.5;
            k.fy *= sy;
            k.cy = (k.cy + 0.5) * sy - 0.5;
            let generator = SyntheticGenerator::new(SynthConfig {
                width,
                height,
                intrinsics: k,
                seed: *seed,
                ..base
            })?;
            (0..*count as u32)
                .map(|i| Ok(generator.render_placed(i, 0, &[])?.rgb))
                .collect()
        }
        BackgroundSource::Directory { path, max_images } => {
            let entries = std::fs::read_dir(path).map_err(io_err(path))?;
            let mut files: Vec<PathBuf> = entries
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| {
                    p.extension().and_then(|e| e.to_str()).is_some_and(|e| {
                        matches!(e.to_ascii_lowercase().as_str(), "jpg" | "jpeg" | "png")
                    })
                })
                .collect();
            files.sort();
            files.truncate(*max_images);
            if files.is_empty() {
                return Err(TrainError::EmptyData {
                    path: path.clone(),
                    reason: "no .jpg, .jpeg or .png image for the backgrounds".into(),
                });
            }
            files
                .iter()
                .map(|f| {
                    let img = image::open(f).map_err(|e| TrainError::EmptyData {
                        path: f.clone(),
                        reason: format!("unreadable background image: {e}"),
                    })?;
                    Ok(img
                        .resize_exact(
                            width as u32,
                            height as u32,
                            image::imageops::FilterType::Triangle,
                        )
                        .to_rgb8())
                })
                .collect()
        }
    }
}

/// A batch on one device.
#[derive(Debug, Clone)]
pub struct MultiTaskBatch {
    /// ImageNet-normalised frames, `[B, 3, H, W]`.
    pub rgb: Tensor<4>,
    /// Input masks (perturbed in training), `[B, 1, H, W]`.
    pub mask: Tensor<4>,
    /// Ground-truth visible masks, `[B, 1, H, W]`.
    pub target_mask: Tensor<4>,
    /// `[B, 3]` translations, metres.
    pub translation: Tensor<2>,
    /// `[B, 4]` canonical quaternions.
    pub quaternion: Tensor<2>,
}

/// Augmentation with its background bank.
#[derive(Debug, Clone, Copy)]
pub struct BatchAugment<'a> {
    /// Settings.
    pub settings: &'a MultiTaskAugment,
    /// Background images at the input size.
    pub backgrounds: &'a [RgbImage],
}

/// Stacks samples `indices` of `data`, augmented when `augment` is given.
pub fn make_batch(
    data: &MultiTaskDataset,
    indices: &[usize],
    augment: Option<BatchAugment<'_>>,
    rng: &mut StdRng,
    device: &Device,
) -> MultiTaskBatch {
    let first = &data.frames[data.samples[indices[0]].frame].rgb;
    let (w, h) = (first.width() as usize, first.height() as usize);
    let b = indices.len();
    let mut rgb = Vec::with_capacity(b * 3 * h * w);
    let mut mask = Vec::with_capacity(b * h * w);
    let mut target_mask = Vec::with_capacity(b * h * w);
    let mut translation = Vec::with_capacity(b * 3);
    let mut quaternion = Vec::with_capacity(b * 4);
    for &i in indices {
        let s = &data.samples[i];
        let frame = &data.frames[s.frame];
        let mut img = frame.rgb.clone();
        let mut input_mask = None;
        if let Some(aug) = augment {
            let a = aug.settings;
            if !aug.backgrounds.is_empty() && rng.random::<f64>() < a.background_probability {
                let bg = &aug.backgrounds[rng.random_range(0..aug.backgrounds.len())];
                for (k, px) in img.pixels_mut().enumerate() {
                    if frame.object_free[k] {
                        *px = *bg.get_pixel((k % w) as u32, (k / w) as u32);
                    }
                }
            }
            if let Some(color) = &a.color {
                photometric(&mut img, color, rng);
            }
            if let Some(p) = &a.mask {
                input_mask = Some(perturb_mask(&s.mask, p, frame.scale, rng));
            }
        }
        extend_imagenet_planes(&mut rgb, &img);
        let m = input_mask.as_ref().unwrap_or(&s.mask);
        mask.extend(m.data.iter().map(|&v| f32::from(u8::from(v))));
        target_mask.extend(s.mask.data.iter().map(|&v| f32::from(u8::from(v))));
        translation.extend(s.label[..3].iter().map(|&v| v as f32));
        quaternion.extend(s.label[3..].iter().map(|&v| v as f32));
    }
    let t4 =
        |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [b, c, h, w]), device);
    MultiTaskBatch {
        rgb: t4(rgb, 3),
        mask: t4(mask, 1),
        target_mask: t4(target_mask, 1),
        translation: Tensor::from_data(TensorData::new(translation, [b, 3]), device),
        quaternion: Tensor::from_data(TensorData::new(quaternion, [b, 4]), device),
    }
}

/// Why [`multitask_loss`] and [`pose_loss`] may panic on shapes.
const SHAPES: &str = "multi-task batches and weights are built consistent";

/// The multi-task loss of a batch.
///
/// # Panics
/// On inconsistent shapes (a bug: [`make_batch`] and [`LabelWeights`] are
/// built consistent).
pub fn multitask_loss(
    model: &MultiTaskVgg,
    batch: MultiTaskBatch,
    loss: &MultiTaskLoss,
    weights: &LabelWeights,
) -> Tensor<1> {
    let out = model.forward(batch.rgb, batch.mask);
    let pose = pose_loss(
        [out.translation, out.quaternion],
        [batch.translation, batch.quaternion],
        loss,
        weights,
    );
    match out.mask_logits {
        Some(logits) if loss.lambda_mask > 0.0 => {
            let dice =
                soft_dice_loss(sigmoid(logits), batch.target_mask, loss.dice_smooth).expect(SHAPES);
            pose + dice.mul_scalar(loss.lambda_mask)
        }
        _ => pose,
    }
}

/// The pose part of [`multitask_loss`] for `[B, 3]` translations and
/// `[B, 4]` quaternions, predicted and true: `λ_T L_T + λ_R L_R` (the
/// joint per-axis loss has no λ).
///
/// # Panics
/// On inconsistent shapes (a bug: batches and [`LabelWeights`] are built
/// consistent).
pub fn pose_loss(
    [pred_t, pred_q]: [Tensor<2>; 2],
    [target_t, target_q]: [Tensor<2>; 2],
    loss: &MultiTaskLoss,
    weights: &LabelWeights,
) -> Tensor<1> {
    let b = pred_t.dims()[0] as f64;
    // Per-sample weighted squared errors; the plain MSE is the mean over
    // the components, the weighted one their weighted sum (Keras' `mse`
    // and the paper's Eq. 1), both averaged over the batch.
    let (wt, wq, scale_t, scale_q) = match (loss.weighting, loss.joint) {
        (AxisWeighting::Plain, _) => (vec![1.0; 3], vec![1.0; 4], 1.0 / 3.0, 0.25),
        (AxisWeighting::PerAxis, true) => {
            let w = &weights.translation;
            assert_eq!(w.len(), 7, "{SHAPES}");
            (w[..3].to_vec(), w[3..].to_vec(), 1.0, 1.0)
        }
        (AxisWeighting::PerAxis, false) => (
            weights.translation.clone(),
            weights.rotation.clone(),
            1.0,
            1.0,
        ),
    };
    let (wt, wq) = (AxisWeights { weights: wt }, AxisWeights { weights: wq });
    let per_sample =
        |pred, target, w: &AxisWeights| weighted_squared_errors(pred, target, w).expect(SHAPES);
    let lt = per_sample(pred_t, target_t, &wt)
        .sum()
        .mul_scalar(scale_t / b);
    let q = per_sample(pred_q.clone(), target_q.clone(), &wq);
    let q = if loss.quaternion_sign_invariant {
        q.min_pair(per_sample(pred_q, target_q.neg(), &wq))
    } else {
        q
    };
    let lr = q.sum().mul_scalar(scale_q / b);
    if loss.joint && loss.weighting == AxisWeighting::PerAxis {
        lt + lr
    } else {
        lt.mul_scalar(loss.lambda_translation) + lr.mul_scalar(loss.lambda_rotation)
    }
}

/// Why a sample has no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoPose {
    /// The input mask has no pixel.
    EmptyMask,
    /// The network's quaternion has zero length, or an output is not
    /// finite.
    DegenerateOutput,
}

impl std::fmt::Display for NoPose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            NoPose::EmptyMask => "the mask is empty",
            NoPose::DegenerateOutput => {
                "the network's output is degenerate (zero quaternion or non-finite)"
            }
        })
    }
}

/// The pose of a network output row: the quaternion normalised.
pub fn pose_from_output(t: &[f32], q: &[f32]) -> std::result::Result<Pose, NoPose> {
    let q = [q[0], q[1], q[2], q[3]].map(f64::from);
    let t = Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2]));
    if !t.iter().all(|v| v.is_finite()) {
        return Err(NoPose::DegenerateOutput);
    }
    let q = normalize_quat(q).map_err(|_| NoPose::DegenerateOutput)?;
    let r = quat_to_matrix(q).map_err(|_| NoPose::DegenerateOutput)?;
    Ok(Pose::new(r, t))
}

/// Samples per validation / inference batch.
const EVAL_BATCH: usize = 16;

/// What [`predict_samples`] returns, one entry per sample.
#[derive(Debug, Clone)]
pub struct Predictions {
    /// The pose, or why there is none.
    pub poses: Vec<std::result::Result<Pose, NoPose>>,
    /// ADD against the ground truth, metres (infinite for no pose).
    pub add_m: Vec<f64>,
    /// Mean IoU of the decoder's mask (logit > 0) with the ground-truth
    /// visible mask; NaN without the decoder.
    pub mask_iou: f64,
}

/// Predictions of every sample of `data` (unperturbed masks, no
/// augmentation).
pub fn predict_samples(
    model: &MultiTaskVgg,
    data: &MultiTaskDataset,
    device: &Device,
) -> Result<Predictions> {
    let mut poses = Vec::with_capacity(data.samples.len());
    let mut add = Vec::with_capacity(data.samples.len());
    let (mut iou_sum, mut iou_n) = (0.0, 0usize);
    let all: Vec<usize> = (0..data.samples.len()).collect();
    let mut rng = StdRng::seed_from_u64(0);
    for chunk in all.chunks(EVAL_BATCH) {
        let batch = make_batch(data, chunk, None, &mut rng, device);
        let target_mask = batch.target_mask.clone();
        let out = model.forward(batch.rgb, batch.mask);
        let t: Vec<f32> = host_values(out.translation.into_data(), "translations")?;
        let q: Vec<f32> = host_values(out.quaternion.into_data(), "quaternions")?;
        if let Some(logits) = out.mask_logits {
            let pred: Vec<f32> = host_values(logits.into_data(), "mask logits")?;
            let gt: Vec<f32> = host_values(target_mask.into_data(), "masks")?;
            let per = pred.len() / chunk.len();
            for (p, g) in pred.chunks(per).zip(gt.chunks(per)) {
                let (mut inter, mut union) = (0usize, 0usize);
                for (&a, &b) in p.iter().zip(g) {
                    let (a, b) = (a > 0.0, b > 0.5);
                    inter += usize::from(a && b);
                    union += usize::from(a || b);
                }
                iou_sum += if union == 0 {
                    1.0
                } else {
                    inter as f64 / union as f64
                };
                iou_n += 1;
            }
        }
        for (k, &i) in chunk.iter().enumerate() {
            let s = &data.samples[i];
            let pose = if s.mask.data.iter().any(|&v| v) {
                pose_from_output(&t[k * 3..k * 3 + 3], &q[k * 4..k * 4 + 4])
            } else {
                Err(NoPose::EmptyMask)
            };
            add.push(match &pose {
                Ok(p) => add_m(p, &s.pose, &data.objects[s.class]),
                Err(_) => f64::INFINITY,
            });
            poses.push(pose);
        }
    }
    Ok(Predictions {
        poses,
        add_m: add,
        mask_iou: if iou_n == 0 {
            f64::NAN
        } else {
            iou_sum / iou_n as f64
        },
    })
}

/// ADD AUC (0–10 cm, %) per class of `add` (one per sample), the mean over
/// classes with samples, and all samples pooled.
pub fn auc_of_add(
    data: &MultiTaskDataset,
    add: &[f64],
) -> Result<(BTreeMap<usize, f64>, f64, f64)> {
    let mut per: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for (s, &d) in data.samples.iter().zip(add) {
        per.entry(s.class).or_default().push(d);
    }
    let auc = |v: &[f64]| {
        ycb_auc(v, AUC_MAX_M)
            .map(|a| 100.0 * a)
            .map_err(|e| TrainError::Tensor {
                what: "ADD AUC",
                reason: e.to_string(),
            })
    };
    let per_class = per
        .iter()
        .map(|(&c, v)| Ok((c, auc(v)?)))
        .collect::<Result<BTreeMap<usize, f64>>>()?;
    let mean = if per_class.is_empty() {
        f64::NAN
    } else {
        per_class.values().sum::<f64>() / per_class.len() as f64
    };
    Ok((per_class, mean, auc(add)?))
}

/// The multi-task network's [`TrainTask`].
#[derive(Debug)]
pub struct MultiTaskVggTask {
    /// Training samples.
    pub train: MultiTaskDataset,
    /// Validation samples (may be empty).
    pub valid: MultiTaskDataset,
    /// Augmentation (`None` = off).
    pub augment: Option<MultiTaskAugment>,
    /// Background bank at the input size.
    pub backgrounds: Vec<RgbImage>,
    /// The loss.
    pub loss: MultiTaskLoss,
    /// Label weights of the training set.
    pub weights: LabelWeights,
}

impl TrainTask for MultiTaskVggTask {
    type Model = MultiTaskVgg;
    type Batch = MultiTaskBatch;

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
        let augment = self.augment.as_ref().map(|settings| BatchAugment {
            settings,
            backgrounds: &self.backgrounds,
        });
        Ok(make_batch(&self.train, indices, augment, rng, device))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        multitask_loss(model, batch, &self.loss, &self.weights)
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
        let Predictions {
            poses,
            add_m,
            mask_iou,
        } = predict_samples(model, &self.valid, device)?;
        let (_, mean, all) = auc_of_add(&self.valid, &add_m)?;
        let mut t_err: Vec<f64> = Vec::new();
        let mut r_err: Vec<f64> = Vec::new();
        for (p, s) in poses.iter().zip(&self.valid.samples) {
            if let Ok(p) = p {
                t_err.push(p.translation_error_m(&s.pose) * 100.0);
                r_err.push(p.rotation_error_deg(&s.pose));
            }
        }
        let median = |mut v: Vec<f64>| {
            if v.is_empty() {
                return f64::NAN;
            }
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        };
        let mut out = BTreeMap::new();
        out.insert(AUC_METRIC.to_string(), mean);
        out.insert("auc_add_all".to_string(), all);
        out.insert("median_translation_cm".to_string(), median(t_err));
        out.insert("median_rotation_deg".to_string(), median(r_err));
        if mask_iou.is_finite() {
            out.insert("mask_iou".to_string(), mask_iou);
        }
        Ok(out)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((AUC_METRIC, true))
    }
}

/// Everything a multi-task VGG16 run is configured by (the task section of
/// the run's `config.json`; settable from a JSON or TOML file).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiTaskVggRun {
    /// The network.
    pub model: MultiTaskVggConfig,
    /// Frames and instances.
    pub input: FrameInputConfig,
    /// Augmentation (`null` = off).
    pub augment: Option<MultiTaskAugment>,
    /// Background images for the augmentation.
    pub backgrounds: BackgroundSource,
    /// The loss.
    pub loss: MultiTaskLoss,
    /// Optimisation. \[PAPER\] RMSprop (Keras: ρ 0.9, ε 1e-7, no
    /// momentum), learning rate 1e-3, batch 32, "10 iterations" read as 10
    /// epochs; the learning rate is constant \[MISSING\].
    pub train: TrainConfig,
    /// BOP split to train on.
    pub train_split: String,
    /// BOP split that selects the best checkpoint (`""` = none).
    pub valid_split: String,
    /// Object ids to train on (`[]` = every object of the dataset).
    pub objects: Vec<u32>,
    /// A torchvision `vgg16` ImageNet checkpoint (`.pth` or
    /// `.safetensors`, a local file: nothing downloads) loaded into the
    /// trunk's 13 convolutions before training (its classifier is reported
    /// unused). \[PAPER\]: the trunk starts from ImageNet VGG16; it needs
    /// `model.vgg_width_divisor` 1 and no trunk batch norm. `null` (the
    /// default) trains from scratch.
    pub pretrained_vgg: Option<PathBuf>,
}

impl Default for MultiTaskVggRun {
    fn default() -> Self {
        Self {
            model: MultiTaskVggConfig::new(),
            input: FrameInputConfig::default(),
            augment: Some(MultiTaskAugment::default()),
            backgrounds: BackgroundSource::Synthetic {
                count: 64,
                seed: 0x6b67,
            },
            loss: MultiTaskLoss::default(),
            train: TrainConfig {
                epochs: 10,
                batch_size: 32,
                optimizer: OptimizerChoice::keras_rmsprop(),
                learning_rate: 1e-3,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
            pretrained_vgg: None,
        }
    }
}

impl MultiTaskVggRun {
    /// The CPU configuration of `cargo run --example train_multitask_vgg`
    /// (\[EXT\], sized for 20 minutes on 2 cores): the whole frame at
    /// 160×120, the VGG16 trunk at an eighth of its widths with batch norm
    /// (trained from scratch: no ImageNet weights are downloaded), the mask
    /// branch, fusion and decoder as narrow, FC layers of 256, a 3×4
    /// pooling grid, 8 epochs. λ_T = λ_R = 100: with the normalised axis
    /// weights (they sum to 1 and enter squared) the pose terms start near
    /// 0.004 (translation) and 0.06 (rotation) against a dice near 1, and
    /// the trunk would learn the mask alone. The paper's optimiser,
    /// learning rate and batch.
    pub fn cpu_tiny() -> Self {
        Self {
            model: MultiTaskVggConfig::new()
                .with_vgg_width_divisor(8)
                .with_vgg_batch_norm(true)
                .with_batch_norm(true)
                .with_mask_widths([8, 16, 32])
                .with_fusion_widths(vec![64])
                .with_pool_grid([3, 4])
                .with_fc_width(256)
                .with_decoder_widths([32, 16, 8, 8, 8]),
            loss: MultiTaskLoss {
                lambda_translation: 100.0,
                lambda_rotation: 100.0,
                ..MultiTaskLoss::default()
            },
            input: FrameInputConfig {
                width: 160,
                height: 120,
                ..FrameInputConfig::default()
            },
            train: TrainConfig {
                epochs: 8,
                ..Self::default().train
            },
            ..Self::default()
        }
    }
}

/// Loads a torchvision `vgg16` checkpoint into `model`'s trunk; every
/// convolution must receive its tensor.
pub fn load_pretrained_vgg(
    model: &mut MultiTaskVgg,
    config: &MultiTaskVggConfig,
    path: &Path,
) -> Result<LoadReport> {
    if config.vgg_width_divisor != 1 || config.vgg_batch_norm {
        return Err(TrainError::Config {
            field: "pretrained_vgg".into(),
            reason: format!(
                "{}: ImageNet VGG16 weights need model.vgg_width_divisor 1 (not {}) and model.vgg_batch_norm false",
                path.display(),
                config.vgg_width_divisor
            ),
        });
    }
    model
        .vgg
        .load_torch(path, &LoadOptions::default())
        .map_err(|e| TrainError::Checkpoint {
            path: path.to_path_buf(),
            reason: format!("the VGG16 weights do not load: {e}"),
        })
}

fn check_model(model: &MultiTaskVggConfig) -> Result<()> {
    model.check().map_err(|reason| TrainError::Config {
        field: "model".into(),
        reason,
    })
}

/// The task section of a multi-task run's `config.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SavedTask {
    model: MultiTaskVggConfig,
    input: FrameInputConfig,
    augment: Option<MultiTaskAugment>,
    backgrounds: BackgroundSource,
    loss: MultiTaskLoss,
    train_split: String,
    valid_split: String,
    /// Object id of each class index.
    class_ids: Vec<u32>,
    /// The label weights of the training set.
    weights: LabelWeights,
}

/// A finished multi-task run.
#[derive(Debug)]
pub struct MultiTaskVggRunResult {
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// History.
    pub state: crate::history::TrainState,
    /// Training samples.
    pub train_samples: usize,
    /// Validation samples.
    pub valid_samples: usize,
    /// The label weights.
    pub weights: LabelWeights,
}

impl MultiTaskVggRun {
    /// Trains on the BOP dataset at `data` into `run` (see
    /// [`crate::Trainer::fit`] for `resume`).
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<MultiTaskVggRunResult> {
        self.input.validate()?;
        check_model(&self.model)?;
        let class_ids = if self.objects.is_empty() {
            BopDataset::open(data)?
                .models_info()
                .keys()
                .copied()
                .collect()
        } else {
            self.objects.clone()
        };
        let train = MultiTaskDataset::from_bop(data, &self.train_split, &class_ids, &self.input)?;
        let valid = if self.valid_split.is_empty() {
            MultiTaskDataset::default()
        } else {
            MultiTaskDataset::from_bop(data, &self.valid_split, &class_ids, &self.input)?
        };
        let labels: Vec<[f64; 7]> = train.samples.iter().map(|s| s.label).collect();
        let weights = LabelWeights::from_labels(&labels, self.loss.joint)?;
        let backgrounds = match &self.augment {
            Some(a) if a.background_probability > 0.0 => {
                load_backgrounds(&self.backgrounds, self.input.width, self.input.height)?
            }
            _ => Vec::new(),
        };
        let saved = SavedTask {
            model: self.model.clone(),
            input: self.input.clone(),
            augment: self.augment.clone(),
            backgrounds: self.backgrounds.clone(),
            loss: self.loss.clone(),
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
            weights: weights.clone(),
        };
        let task = MultiTaskVggTask {
            train,
            valid,
            augment: self.augment.clone(),
            backgrounds,
            loss: self.loss.clone(),
            weights: weights.clone(),
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let mut model = self.model.init(&device);
        if let Some(path) = &self.pretrained_vgg {
            let report = load_pretrained_vgg(&mut model, &self.model, path)?;
            if output != crate::progress::Output::Quiet {
                eprintln!("{}: {report}", path.display());
            }
        }
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, model, task_json, resume)?;
        Ok(MultiTaskVggRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
            weights,
        })
    }
}

/// A trained multi-task network with its run's settings.
#[derive(Debug)]
pub struct TrainedMultiTaskVgg {
    /// The network (best checkpoint, or the latest without validation).
    pub model: MultiTaskVgg,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Input settings of the run.
    pub input: FrameInputConfig,
    /// The label weights the run trained with.
    pub weights: LabelWeights,
}

impl TrainedMultiTaskVgg {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask = dir.read_task("a multitask-vgg")?;
        check_model(&task.model)?;
        let model = task.model.init(device);
        Ok(Self {
            model: dir.load_best_model(model)?,
            class_ids: task.class_ids,
            input: task.input,
            weights: task.weights,
        })
    }

    /// Every instance of a BOP split with at least one visible pixel (the
    /// training filters on visibility are not applied: a segmenter hands
    /// over whatever it finds).
    pub fn samples(&self, data: &Path, split: &str) -> Result<MultiTaskDataset> {
        let input = FrameInputConfig {
            min_visib_fract: 0.0,
            min_visible_pixels: 1,
            ..self.input.clone()
        };
        MultiTaskDataset::from_bop(data, split, &self.class_ids, &input)
    }

    /// The pose of the object under `mask` in a whole colour frame (any
    /// size: both are resampled to the run's input size), or why there is
    /// none. Errors: a mask of another size than the image.
    pub fn estimate(
        &self,
        rgb: &RgbImage,
        mask: &Mask,
        device: &Device,
    ) -> Result<std::result::Result<Pose, NoPose>> {
        let (w, h) = (rgb.width() as usize, rgb.height() as usize);
        if (mask.width, mask.height) != (w, h) {
            return Err(TrainError::Config {
                field: "mask".into(),
                reason: format!(
                    "the mask is {}×{}, the image {w}×{h}",
                    mask.width, mask.height
                ),
            });
        }
        if !mask.data.iter().any(|&v| v) {
            return Ok(Err(NoPose::EmptyMask));
        }
        // A frame of the colour image alone (no depth, nominal camera): the
        // resampling only needs the pixels.
        let frame = Frame {
            scene_id: 0,
            im_id: 0,
            rgb: rgb.clone(),
            depth: DepthImage {
                width: w,
                height: h,
                data: vec![0; w * h],
            },
            depth_scale: DepthScale::new(1e-3).map_err(|e| TrainError::Config {
                field: "depth_scale".into(),
                reason: e.to_string(),
            })?,
            intrinsics: Intrinsics::new(1.0, 1.0, w as f64 / 2.0, h as f64 / 2.0).map_err(|e| {
                TrainError::Config {
                    field: "intrinsics".into(),
                    reason: e.to_string(),
                }
            })?,
            instances: vec![Instance {
                obj_id: 0,
                pose: Pose::identity(),
                mask: None,
                mask_visib: Some(mask.clone()),
                info: None,
            }],
        };
        let (input_frame, masks) = input_frame(&frame, self.input.width, self.input.height)?;
        let mask = masks.into_iter().next().unwrap_or_else(|| Mask::new(w, h));
        if !mask.data.iter().any(|&v| v) {
            return Ok(Err(NoPose::EmptyMask));
        }
        let data = MultiTaskDataset {
            frames: vec![input_frame],
            samples: vec![MultiTaskSample {
                frame: 0,
                mask,
                class: 0,
                pose: Pose::identity(),
                label: [0.0; 7],
            }],
            objects: Vec::new(),
        };
        let mut rng = StdRng::seed_from_u64(0);
        let batch = make_batch(&data, &[0], None, &mut rng, device);
        let out = self.model.forward(batch.rgb, batch.mask);
        let t: Vec<f32> = host_values(out.translation.into_data(), "translations")?;
        let q: Vec<f32> = host_values(out.quaternion.into_data(), "quaternions")?;
        Ok(pose_from_output(&t, &q))
    }

    /// BOP result rows for every instance of split `split` with a visible
    /// pixel ([`Self::samples`]), with the split's visible masks as the
    /// network's mask input (the paper's Mask R-CNN stage is not part of
    /// this network). Instances with no pose get no row (the evaluation
    /// counts them, and the fully hidden ones, as missed); the score is 1
    /// (the network has no confidence output).
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<Vec<BopResult>> {
        let samples = self.samples(data, split)?;
        let poses = predict_samples(&self.model, &samples, device)?.poses;
        Ok(samples
            .samples
            .iter()
            .zip(poses)
            .filter_map(|(s, pose)| {
                let pose = pose.ok()?;
                let (scene_id, im_id) = samples.frames[s.frame].source;
                Some(BopResult {
                    scene_id,
                    im_id,
                    obj_id: self.class_ids[s.class],
                    score: 1.0,
                    pose,
                    time_s: -1.0,
                })
            })
            .collect())
    }
}

#[cfg(test)]
mod tests;
