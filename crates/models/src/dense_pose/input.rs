//! How an instance of a frame becomes the input of a network on
//! DenseFusion's scheme: a square crop around its visible box, resampled to
//! one size, and the camera-frame points of its visible pixels with depth.

use burn::tensor::{Device, Tensor, TensorData};
use nalgebra::Point2;
use posekit_data::DatasetError;
use posekit_data::bop::Frame;
use posekit_data::image_io::RgbImage;
use posekit_data::targets::{choose_wrapped, crop_frame};
use posekit_geometry::Pose;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::network::DensePoseInput;
use crate::input::extend_imagenet_planes;
use posekit_nn::ConfigError;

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
    /// Points by box size, the three-stream paper's rule (its Table 1); `null`
    /// (the default, DenseFusion) draws `num_points` for every instance.
    #[serde(default)]
    pub adaptive_points: Option<AdaptivePoints>,
}

/// The three-stream paper's adaptive point count (§4.2, Table 1): instances
/// with a small box get more points, "to fully represent the spatial
/// information of small-volume objects".
///
/// A box smaller than the threshold holds fewer mask pixels than the
/// small-box count, so those points are mostly repetitions (DenseFusion's
/// wrap padding); this is reproduced, not "fixed".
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
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.crop_size < 8 {
            return Err(ConfigError::new(
                "crop.crop_size",
                format!("{} is below 8", self.crop_size),
            ));
        }
        if !(self.context.is_finite() && self.context >= 1.0) {
            return Err(ConfigError::new(
                "crop.context",
                format!("{} must be ≥ 1", self.context),
            ));
        }
        for (name, v) in [
            ("num_points", self.num_points),
            ("num_model_points", self.num_model_points),
            ("refine_model_points", self.refine_model_points),
            ("min_points", self.min_points),
        ] {
            if v == 0 {
                return Err(ConfigError::new(
                    format!("crop.{name}"),
                    "must be at least 1",
                ));
            }
        }
        if let Some(a) = &self.adaptive_points {
            let (lo, hi) = (
                a.large_box_points.min(a.small_box_points),
                a.large_box_points.max(a.small_box_points),
            );
            if lo == 0 || !hi.is_multiple_of(lo) {
                return Err(ConfigError::new(
                    "crop.adaptive_points",
                    format!(
                        "point counts {} and {} must be positive and one a multiple of the \
                         other (so that batching repeats every point equally often)",
                        a.large_box_points, a.small_box_points
                    ),
                ));
            }
        }
        if !(0.0..=1.0).contains(&self.min_visib_fract) {
            return Err(ConfigError::new(
                "crop.min_visib_fract",
                format!("{} is outside [0, 1]", self.min_visib_fract),
            ));
        }
        Ok(())
    }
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
    /// The object's mask in the crop (`S × S`, row-major): the three-stream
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

/// The crop of instance `index` of `frame` with every visible pixel that
/// has depth (however few); `None` when the instance has no mask or an
/// empty one.
pub fn crop_sample(
    frame: &Frame,
    index: usize,
    class: usize,
    config: &PoseCropConfig,
) -> Result<Option<PoseSample>, DatasetError> {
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

/// How inference samples are stacked.
#[derive(Debug, Clone, Copy)]
pub struct InputSpec {
    /// Points per sample (without `adaptive`).
    pub num_points: usize,
    /// Points by box size (the three-stream rule, [`AdaptivePoints`]).
    pub adaptive: Option<AdaptivePoints>,
    /// Build the mask tensor (networks that read it).
    pub with_mask: bool,
}

/// Stacks `samples` (crops of side `crop_size`) into one network input:
/// ImageNet-normalised crops, masks (with `spec.with_mask`), and per
/// sample its own draw of points ([`choose_wrapped`], repeated cyclically
/// up to the batch's largest count).
pub fn stack_inputs(
    samples: &[&PoseSample],
    crop_size: usize,
    spec: InputSpec,
    rng: &mut StdRng,
    device: &Device,
) -> DensePoseInput {
    let s = crop_size;
    let points_of = |sample: &PoseSample| match &spec.adaptive {
        Some(a) => a.points_for(sample.box_area_px),
        None => spec.num_points,
    };
    let n = samples.iter().map(|s| points_of(s)).max().unwrap_or(0);
    let b = samples.len();
    let mut mask = Vec::with_capacity(if spec.with_mask { b * s * s } else { 0 });
    let mut image = Vec::with_capacity(b * 3 * s * s);
    let mut points = Vec::with_capacity(b * n * 3);
    let mut choose = Vec::with_capacity(b * n);
    let mut obj = Vec::with_capacity(b);
    for sample in samples {
        extend_imagenet_planes(&mut image, &sample.rgb);
        if spec.with_mask {
            mask.extend(sample.mask.iter().map(|&v| f32::from(u8::from(v))));
        }
        let own = choose_wrapped(sample.pixels.len(), points_of(sample), rng);
        for k in (0..n).map(|j| own[j % own.len()]) {
            points.extend(sample.cloud[k]);
            choose.push(i64::from(sample.pixels[k]));
        }
        obj.push(sample.class as i64);
    }
    DensePoseInput {
        image: Tensor::from_data(TensorData::new(image, [b, 3, s, s]), device),
        mask: spec
            .with_mask
            .then(|| Tensor::from_data(TensorData::new(mask, [b, 1, s, s]), device)),
        points: Tensor::from_data(TensorData::new(points, [b, n, 3]), device),
        choose: Tensor::from_data(TensorData::new(choose, [b, n]), device),
        obj: Tensor::from_data(TensorData::new(obj, [b]), device),
    }
}
