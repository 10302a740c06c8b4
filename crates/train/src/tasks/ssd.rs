//! Training and running the SSD300 detector ([`posekit_models::Ssd300`],
//! seed 000 §3.1), with tiled detection of large frames and the crop
//! tracker ([`tiling`]).
//!
//! Samples are 300×300 windows of BOP frames at their own scale, as the
//! UAV system detects 300×300 tiles of its frames: a frame of exactly that
//! size is one window; a larger one gives a random window per training
//! batch and, in evaluation, the tiles of a [`TileGrid`] (48 px least
//! overlap); a frame smaller than 300 in either direction, or any frame
//! with `resize_frames`, is resized to 300×300 as torchvision's SSD does
//! (not keeping the aspect ratio). A window's targets are the boxes whose
//! centre lies inside it, clipped to it. Targets are the
//! instances' visible boxes ([`GtInfo::bbox_visib`]); one class per object,
//! except that look-alike pairs of the dataset's catalog (the generator's
//! mug and cup: one texture, one differs by a part) share one detection
//! class by default, because the UAV system resolves them with its RGB-D
//! classifier after detection (seed-000-spec §1.1, stage 3).
//!
//! Validation and [`evaluate_detections`] report AP at IoU 0.5 per class
//! and its mean ([`posekit_metrics::DetectionEvaluator`]); ground-truth
//! boxes smaller than `difficult_below` of the input area are "difficult"
//! (neither missed nor matched), the issue's "objects covering at least 2%
//! of a tile".

pub mod tiling;

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use image::RgbImage;
use image::imageops::{FilterType, resize};
use posekit_data::bop::{BopDataset, Frame, GtInfo};
use posekit_geometry::boxes::{BBox, Detection, TileGrid};
use posekit_metrics::{DetectionEvaluator, DetectionReport, GroundTruthBox};
use posekit_models::ssd::{
    BoxCoder, DefaultBoxConfig, DefaultBoxes, MatchConfig, PostprocessConfig, Ssd300, Ssd300Config,
    match_priors, postprocess,
};
use posekit_nn::losses::MultiboxLossConfig;
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::trainer::{Stage, TrainTask, host_values};

/// SSD300's input side, pixels.
pub const INPUT_SIZE: usize = 300;

/// How BOP frames become detection samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectionDataConfig {
    /// Instances with fewer visible pixels (in the frame) are no targets.
    /// \[EXT\]: 30.
    pub min_visible_pixels: u64,
    /// Targets narrower or lower than this in the 300×300 input are
    /// dropped. \[EXT\]: 3 px, below SSD300's smallest default box by far.
    pub min_box_side: f64,
    /// Look-alike pairs of the catalog share one detection class. \[EXT\]:
    /// on; the UAV system tells them apart with its classifier.
    pub merge_look_alikes: bool,
    /// Ground truth whose box covers less than this share of the input is
    /// "difficult" in evaluation. The target counts objects of at
    /// least 2 % of a tile.
    pub difficult_below: f64,
    /// Resize every frame to 300×300 instead of taking windows at the
    /// frame's scale.
    pub resize_frames: bool,
}

impl Default for DetectionDataConfig {
    fn default() -> Self {
        Self {
            min_visible_pixels: 30,
            min_box_side: 3.0,
            merge_look_alikes: true,
            difficult_below: 0.02,
            resize_frames: false,
        }
    }
}

impl DetectionDataConfig {
    /// Checks the value ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(TrainError::Config {
                field: format!("data.{field}"),
                reason,
            })
        };
        if !(self.min_box_side.is_finite() && self.min_box_side >= 0.0) {
            return bad(
                "min_box_side",
                format!("{} must be a non-negative number", self.min_box_side),
            );
        }
        if !(0.0..1.0).contains(&self.difficult_below) {
            return bad(
                "difficult_below",
                format!("{} must be in [0, 1)", self.difficult_below),
            );
        }
        Ok(())
    }
}

/// Detection classes: class `k ≥ 1` is `names[k - 1]` and covers the object
/// ids that map to it (0 is the background).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionClasses {
    /// Object id → class (1-based).
    pub class_of: BTreeMap<u32, usize>,
    /// Display name of each class.
    pub names: Vec<String>,
}

impl DetectionClasses {
    /// One class per object of the dataset, look-alikes merged into their
    /// twin's class when `merge_look_alikes` (named `twin/object`).
    pub fn for_dataset(ds: &BopDataset, merge_look_alikes: bool) -> Result<Self> {
        let catalog = ds.catalog()?.unwrap_or_default();
        let merged: BTreeMap<u32, u32> = if merge_look_alikes {
            catalog
                .look_alikes
                .iter()
                .map(|l| (l.object, l.twin))
                .collect()
        } else {
            BTreeMap::new()
        };
        let mut class_of = BTreeMap::new();
        let mut names: Vec<String> = Vec::new();
        for &id in ds.models_info().keys() {
            if merged.contains_key(&id) {
                continue;
            }
            names.push(catalog.name(id));
            class_of.insert(id, names.len());
        }
        for (&object, &twin) in &merged {
            if let Some(&k) = class_of.get(&twin) {
                class_of.insert(object, k);
                names[k - 1] = format!("{}/{}", names[k - 1], catalog.name(object));
            }
        }
        Ok(Self { class_of, names })
    }

    /// Classes including the background.
    pub fn num_classes(&self) -> usize {
        self.names.len() + 1
    }

    /// The visible boxes (frame pixels) and classes of `frame`'s instances
    /// of these classes whose box covers at least `min_area` pixels².
    pub fn frame_objects(&self, frame: &Frame, min_area: f64) -> Vec<(BBox, usize)> {
        (0..frame.instances.len())
            .filter_map(|i| {
                let class = *self.class_of.get(&frame.instances[i].obj_id)?;
                let (b, _) = visible_box(frame, i)?;
                (b.area() >= min_area).then_some((b, class))
            })
            .collect()
    }
}

/// One frame (at its own scale, or resized to 300×300), with its targets.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionSample {
    /// RGB, row-major `height × width × 3`.
    pub rgb: Vec<u8>,
    /// Width, pixels (at least 300).
    pub width: usize,
    /// Height, pixels (at least 300).
    pub height: usize,
    /// Targets in the sample's pixels (class ≥ 1; `difficult` is set per
    /// window).
    pub targets: Vec<GroundTruthBox>,
    /// Scene and image id.
    pub source: (u32, u32),
}

/// Detection samples of one split.
#[derive(Debug, Clone, Default)]
pub struct DetectionDataset {
    /// The samples.
    pub samples: Vec<DetectionSample>,
}

/// The visible box of instance `index` of `frame` (`[x, y, x + w, y + h]`
/// from BOP's `bbox_visib`) and its visible pixel count.
pub fn visible_box(frame: &Frame, index: usize) -> Option<(BBox, u64)> {
    let inst = &frame.instances[index];
    let info = match &inst.info {
        Some(info) => info.clone(),
        None => {
            let full = inst.mask.as_ref().or(inst.mask_visib.as_ref())?;
            let visib = inst.mask_visib.as_ref()?;
            GtInfo::from_masks(full, visib, &frame.depth.data)
        }
    };
    let [x, y, w, h] = info.bbox_visib;
    (w > 0 && h > 0).then(|| {
        (
            BBox {
                x1: x as f64,
                y1: y as f64,
                x2: (x + w) as f64,
                y2: (y + h) as f64,
            },
            info.px_count_visib,
        )
    })
}

/// `image` resized to the detector's input (bilinear; unchanged when it is
/// already that size) as `S × S × 3` bytes.
pub fn input_rgb(image: &RgbImage) -> Vec<u8> {
    let s = INPUT_SIZE as u32;
    if image.width() == s && image.height() == s {
        image.as_raw().clone()
    } else {
        resize(image, s, s, FilterType::Triangle).into_raw()
    }
}

/// One 300×300 window of a sample: its pixels and targets.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectionWindow {
    /// RGB, row-major `300 × 300 × 3`.
    pub rgb: Vec<u8>,
    /// Boxes whose centre lies inside the window, clipped to it, in window
    /// pixels; those under `difficult_below` of the window are difficult.
    pub targets: Vec<GroundTruthBox>,
}

impl DetectionSample {
    /// The sample of `frame`: instances of `classes` with enough visible
    /// pixels; the frame at its own scale unless it is smaller than 300
    /// in a direction or `resize_frames` is set.
    pub fn from_frame(
        frame: &Frame,
        classes: &DetectionClasses,
        config: &DetectionDataConfig,
    ) -> Self {
        let (fw, fh) = (frame.rgb.width() as usize, frame.rgb.height() as usize);
        let resized = config.resize_frames || fw < INPUT_SIZE || fh < INPUT_SIZE;
        let (sx, sy, width, height, rgb) = if resized {
            (
                INPUT_SIZE as f64 / fw as f64,
                INPUT_SIZE as f64 / fh as f64,
                INPUT_SIZE,
                INPUT_SIZE,
                input_rgb(&frame.rgb),
            )
        } else {
            (1.0, 1.0, fw, fh, frame.rgb.as_raw().clone())
        };
        let targets = (0..frame.instances.len())
            .filter_map(|i| {
                let class_id = *classes.class_of.get(&frame.instances[i].obj_id)?;
                let (b, visible) = visible_box(frame, i)?;
                (visible >= config.min_visible_pixels).then_some(GroundTruthBox {
                    bbox: b.scale(sx, sy),
                    class_id,
                    difficult: false,
                })
            })
            .collect();
        Self {
            rgb,
            width,
            height,
            targets,
            source: (frame.scene_id, frame.im_id),
        }
    }

    /// The corner of the window at `(x0, y0)` clamped so the window lies
    /// inside the sample.
    fn clamp_corner(&self, x0: usize, y0: usize) -> (usize, usize) {
        (
            x0.min(self.width.saturating_sub(INPUT_SIZE)),
            y0.min(self.height.saturating_sub(INPUT_SIZE)),
        )
    }

    /// The targets of the window at `(x0, y0)` (see [`Self::window`]).
    pub fn window_targets(
        &self,
        x0: usize,
        y0: usize,
        config: &DetectionDataConfig,
    ) -> Vec<GroundTruthBox> {
        let s = INPUT_SIZE as f64;
        let (x0, y0) = self.clamp_corner(x0, y0);
        let (fx, fy) = (x0 as f64, y0 as f64);
        self.targets
            .iter()
            .filter_map(|t| {
                let (cx, cy) = t.bbox.center();
                if cx < fx || cy < fy || cx >= fx + s || cy >= fy + s {
                    return None;
                }
                let bbox = t.bbox.translate(-fx, -fy).clip(s, s);
                (bbox.width() >= config.min_box_side && bbox.height() >= config.min_box_side).then(
                    || GroundTruthBox {
                        bbox,
                        class_id: t.class_id,
                        difficult: bbox.area() < config.difficult_below * s * s,
                    },
                )
            })
            .collect()
    }

    /// The 300×300 window with top-left corner `(x0, y0)` (clamped so the
    /// window lies inside the sample; a sample smaller than the window, or
    /// with fewer bytes than its size says, is padded with black).
    pub fn window(&self, x0: usize, y0: usize, config: &DetectionDataConfig) -> DetectionWindow {
        let s = INPUT_SIZE;
        let (cx0, cy0) = self.clamp_corner(x0, y0);
        let mut rgb = vec![0u8; s * s * 3];
        let cols = s.min(self.width - cx0);
        for y in 0..s.min(self.height - cy0) {
            let from = ((cy0 + y) * self.width + cx0) * 3;
            if let Some(src) = self.rgb.get(from..from + cols * 3) {
                rgb[y * s * 3..(y * s + cols) * 3].copy_from_slice(src);
            }
        }
        DetectionWindow {
            rgb,
            targets: self.window_targets(x0, y0, config),
        }
    }

    /// The top-left corners of [`Self::tiles`].
    fn tile_corners(&self) -> Vec<(usize, usize)> {
        match TileGrid::new(
            self.width,
            self.height,
            INPUT_SIZE,
            INPUT_SIZE,
            tiling::DEFAULT_MIN_OVERLAP,
        ) {
            Ok(grid) => grid.tiles().iter().map(|t| (t.x0, t.y0)).collect(),
            // Sizes are at least 300 by construction.
            Err(_) => vec![(0, 0)],
        }
    }

    /// The evaluation windows: the tiles of a grid with at least
    /// [`tiling::DEFAULT_MIN_OVERLAP`] px overlap (one window for a 300×300
    /// sample).
    pub fn tiles(&self, config: &DetectionDataConfig) -> Vec<DetectionWindow> {
        self.tile_corners()
            .into_iter()
            .map(|(x, y)| self.window(x, y, config))
            .collect()
    }
}

impl DetectionDataset {
    /// Every frame of a BOP split.
    pub fn from_bop(
        root: &Path,
        split: &str,
        classes: &DetectionClasses,
        config: &DetectionDataConfig,
    ) -> Result<Self> {
        config.validate()?;
        let ds = BopDataset::open(root)?;
        let mut samples = Vec::new();
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                let frame = scene.load_frame(im)?;
                samples.push(DetectionSample::from_frame(&frame, classes, config));
            }
        }
        if samples.iter().all(|s| s.targets.is_empty()) {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: format!(
                    "no instance of the {} classes has {} visible pixels",
                    classes.names.len(),
                    config.min_visible_pixels
                ),
            });
        }
        Ok(Self { samples })
    }

    /// Ground-truth boxes of the evaluation windows, not counting
    /// difficult ones.
    pub fn objects(&self, config: &DetectionDataConfig) -> usize {
        self.samples
            .iter()
            .flat_map(|s| {
                s.tile_corners()
                    .into_iter()
                    .flat_map(move |(x, y)| s.window_targets(x, y, config))
            })
            .filter(|t| !t.difficult)
            .count()
    }
}

/// Photometric and mirror augmentation of training frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectionAugment {
    /// Mirror left–right with probability ½.
    pub flip: bool,
    /// Colour gain from `1 ± brightness`.
    pub brightness: f32,
    /// Contrast about the image mean from `1 ± contrast`.
    pub contrast: f32,
}

impl Default for DetectionAugment {
    fn default() -> Self {
        Self {
            flip: true,
            brightness: 0.2,
            contrast: 0.2,
        }
    }
}

/// A training batch.
#[derive(Debug, Clone)]
pub struct SsdBatch {
    /// `[B, 3, 300, 300]` in `[0, 1]`.
    pub images: Tensor<4>,
    /// Encoded offsets of each prior's match `[B, P, 4]`.
    pub offsets: Tensor<3>,
    /// Class of each prior `[B, P]`, 0 = background.
    pub labels: Tensor<2, Int>,
}

/// Windows as `[B, 3, 300, 300]` values in `[0, 1]`, mirrored and
/// colour-jittered by `jitter[i] = (flip, gain, contrast)` when given.
fn image_tensor(
    windows: &[&[u8]],
    jitter: Option<&[(bool, f32, f32)]>,
    device: &Device,
) -> Tensor<4> {
    let s = INPUT_SIZE;
    let mut out = Vec::with_capacity(windows.len() * 3 * s * s);
    for (i, rgb) in windows.iter().enumerate() {
        let (flip, gain, contrast) = jitter.map_or((false, 1.0, 1.0), |j| j[i]);
        let mean = if contrast != 1.0 {
            rgb.iter().map(|&v| v as f32).sum::<f32>() / (rgb.len() as f32 * 255.0)
        } else {
            0.0
        };
        for c in 0..3 {
            for y in 0..s {
                for x in 0..s {
                    let sx = if flip { s - 1 - x } else { x };
                    let v = rgb[(y * s + sx) * 3 + c] as f32 / 255.0;
                    let v = ((v - mean) * contrast + mean) * gain;
                    out.push(v.clamp(0.0, 1.0));
                }
            }
        }
    }
    Tensor::from_data(TensorData::new(out, [windows.len(), 3, s, s]), device)
}

/// Builds a training batch: one random window per sample (the whole
/// sample when it is 300×300), mirrored and colour-jittered with
/// `augment`, and the matched targets of every prior.
#[allow(clippy::too_many_arguments)]
pub fn make_batch(
    data: &DetectionDataset,
    indices: &[usize],
    priors: &DefaultBoxes,
    matching: &MatchConfig,
    config: &DetectionDataConfig,
    augment: Option<&DetectionAugment>,
    rng: &mut StdRng,
    device: &Device,
) -> Result<SsdBatch> {
    let s = INPUT_SIZE;
    let mut windows = Vec::with_capacity(indices.len());
    let mut jitter = Vec::with_capacity(indices.len());
    for &i in indices {
        let sample = &data.samples[i];
        let x0 = rng.random_range(0..=sample.width.saturating_sub(s));
        let y0 = rng.random_range(0..=sample.height.saturating_sub(s));
        windows.push(sample.window(x0, y0, config));
        jitter.push(match augment {
            None => (false, 1.0, 1.0),
            Some(a) => {
                let flip = a.flip && rng.random_bool(0.5);
                let mut draw = |r: f32| {
                    if r > 0.0 {
                        1.0 + rng.random_range(-r..=r)
                    } else {
                        1.0
                    }
                };
                let gain = draw(a.brightness);
                (flip, gain, draw(a.contrast))
            }
        });
    }
    let coder = BoxCoder::default();
    let p = priors.len();
    let mut offsets: Vec<f32> = Vec::with_capacity(indices.len() * p * 4);
    let mut labels: Vec<i64> = Vec::with_capacity(indices.len() * p);
    for (k, w) in windows.iter().enumerate() {
        let flip = jitter[k].0;
        let targets: Vec<(BBox, usize)> = w
            .targets
            .iter()
            .map(|t| {
                let b = t.bbox;
                let b = if flip {
                    BBox {
                        x1: s as f64 - b.x2,
                        x2: s as f64 - b.x1,
                        ..b
                    }
                } else {
                    b
                };
                (b, t.class_id)
            })
            .collect();
        let m = match_priors(priors, &targets, matching, &coder).map_err(|e| {
            let (scene, im) = data.samples[indices[k]].source;
            TrainError::Config {
                field: format!("sample (scene {scene}, image {im})"),
                reason: e.to_string(),
            }
        })?;
        offsets.extend(m.offsets.iter().flatten());
        labels.extend(m.labels);
    }
    let b = indices.len();
    let rgb: Vec<&[u8]> = windows.iter().map(|w| w.rgb.as_slice()).collect();
    Ok(SsdBatch {
        images: image_tensor(&rgb, Some(&jitter), device),
        offsets: Tensor::from_data(TensorData::new(offsets, [b, p, 4]), device),
        labels: Tensor::from_data(TensorData::new(labels, [b, p]), device),
    })
}

/// The default boxes of a 300×300 input for the box shapes `boxes`.
pub fn ssd300_priors(boxes: &DefaultBoxConfig) -> Result<DefaultBoxes> {
    DefaultBoxes::generate(
        boxes,
        [INPUT_SIZE, INPUT_SIZE],
        &DefaultBoxes::ssd300_feature_sizes(),
    )
    .map_err(|e| TrainError::Config {
        field: "model.default_boxes".into(),
        reason: e.to_string(),
    })
}

/// Detections of a batch of 300×300 images `[B, 3, 300, 300]` in `[0, 1]`,
/// in input pixels.
pub fn detect_batch(
    model: &Ssd300,
    images: Tensor<4>,
    priors: &DefaultBoxes,
    post: &PostprocessConfig,
) -> Result<Vec<Vec<Detection>>> {
    let b = images.dims()[0];
    let out = model.forward(images);
    let c = model.num_classes;
    let reg: Vec<f32> = host_values(out.bbox_regression.into_data(), "SSD box offsets")?;
    let cls: Vec<f32> = host_values(out.cls_logits.into_data(), "SSD class logits")?;
    let p = priors.len();
    (0..b)
        .map(|i| {
            postprocess(
                &reg[i * p * 4..(i + 1) * p * 4],
                &cls[i * p * c..(i + 1) * p * c],
                c,
                priors,
                &BoxCoder::default(),
                post,
            )
            .map_err(|e| TrainError::Config {
                field: "model".into(),
                reason: e.to_string(),
            })
        })
        .collect()
}

/// AP at IoU 0.5 of `model` on the evaluation windows of `data`
/// ([`DetectionSample::tiles`]), in batches of `batch_size`.
pub fn evaluate_detections(
    model: &Ssd300,
    data: &DetectionDataset,
    config: &DetectionDataConfig,
    priors: &DefaultBoxes,
    post: &PostprocessConfig,
    batch_size: usize,
    device: &Device,
) -> Result<DetectionReport> {
    let metric_err = |e: posekit_metrics::MetricsError| TrainError::Config {
        field: "evaluation".into(),
        reason: e.to_string(),
    };
    let mut ev = DetectionEvaluator::new(model.num_classes, 0.5).map_err(metric_err)?;
    // Windows are cut a batch at a time, not all at once.
    let corners: Vec<(&DetectionSample, (usize, usize))> = data
        .samples
        .iter()
        .flat_map(|s| s.tile_corners().into_iter().map(move |c| (s, c)))
        .collect();
    for chunk in corners.chunks(batch_size.max(1)) {
        let windows: Vec<DetectionWindow> = chunk
            .iter()
            .map(|(s, (x, y))| s.window(*x, *y, config))
            .collect();
        let rgb: Vec<&[u8]> = windows.iter().map(|w| w.rgb.as_slice()).collect();
        let dets = detect_batch(model, image_tensor(&rgb, None, device), priors, post)?;
        for (w, d) in windows.iter().zip(dets) {
            ev.update(&d, &w.targets).map_err(metric_err)?;
        }
    }
    let mut report = ev.compute();
    // The background has no ground truth; drop its empty slot.
    if !report.per_class.is_empty() {
        report.per_class.remove(0);
    }
    Ok(report)
}

/// SSD300's [`TrainTask`].
#[derive(Debug, Clone)]
pub struct SsdTask {
    /// Training frames.
    pub train: DetectionDataset,
    /// How windows and targets are made.
    pub data: DetectionDataConfig,
    /// Validation frames (may be empty).
    pub valid: DetectionDataset,
    /// Default boxes of the network.
    pub priors: DefaultBoxes,
    /// Prior matching.
    pub matching: MatchConfig,
    /// Loss settings.
    pub loss: SsdLossSettings,
    /// Validation post-processing.
    pub postprocess: PostprocessConfig,
    /// Augmentation (`None` = off).
    pub augment: Option<DetectionAugment>,
}

/// Settings of the multibox loss and the matching.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SsdLossSettings {
    /// IoU for a prior to match a ground truth. \[BACKGROUND\] SSD: 0.5.
    pub match_iou: f64,
    /// Hard negatives per positive. \[BACKGROUND\] SSD: 3.
    pub neg_pos_ratio: usize,
    /// Weight of the localisation term. \[BACKGROUND\] SSD: 1.
    pub alpha: f64,
}

impl SsdLossSettings {
    /// Checks the value ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(TrainError::Config {
                field: format!("loss.{field}"),
                reason,
            })
        };
        if !(self.match_iou > 0.0 && self.match_iou <= 1.0) {
            return bad("match_iou", format!("{} must be in (0, 1]", self.match_iou));
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return bad(
                "alpha",
                format!("{} must be finite and non-negative", self.alpha),
            );
        }
        Ok(())
    }
}

/// Checks post-processing settings.
pub fn validate_postprocess(p: &PostprocessConfig) -> Result<()> {
    let bad = |field: &str, reason: String| {
        Err(TrainError::Config {
            field: format!("postprocess.{field}"),
            reason,
        })
    };
    if !(p.score_threshold.is_finite() && (0.0..1.0).contains(&p.score_threshold)) {
        return bad(
            "score_threshold",
            format!("{} must be in [0, 1)", p.score_threshold),
        );
    }
    if !(p.nms_threshold.is_finite() && (0.0..=1.0).contains(&p.nms_threshold)) {
        return bad(
            "nms_threshold",
            format!("{} must be in [0, 1]", p.nms_threshold),
        );
    }
    if p.topk_candidates == 0 || p.max_detections == 0 {
        return bad(
            "topk_candidates",
            "topk_candidates and max_detections must be positive".into(),
        );
    }
    Ok(())
}

impl Default for SsdLossSettings {
    fn default() -> Self {
        Self {
            match_iou: 0.5,
            neg_pos_ratio: 3,
            alpha: 1.0,
        }
    }
}

/// Windows per forward pass in evaluation.
const EVAL_BATCH: usize = 8;

/// Name of the validation metric (mean AP at IoU 0.5).
pub const MAP_METRIC: &str = "map50";

impl TrainTask for SsdTask {
    type Model = Ssd300;
    type Batch = SsdBatch;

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
        make_batch(
            &self.train,
            indices,
            &self.priors,
            &self.matching,
            &self.data,
            self.augment.as_ref(),
            rng,
            device,
        )
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        let out = model.forward(batch.images);
        let loss = MultiboxLossConfig::new()
            .with_neg_pos_ratio(self.loss.neg_pos_ratio)
            .with_alpha(self.loss.alpha)
            .init();
        match loss.forward(
            out.bbox_regression,
            out.cls_logits,
            batch.offsets,
            batch.labels,
        ) {
            Ok(l) => l.loss,
            // Shapes are the task's own (a batch of its priors); a failure
            // here is a bug, reported as a non-finite loss the trainer
            // counts and stops on rather than a panic.
            Err(e) => {
                eprintln!("warning: SSD loss: {e}");
                Tensor::from_floats([f32::NAN], &model.backbone.scale_weight.device())
            }
        }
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
        let r = evaluate_detections(
            model,
            &self.valid,
            &self.data,
            &self.priors,
            &self.postprocess,
            EVAL_BATCH,
            device,
        )?;
        // No object to score (every box difficult): NaN, which the trainer
        // leaves out of the logs with a warning, rather than a made-up 0.
        Ok(BTreeMap::from([(
            MAP_METRIC.to_string(),
            r.mean_ap.unwrap_or(f64::NAN),
        )]))
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((MAP_METRIC, true))
    }
}

/// The architecture fields of [`Ssd300Config`] a run sets (the classes come
/// from the dataset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SsdArch {
    /// Width divisor of the whole network. \[EXT\]: 1 = SSD300.
    pub width_divisor: usize,
    /// Batch norm after every convolution. \[EXT\]: off in SSD300.
    pub batch_norm: bool,
}

impl Default for SsdArch {
    fn default() -> Self {
        Self {
            width_divisor: 1,
            batch_norm: false,
        }
    }
}

impl SsdArch {
    /// The network's config for `num_classes` (background included).
    pub fn model_config(&self, num_classes: usize) -> Result<Ssd300Config> {
        if !(1..=64).contains(&self.width_divisor) || 64 % self.width_divisor != 0 {
            return Err(TrainError::Config {
                field: "model.width_divisor".into(),
                reason: format!(
                    "{} must divide 64 (1, 2, 4, 8, 16, 32 or 64)",
                    self.width_divisor
                ),
            });
        }
        Ok(Ssd300Config::new(num_classes)
            .with_width_divisor(self.width_divisor)
            .with_batch_norm(self.batch_norm))
    }
}

/// Everything an SSD run is configured by (the run's `config.json` task
/// section; settable from a JSON or TOML file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SsdRun {
    /// Architecture.
    pub model: SsdArch,
    /// Samples and targets.
    pub data: DetectionDataConfig,
    /// Loss and matching.
    pub loss: SsdLossSettings,
    /// Augmentation of training frames (`null` = off).
    pub augment: Option<DetectionAugment>,
    /// Post-processing of validation and prediction.
    pub postprocess: PostprocessConfig,
    /// Optimisation.
    pub train: crate::trainer::TrainConfig,
    /// BOP split to train on.
    pub train_split: String,
    /// BOP split that selects the best checkpoint (`""` = none).
    pub valid_split: String,
}

impl Default for SsdRun {
    /// SSD300 at full width. \[VAGUE\] in the paper (no SSD schedule,
    /// seed-000-spec §5); torchvision's reference recipe trains with SGD
    /// (lr 2e-3, batch 32); posekit's loop uses Adam at 1e-4 (\[EXT\]).
    fn default() -> Self {
        Self {
            model: SsdArch::default(),
            data: DetectionDataConfig::default(),
            loss: SsdLossSettings::default(),
            augment: Some(DetectionAugment::default()),
            postprocess: PostprocessConfig::default(),
            train: crate::trainer::TrainConfig {
                epochs: 60,
                batch_size: 32,
                learning_rate: 1e-4,
                ..Default::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
        }
    }
}

impl SsdRun {
    /// The CPU-budget run of `cargo run --example train_ssd` (\[EXT\]): the
    /// network at width/8 with batch norm (it trains from scratch), batch
    /// 8, Adam 2e-3 with a cosine decay over 24 epochs (the example's 1 000
    /// frames: about 10 minutes on 2 cores, release build).
    pub fn cpu_tiny() -> Self {
        Self {
            model: SsdArch {
                width_divisor: 8,
                batch_norm: true,
            },
            train: crate::trainer::TrainConfig {
                epochs: 24,
                batch_size: 8,
                learning_rate: 2e-3,
                lr_schedule: crate::trainer::LrSchedule::Cosine,
                min_lr_factor: 0.05,
                ..Default::default()
            },
            ..Self::default()
        }
    }

    /// Trains on the BOP dataset at `data` into `run` (see
    /// [`crate::Trainer::fit`] for `resume`).
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<SsdRunResult> {
        self.data.validate()?;
        self.loss.validate()?;
        validate_postprocess(&self.postprocess)?;
        let ds = BopDataset::open(data)?;
        let classes = DetectionClasses::for_dataset(&ds, self.data.merge_look_alikes)?;
        let config = self.model.model_config(classes.num_classes())?;
        let train = DetectionDataset::from_bop(data, &self.train_split, &classes, &self.data)?;
        let valid = if self.valid_split.is_empty() {
            DetectionDataset::default()
        } else {
            DetectionDataset::from_bop(data, &self.valid_split, &classes, &self.data)?
        };
        let task = SsdTask {
            priors: ssd300_priors(&config.default_boxes)?,
            matching: MatchConfig {
                iou_threshold: self.loss.match_iou,
                ..MatchConfig::default()
            },
            loss: self.loss.clone(),
            postprocess: self.postprocess,
            augment: self.augment.clone(),
            data: self.data.clone(),
            train,
            valid,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let model = config.init(&device);
        let saved = SavedTask {
            model: self.model.clone(),
            data: self.data.clone(),
            postprocess: self.postprocess,
            classes: classes.clone(),
        };
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, model, task_json, resume)?;
        Ok(SsdRunResult {
            classes,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
        })
    }
}

/// The task section of an SSD run's `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct SavedTask {
    model: SsdArch,
    data: DetectionDataConfig,
    postprocess: PostprocessConfig,
    classes: DetectionClasses,
}

/// A finished SSD run.
#[derive(Debug)]
pub struct SsdRunResult {
    /// The classes.
    pub classes: DetectionClasses,
    /// History.
    pub state: crate::history::TrainState,
    /// Training frames.
    pub train_samples: usize,
    /// Validation frames.
    pub valid_samples: usize,
}

/// A trained SSD300 loaded from a run directory.
#[derive(Debug)]
pub struct TrainedSsd {
    /// The network (best checkpoint, or the latest without validation).
    pub model: Ssd300,
    /// Its classes.
    pub classes: DetectionClasses,
    /// Post-processing.
    pub postprocess: PostprocessConfig,
    /// How the run made its samples.
    pub data: DetectionDataConfig,
    /// Default boxes.
    pub priors: DefaultBoxes,
    device: Device,
}

impl TrainedSsd {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask = dir.read_task("an ssd300")?;
        let config = task.model.model_config(task.classes.num_classes())?;
        let model = dir.load_best_model(config.init(device))?;
        Self::new(model, task.classes, task.data, task.postprocess, device)
    }

    /// A detector from a network built or loaded elsewhere (for example a
    /// torchvision checkpoint through
    /// [`TorchWeights::load_torch`](posekit_nn::weights::TorchWeights::load_torch))
    /// on `device`.
    ///
    /// # Errors
    /// Classes that do not fit the network's outputs.
    pub fn new(
        model: Ssd300,
        classes: DetectionClasses,
        data: DetectionDataConfig,
        postprocess: PostprocessConfig,
        device: &Device,
    ) -> Result<Self> {
        validate_postprocess(&postprocess)?;
        let k = classes.names.len();
        if let Some((obj, class)) = classes.class_of.iter().find(|(_, c)| !(1..=k).contains(*c)) {
            return Err(TrainError::Config {
                field: "classes".into(),
                reason: format!("object {obj} maps to class {class}, outside 1..={k}"),
            });
        }
        if let Some(empty) = (1..=k).find(|c| !classes.class_of.values().any(|v| v == c)) {
            return Err(TrainError::Config {
                field: "classes".into(),
                reason: format!("class {empty} ({}) has no object", classes.names[empty - 1]),
            });
        }
        if classes.num_classes() != model.num_classes {
            return Err(TrainError::Config {
                field: "classes".into(),
                reason: format!(
                    "{} classes and the background, but the network has {} outputs",
                    classes.names.len(),
                    model.num_classes
                ),
            });
        }
        let boxes = DefaultBoxConfig::ssd300();
        let heads: Vec<usize> = model
            .head
            .regression
            .iter()
            .map(|conv| conv.weight.dims()[0] / 4)
            .collect();
        if heads != boxes.boxes_per_cell() {
            return Err(TrainError::Config {
                field: "model".into(),
                reason: format!(
                    "the network predicts {heads:?} boxes per cell; SSD300's default boxes are {:?}",
                    boxes.boxes_per_cell()
                ),
            });
        }
        let priors = ssd300_priors(&boxes)?;
        Ok(Self {
            model,
            classes,
            postprocess,
            data,
            priors,
            device: device.clone(),
        })
    }

    /// The frames of a BOP split as this run makes them.
    pub fn samples(&self, data: &Path, split: &str) -> Result<DetectionDataset> {
        DetectionDataset::from_bop(data, split, &self.classes, &self.data)
    }

    /// AP at IoU 0.5 on a BOP split.
    pub fn evaluate_split(&self, data: &Path, split: &str) -> Result<DetectionReport> {
        evaluate_detections(
            &self.model,
            &self.samples(data, split)?,
            &self.data,
            &self.priors,
            &self.postprocess,
            EVAL_BATCH,
            &self.device,
        )
    }
}

impl tiling::Detector for TrainedSsd {
    /// Each image resized to 300×300, detected in one batch, boxes mapped
    /// back to the image's pixels.
    fn detect(&self, images: &[RgbImage]) -> Result<Vec<Vec<Detection>>> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let rgb: Vec<Vec<u8>> = images.iter().map(input_rgb).collect();
        let refs: Vec<&[u8]> = rgb.iter().map(Vec::as_slice).collect();
        let dets = detect_batch(
            &self.model,
            image_tensor(&refs, None, &self.device),
            &self.priors,
            &self.postprocess,
        )?;
        Ok(images
            .iter()
            .zip(dets)
            .map(|(im, d)| {
                let sx = im.width() as f64 / INPUT_SIZE as f64;
                let sy = im.height() as f64 / INPUT_SIZE as f64;
                d.into_iter()
                    .map(|d| Detection {
                        bbox: d.bbox.scale(sx, sy),
                        ..d
                    })
                    .collect()
            })
            .collect())
    }
}

/// One detection of a BOP frame in COCO's result style (`bbox` is
/// `[x, y, width, height]` in frame pixels), with the BOP scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameDetection {
    /// BOP scene id.
    pub scene_id: u32,
    /// BOP image id within the scene (COCO's `image_id`).
    pub image_id: u32,
    /// The class's object id (the lowest of a merged class).
    pub category_id: u32,
    /// The class's name.
    pub category: String,
    /// `[x, y, width, height]`, pixels.
    pub bbox: [f64; 4],
    /// Confidence.
    pub score: f64,
}

impl TrainedSsd {
    /// Detections of a frame of any size in its pixels: tile by tile
    /// ([`tiling::detect_tiled`]) when it is larger than 300×300 (and the
    /// run did not resize frames), else resized to 300×300.
    pub fn detect_frame(
        &self,
        image: &RgbImage,
        tiling: &tiling::TilingConfig,
    ) -> Result<Vec<Detection>> {
        let s = INPUT_SIZE as u32;
        if !self.data.resize_frames && image.width() >= s && image.height() >= s {
            Ok(tiling::detect_tiled(self, image, tiling)?.detections)
        } else {
            use tiling::Detector;
            Ok(self
                .detect(std::slice::from_ref(image))?
                .pop()
                .unwrap_or_default())
        }
    }

    /// Object id of each class (the lowest that maps to it).
    pub fn class_object_ids(&self) -> Vec<u32> {
        let mut ids = vec![u32::MAX; self.classes.names.len()];
        for (&obj, &k) in &self.classes.class_of {
            ids[k - 1] = ids[k - 1].min(obj);
        }
        ids
    }

    /// Detections of every frame of a BOP split.
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        tiling: &tiling::TilingConfig,
    ) -> Result<Vec<FrameDetection>> {
        let ds = BopDataset::open(data)?;
        let ids = self.class_object_ids();
        let mut out = Vec::new();
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                let frame = scene.load_frame(im)?;
                for d in self.detect_frame(&frame.rgb, tiling)? {
                    // Classes come from the network's own outputs (1 …).
                    let k = d.class_id.wrapping_sub(1);
                    let Some(&category_id) = ids.get(k) else {
                        continue;
                    };
                    out.push(FrameDetection {
                        scene_id,
                        image_id: im,
                        category_id,
                        category: self.classes.names[k].clone(),
                        bbox: [d.bbox.x1, d.bbox.y1, d.bbox.width(), d.bbox.height()],
                        score: d.score,
                    });
                }
            }
        }
        Ok(out)
    }
}

/// Writes detections as a JSON array (atomically).
pub fn write_detections_json(path: &Path, detections: &[FrameDetection]) -> Result<()> {
    let text = serde_json::to_string_pretty(detections).map_err(|e| TrainError::Config {
        field: "detections".into(),
        reason: e.to_string(),
    })?;
    crate::run_dir::write_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn sample(width: usize, height: usize, targets: Vec<(BBox, usize)>) -> DetectionSample {
        DetectionSample {
            rgb: (0..width * height * 3).map(|i| (i % 251) as u8).collect(),
            width,
            height,
            targets: targets
                .into_iter()
                .map(|(bbox, class_id)| GroundTruthBox {
                    bbox,
                    class_id,
                    difficult: false,
                })
                .collect(),
            source: (0, 0),
        }
    }

    fn bx(x1: f64, y1: f64, x2: f64, y2: f64) -> BBox {
        BBox::new(x1, y1, x2, y2).unwrap()
    }

    #[test]
    fn windows_keep_boxes_whose_centre_is_inside_clipped_and_mark_small_ones() {
        let s = sample(
            640,
            480,
            vec![
                // Centre (130, 130): in the window at (100, 100), cut at x 100.
                (bx(80.0, 100.0, 180.0, 160.0), 1),
                // Centre (85, 85): outside.
                (bx(70.0, 70.0, 100.0, 100.0), 2),
                // 30 × 30 = 900 px² < 2 % of 90 000: difficult.
                (bx(300.0, 300.0, 330.0, 330.0), 3),
            ],
        );
        let config = DetectionDataConfig::default();
        let w = s.window(100, 100, &config);
        assert_eq!(w.rgb.len(), 300 * 300 * 3);
        // Window pixel (0, 0) is sample pixel (100, 100).
        assert_eq!(w.rgb[0], ((100 * 640 + 100) * 3 % 251) as u8);
        let got: Vec<([f64; 4], usize, bool)> = w
            .targets
            .iter()
            .map(|t| (t.bbox.to_array(), t.class_id, t.difficult))
            .collect();
        assert_eq!(
            got,
            [
                ([0.0, 0.0, 80.0, 60.0], 1, false),
                ([200.0, 200.0, 230.0, 230.0], 3, true)
            ]
        );
        // Corners beyond the sample are clamped: the window ends at 640.
        let far = s.window(500, 400, &config);
        assert_eq!(far.rgb[0], ((180 * 640 + 340) * 3 % 251) as u8);
        // Evaluation tiles of 640×480: 3 × 2 (48 px least overlap).
        assert_eq!(s.tiles(&config).len(), 6);
        assert_eq!(sample(300, 300, vec![]).tiles(&config).len(), 1);
        // A sample smaller than the window is padded with black.
        let small = sample(100, 50, vec![]).window(0, 0, &config);
        assert_eq!(
            small.rgb[(49 * 300 + 99) * 3],
            ((49 * 100 + 99) * 3 % 251) as u8
        );
        assert_eq!(small.rgb[(49 * 300 + 100) * 3], 0);
        assert_eq!(small.rgb[(50 * 300) * 3], 0);
    }

    #[test]
    fn out_of_range_settings_are_config_errors() {
        let loss = SsdLossSettings {
            alpha: -1.0,
            ..SsdLossSettings::default()
        };
        let e = loss.validate().unwrap_err().to_string();
        assert!(e.contains("loss.alpha"), "{e}");
        let iou = SsdLossSettings {
            match_iou: 0.0,
            ..SsdLossSettings::default()
        };
        assert!(
            iou.validate()
                .unwrap_err()
                .to_string()
                .contains("loss.match_iou")
        );
        let post = PostprocessConfig {
            nms_threshold: f64::NAN,
            ..PostprocessConfig::default()
        };
        let e = validate_postprocess(&post).unwrap_err().to_string();
        assert!(e.contains("postprocess.nms_threshold"), "{e}");
        let arch = SsdArch {
            width_divisor: 3,
            batch_norm: false,
        };
        let e = arch.model_config(7).unwrap_err().to_string();
        assert!(
            e.contains("model.width_divisor") && e.contains("must divide 64"),
            "{e}"
        );
        // Classes that do not fit the network or name no object.
        let d = Device::flex();
        let classes = |class_of: Vec<(u32, usize)>| DetectionClasses {
            class_of: class_of.into_iter().collect(),
            names: vec!["a".into(), "b".into()],
        };
        let new = |c| {
            TrainedSsd::new(
                Ssd300Config::new(3).with_width_divisor(32).init(&d),
                c,
                DetectionDataConfig::default(),
                PostprocessConfig::default(),
                &d,
            )
        };
        assert!(new(classes(vec![(1, 1), (2, 2)])).is_ok());
        let e = new(classes(vec![(1, 1)])).unwrap_err().to_string();
        assert!(e.contains("class 2 (b) has no object"), "{e}");
        let e = new(classes(vec![(1, 1), (2, 3)])).unwrap_err().to_string();
        assert!(e.contains("object 2 maps to class 3"), "{e}");
        let three = DetectionClasses {
            class_of: [(1, 1), (2, 2), (3, 3)].into_iter().collect(),
            names: vec!["a".into(), "b".into(), "c".into()],
        };
        let e = new(three).unwrap_err().to_string();
        assert!(e.contains("the network has 3 outputs"), "{e}");
    }

    #[test]
    fn batches_match_mirrored_targets_and_are_reproducible() {
        let s = sample(300, 300, vec![(bx(10.0, 100.0, 70.0, 160.0), 2)]);
        let data = DetectionDataset {
            samples: vec![s.clone(), s],
        };
        let config = Ssd300Config::new(3);
        let priors = ssd300_priors(&config.default_boxes).unwrap();
        let d = Device::flex();
        let augment = DetectionAugment {
            flip: true,
            brightness: 0.0,
            contrast: 0.0,
        };
        let run = |seed| {
            let mut rng = StdRng::seed_from_u64(seed);
            make_batch(
                &data,
                &[0, 1],
                &priors,
                &MatchConfig::default(),
                &DetectionDataConfig::default(),
                Some(&augment),
                &mut rng,
                &d,
            )
            .unwrap()
        };
        let b = run(7);
        assert_eq!(b.images.dims(), [2, 3, 300, 300]);
        assert_eq!(b.labels.dims(), [2, 8732]);
        let labels: Vec<i64> = host_values(b.labels.clone().into_data(), "labels").unwrap();
        let images: Vec<f32> = host_values(b.images.clone().into_data(), "images").unwrap();
        // Each image's positives are the priors of its (maybe mirrored) box:
        // the box centre is x 40, or 260 mirrored.
        let mut flipped = 0;
        for i in 0..2 {
            let pos: Vec<usize> = (0..8732).filter(|&a| labels[i * 8732 + a] == 2).collect();
            assert!(!pos.is_empty());
            let cx =
                pos.iter().map(|&a| priors.boxes[a].center().0).sum::<f64>() / pos.len() as f64;
            let mirrored = cx > 150.0;
            assert!(
                (cx - if mirrored { 260.0 } else { 40.0 }).abs() < 15.0,
                "{cx}"
            );
            // The pixels agree: pixel (0, 0) is sample pixel (299, 0) mirrored.
            let want = if mirrored { 299 * 3 % 251 } else { 0 } as f32 / 255.0;
            assert!((images[i * 3 * 90000] - want).abs() < 1e-6);
            flipped += mirrored as usize;
        }
        assert!(labels.iter().all(|&l| l == 0 || l == 2));
        // Same seed, same batch; the mirror draws differ across seeds.
        let again: Vec<i64> = host_values(run(7).labels.into_data(), "labels").unwrap();
        assert_eq!(again, labels);
        let flips: usize = (0..16)
            .map(|seed| {
                let l: Vec<i64> = host_values(run(seed).labels.into_data(), "labels").unwrap();
                let pos = (0..8732).filter(|&a| l[a] == 2);
                let cx: Vec<f64> = pos.map(|a| priors.boxes[a].center().0).collect();
                (cx.iter().sum::<f64>() / cx.len() as f64 > 150.0) as usize
            })
            .sum();
        assert!(flips > 0 && flips < 16, "{flips} of 16 mirrored");
        let _ = flipped;
    }

    #[test]
    fn look_alikes_share_a_class_when_merged() {
        let dir = tempfile::tempdir().unwrap();
        let generator =
            posekit_data::synth::SyntheticGenerator::new(posekit_data::synth::SynthConfig {
                scenes: 1,
                frames_per_scene: 1,
                width: 64,
                height: 48,
                ..Default::default()
            })
            .unwrap();
        generator.write_bop(dir.path(), "train").unwrap();
        let ds = BopDataset::open(dir.path()).unwrap();
        let merged = DetectionClasses::for_dataset(&ds, true).unwrap();
        let separate = DetectionClasses::for_dataset(&ds, false).unwrap();
        let pair = generator.look_alikes()[0];
        assert_eq!(separate.names.len(), 7);
        assert_eq!(merged.names.len(), 6);
        assert_eq!(merged.class_of[&pair.object], merged.class_of[&pair.twin]);
        assert_ne!(
            separate.class_of[&pair.object],
            separate.class_of[&pair.twin]
        );
        let k = merged.class_of[&pair.twin];
        assert_eq!(merged.names[k - 1], "cup/mug");
        assert_eq!(merged.num_classes(), 7);
    }
}
