use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, Frame};
use posekit_data::image_io::{Mask, RgbImage};
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_data::targets::crop_frame;
use posekit_geometry::Pose;
use posekit_metrics::model::ObjectModel;
use posekit_models::ConfigError;
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError, io_err};
use crate::evaluate::{load_object_model, object_symmetries};
use crate::tasks::common::extend_imagenet_planes;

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
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        if self.width < 32 || self.height < 32 {
            return Err(ConfigError::new(
                "input.width",
                format!("{}×{} must be at least 32×32", self.width, self.height),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_visib_fract) {
            return Err(ConfigError::new(
                "input.min_visib_fract",
                format!("{} must lie in [0, 1]", self.min_visib_fract),
            ));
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
pub(super) fn input_frame(
    frame: &Frame,
    width: usize,
    height: usize,
) -> Result<(InputFrame, Vec<Mask>)> {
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
        let symmetries = object_symmetries(&ds, class_ids)?;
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
