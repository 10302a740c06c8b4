use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_data::bop::{BopDataset, Frame};
use posekit_geometry::boxes::{BBox, TileGrid};
use posekit_metrics::GroundTruthBox;
use posekit_models::ssd::{BoxCoder, DefaultBoxes, MatchConfig, match_priors};
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use posekit_models::ConfigError;
use posekit_models::ssd::{DetectionClasses, INPUT_SIZE, image_tensor, input_rgb};

use crate::error::{Result, TrainError};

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
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        if !(self.min_box_side.is_finite() && self.min_box_side >= 0.0) {
            return Err(ConfigError::new(
                "data.min_box_side",
                format!("{} must be a non-negative number", self.min_box_side),
            ));
        }
        if !(0.0..1.0).contains(&self.difficult_below) {
            return Err(ConfigError::new(
                "data.difficult_below",
                format!("{} must be in [0, 1)", self.difficult_below),
            ));
        }
        Ok(())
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
                let (b, visible) = frame.visible_box(i)?;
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
    pub(super) fn tile_corners(&self) -> Vec<(usize, usize)> {
        match TileGrid::new(
            self.width,
            self.height,
            INPUT_SIZE,
            INPUT_SIZE,
            posekit_models::ssd::tiling::DEFAULT_MIN_OVERLAP,
        ) {
            Ok(grid) => grid.tiles().iter().map(|t| (t.x0, t.y0)).collect(),
            // Sizes are at least 300 by construction.
            Err(_) => vec![(0, 0)],
        }
    }

    /// The evaluation windows: the tiles of a grid with at least
    /// [`posekit_models::ssd::tiling::DEFAULT_MIN_OVERLAP`] px overlap (one window for a 300×300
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
