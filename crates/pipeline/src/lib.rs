//! # posekit-pipeline
//!
//! The UAV vision system of "Vision-based UAV system for object pose
//! estimation" (see `docs/papers.md`): one stateful pipeline that runs the
//! stage the measured distance calls for on every RGB-D frame.
//!
//! - **Detect** (beyond `track_within_m`, \[PAPER\] 3 m): the detector over
//!   the whole frame, tile by tile ([`detect_tiled`]).
//! - **Track** (from 3 m to 1 m): the detector in a window twice the last
//!   box ([`CropTracker`]).
//! - **Segment** (within `segment_within_m`, \[PAPER\] 1 m): the RGB-D
//!   segmentation, each object a connected region of one class; the RGB-D
//!   classifier on the regions of look-alike objects (same texture, other
//!   geometry) corrects their class; the pose network estimates and refines
//!   the pose of every region it knows.
//!
//! [`stages`] holds the switching rules (hysteresis, lost target).
//! [`Pipeline`] does the hand-offs: the detection that triggers the switch
//! starts the track, whose `max_misses` follows `stages.lost_after`; when
//! segmentation loses the target, the track restarts from the box of the
//! target's last region.
//!
//! Each stage is a trait ([`FrameDetector`], [`Segmenter`],
//! [`LookAlikeClassifier`], [`PoseEstimator`]) that posekit's trained
//! networks implement (`posekit_models`' SSD300, two-branch U-Net, RGB-D
//! classifier and DenseFusion `Trained` runs), so a stage can be swapped
//! for another model, or for an oracle in a test.
//!
//! **Which object is the target.** \[VAGUE\] in the paper ("how a target is
//! chosen among several detections"). With [`PipelineConfig::target`] set,
//! the target is the most confident detection of that object's detector
//! class, and in segmentation the region of that object (after the
//! classifier) that overlaps the last box most. Without it, the most
//! confident detection of any class starts the track, and segmentation
//! follows the region that overlaps the last box most.
//!
//! **Distance.** \[PAPER\] "the RGB-D camera also acts as a depth sensor":
//! the `range_quantile` of the valid depths in the target's box (Detect,
//! Track) or under its mask (Segment). A low quantile reads the object's
//! near surface, not the background behind a thin or hollow object that
//! fills little of its box.

pub mod annotate;
pub mod error;
pub mod estimate;
mod font;
pub mod overlay;
pub mod stages;
#[cfg(test)]
mod tests;

use std::collections::BTreeMap;
use std::path::Path;
use std::time::Instant;

use burn::tensor::Device;
use image::RgbImage;
use posekit_data::image_io::Mask;
use posekit_geometry::boxes::{BBox, Detection};
use serde::{Deserialize, Serialize};

use posekit_models::ConfigError;
use posekit_models::dense_pose::{NoPose, PoseEstimate, RgbdView};
use posekit_models::densefusion::DenseFusionArch;
use posekit_models::ssd::tiling::{
    CropTracker, Detector, TilingConfig, TrackState, TrackerConfig, detect_tiled,
};
use posekit_models::{DenseFusion, RgbdUnet};

pub use error::{PipelineError, Result};

/// A trained SSD300 run.
pub type TrainedSsd = posekit_models::ssd::Trained;
/// A trained two-branch U-Net run.
pub type TrainedRgbdUnet = posekit_models::segmentation::Trained<RgbdUnet>;
/// A trained RGB-D classifier run.
pub type TrainedClassifier = posekit_models::rgbd_classifier::Trained;
/// A trained DenseFusion run.
pub type TrainedDenseFusion = posekit_models::dense_pose::Trained<DenseFusion>;

pub use stages::{
    PipelineStage, StageMachine, StageObservation, StageRules, StageSwitch, SwitchReason,
};

/// The detector of the Detect and Track stages.
pub trait FrameDetector: Detector {
    /// Detections of a whole frame in its pixels. By default tile by tile.
    fn detect_frame(&self, image: &RgbImage, tiling: &TilingConfig) -> Result<Vec<Detection>> {
        Ok(detect_tiled(self, image, tiling)?.detections)
    }

    /// The detector class (as in [`Detection::class_id`]) of object
    /// `obj_id`, or `None` when it does not detect that object.
    fn class_of_object(&self, obj_id: u32) -> Option<usize>;
}

/// The segmentation stage.
pub trait Segmenter {
    /// The object id of every pixel of `view` (0 = background), row-major
    /// at the view's size.
    fn segment(&self, view: &RgbdView<'_>, device: &Device) -> Result<Vec<u32>>;

    /// Objects it labels as another (merged look-alikes): object → the id
    /// it writes for it. None by default.
    fn aliases(&self) -> BTreeMap<u32, u32> {
        BTreeMap::new()
    }
}

/// The classifier that tells look-alike objects apart.
pub trait LookAlikeClassifier {
    /// The objects it tells apart.
    fn objects(&self) -> &[u32];

    /// The object shown under each mask of `view` and its probability, or
    /// `None` where a region is too small to classify.
    fn classify(
        &self,
        view: &RgbdView<'_>,
        masks: &[&Mask],
        device: &Device,
    ) -> Result<Vec<Option<(u32, f64)>>>;
}

/// The pose stage.
pub trait PoseEstimator {
    /// The objects it estimates.
    fn objects(&self) -> &[u32];

    /// The pose of each `(mask, obj_id)` query in `view`, or why there is
    /// none.
    fn estimate(
        &self,
        view: &RgbdView<'_>,
        queries: &[(&Mask, u32)],
        device: &Device,
    ) -> Result<Vec<std::result::Result<PoseEstimate, NoPose>>>;
}

impl FrameDetector for TrainedSsd {
    fn detect_frame(&self, image: &RgbImage, tiling: &TilingConfig) -> Result<Vec<Detection>> {
        Ok(TrainedSsd::detect_frame(self, image, tiling)?)
    }

    fn class_of_object(&self, obj_id: u32) -> Option<usize> {
        self.classes.class_of.get(&obj_id).copied()
    }
}

impl Segmenter for TrainedRgbdUnet {
    fn segment(&self, view: &RgbdView<'_>, device: &Device) -> Result<Vec<u32>> {
        Ok(self.object_map(&view.frame(Vec::new()), device)?)
    }

    fn aliases(&self) -> BTreeMap<u32, u32> {
        self.aliases.clone()
    }
}

impl LookAlikeClassifier for TrainedClassifier {
    fn objects(&self) -> &[u32] {
        &self.class_ids
    }

    fn classify(
        &self,
        view: &RgbdView<'_>,
        masks: &[&Mask],
        device: &Device,
    ) -> Result<Vec<Option<(u32, f64)>>> {
        Ok(self.classify_masks(view, masks, device)?)
    }
}

impl PoseEstimator for TrainedDenseFusion {
    fn objects(&self) -> &[u32] {
        &self.class_ids
    }

    fn estimate(
        &self,
        view: &RgbdView<'_>,
        queries: &[(&Mask, u32)],
        device: &Device,
    ) -> Result<Vec<std::result::Result<PoseEstimate, NoPose>>> {
        Ok(self.estimate_masks(view, queries, device)?)
    }
}

/// Settings of [`Pipeline`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PipelineConfig {
    /// When the stages switch.
    pub stages: StageRules,
    /// Tiles of the Detect stage.
    pub tiling: TilingConfig,
    /// The crop tracker. Its `max_misses` is replaced by
    /// `stages.lost_after`, so the track ends on the frame the pipeline
    /// falls back to detection.
    pub tracker: TrackerConfig,
    /// The target's object id. \[VAGUE\]; `None`: the most confident
    /// detection of any class.
    pub target: Option<u32>,
    /// Least score of a detection that counts as the target in the Detect
    /// stage. \[EXT\] 0.5.
    pub min_detection_score: f64,
    /// The quantile of the depths in the target's box or mask that is its
    /// distance. \[EXT\] 0.25.
    pub range_quantile: f64,
    /// Fewest pixels of a segmented region. \[EXT\] 400 (a 20 px square).
    pub min_region_pixels: usize,
    /// Estimate the pose of every region the pose network knows, not only
    /// the target's. \[PAPER\] the pose of the target goes back to the
    /// UAV; default off.
    pub pose_all_objects: bool,
    /// Objects whose regions the classifier re-labels (look-alikes). Its
    /// answer is taken only when it is one of these too. \[PAPER\] "objects
    /// with the same texture but different geometry"; empty: the
    /// classifier never runs.
    pub look_alikes: Vec<u32>,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        Self {
            stages: StageRules::default(),
            tiling: TilingConfig::default(),
            tracker: TrackerConfig::default(),
            target: None,
            min_detection_score: 0.5,
            range_quantile: 0.25,
            min_region_pixels: 400,
            pose_all_objects: false,
            look_alikes: Vec::new(),
        }
    }
}

impl PipelineConfig {
    /// Checks the value ranges.
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        self.stages.validate()?;

        if !(0.0..=1.0).contains(&self.min_detection_score) {
            return Err(ConfigError::new(
                "pipeline.min_detection_score",
                format!("{} must be in [0, 1]", self.min_detection_score),
            ));
        }
        if !(0.0..=1.0).contains(&self.range_quantile) {
            return Err(ConfigError::new(
                "pipeline.range_quantile",
                format!("{} must be in [0, 1]", self.range_quantile),
            ));
        }
        if self.min_region_pixels == 0 {
            return Err(ConfigError::new(
                "pipeline.min_region_pixels",
                "must be at least 1",
            ));
        }
        if !(self.tracker.expand.is_finite() && self.tracker.expand >= 1.0) {
            return Err(ConfigError::new(
                "pipeline.tracker.expand",
                format!("{} must be at least 1", self.tracker.expand),
            ));
        }
        Ok(())
    }
}

/// The networks of the pipeline.
pub struct PipelineModels {
    /// Detect and Track.
    pub detector: Box<dyn FrameDetector>,
    /// Segment.
    pub segmenter: Box<dyn Segmenter>,
    /// Look-alike correction (optional).
    pub classifier: Option<Box<dyn LookAlikeClassifier>>,
    /// Pose.
    pub pose: Box<dyn PoseEstimator>,
}

impl std::fmt::Debug for PipelineModels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PipelineModels")
            .field("classifier", &self.classifier.is_some())
            .finish_non_exhaustive()
    }
}

impl PipelineModels {
    /// Loads the trained networks from their run directories: SSD300,
    /// RGB-D U-Net, RGB-D classifier (optional) and DenseFusion.
    pub fn load(
        ssd: &Path,
        segmenter: &Path,
        classifier: Option<&Path>,
        pose: &Path,
        device: &Device,
    ) -> Result<Self> {
        Ok(Self {
            detector: Box::new(TrainedSsd::load(ssd, device)?),
            segmenter: Box::new(TrainedRgbdUnet::load(segmenter, device)?),
            classifier: match classifier {
                Some(p) => Some(Box::new(TrainedClassifier::load(p, device)?)),
                None => None,
            },
            pose: Box::new(TrainedDenseFusion::load_as::<DenseFusionArch>(
                pose, device,
            )?),
        })
    }
}

/// Wall time of each stage on a frame, milliseconds (`None`: it did not
/// run).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageLatency {
    /// Tiled detection.
    pub detect_ms: Option<f64>,
    /// Tracking.
    pub track_ms: Option<f64>,
    /// Segmentation and region extraction.
    pub segment_ms: Option<f64>,
    /// Look-alike classification.
    pub classify_ms: Option<f64>,
    /// Pose estimation and refinement.
    pub pose_ms: Option<f64>,
    /// The whole frame.
    pub total_ms: f64,
}

/// A segmented object of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct SegmentedObject {
    /// The object (after the classifier).
    pub obj_id: u32,
    /// The object the segmentation labelled it as.
    pub segmented_as: u32,
    /// The classifier's probability for `obj_id`, where it ran.
    pub class_probability: Option<f64>,
    /// Its pixels.
    pub mask: Mask,
    /// Its bounding box, pixels.
    pub bbox: BBox,
    /// Its pose, or why there is none; `None` when the pose network does
    /// not know the object.
    pub pose: Option<std::result::Result<PoseEstimate, NoPose>>,
}

/// What the pipeline found on one frame.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameResult {
    /// Frames processed before this one.
    pub index: usize,
    /// The stage that ran.
    pub stage: PipelineStage,
    /// Boxes: the detections of at least `min_detection_score` (Detect) or
    /// the tracked box (Track).
    pub detections: Vec<Detection>,
    /// The target's box, if found.
    pub target_box: Option<BBox>,
    /// The target's region in `objects` (Segment).
    pub target_object: Option<usize>,
    /// The measured distance to the target, metres.
    pub distance_m: Option<f64>,
    /// The segmented objects (Segment).
    pub objects: Vec<SegmentedObject>,
    /// The stage change this frame caused (effective from the next frame).
    pub switch: Option<StageSwitch>,
    /// Wall time per stage.
    pub latency: StageLatency,
}

impl FrameResult {
    /// The target's segmented object, if any.
    pub fn target(&self) -> Option<&SegmentedObject> {
        self.target_object.and_then(|i| self.objects.get(i))
    }
}

/// The stateful per-frame pipeline.
#[derive(Debug)]
pub struct Pipeline {
    models: PipelineModels,
    config: PipelineConfig,
    machine: StageMachine,
    tracker: Option<CropTracker>,
    /// The target's last box, as a detection of its detector class.
    last: Option<Detection>,
    frames: usize,
    device: Device,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

impl Pipeline {
    /// A pipeline in the Detect stage.
    ///
    /// # Errors
    /// Invalid settings; a target the detector does not detect, or one the
    /// segmentation labels as another object with no classifier (or
    /// `look_alikes` entry) to tell it apart.
    pub fn new(models: PipelineModels, config: PipelineConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        if let Some(t) = config.target {
            if models.detector.class_of_object(t).is_none() {
                return Err(ConfigError::new(
                    "pipeline.target",
                    format!("the detector does not detect object {t}"),
                )
                .into());
            }
            if let Some(shown) = models.segmenter.aliases().get(&t)
                && (models.classifier.is_none()
                    || !config.look_alikes.contains(&t)
                    || !config.look_alikes.contains(shown))
            {
                return Err(ConfigError::new(
                    "pipeline.target",
                    format!(
                        "the segmentation labels object {t} as object {shown}: \
                     only the classifier, with both in look_alikes, can find it"
                    ),
                )
                .into());
            }
        }
        Ok(Self {
            machine: StageMachine::new(config.stages)?,
            models,
            config,
            tracker: None,
            last: None,
            frames: 0,
            device: device.clone(),
        })
    }

    /// The stage that runs on the next frame.
    pub fn stage(&self) -> PipelineStage {
        self.machine.stage()
    }

    /// The settings.
    pub fn config(&self) -> &PipelineConfig {
        &self.config
    }

    /// Back to the Detect stage with no target (a new approach).
    pub fn reset(&mut self) -> Result<()> {
        self.machine = StageMachine::new(self.config.stages)?;
        self.tracker = None;
        self.last = None;
        self.frames = 0;
        Ok(())
    }

    /// Runs the current stage on one frame and picks the stage for the
    /// next.
    ///
    /// # Errors
    /// A depth image of another size than the colour image, invalid
    /// intrinsics, or a failing stage.
    pub fn process(&mut self, view: &RgbdView<'_>) -> Result<FrameResult> {
        let start = Instant::now();
        let (w, h) = (view.rgb.width() as usize, view.rgb.height() as usize);
        if (view.depth.width, view.depth.height) != (w, h) {
            return Err(ConfigError::new(
                "depth",
                format!(
                    "{}×{} does not match the {w}×{h} colour image",
                    view.depth.width, view.depth.height
                ),
            )
            .into());
        }
        view.intrinsics
            .validate()
            .map_err(|e| ConfigError::new("intrinsics", e.to_string()))?;
        let scale = view.depth_scale.metres_per_unit;
        if !(scale.is_finite() && scale > 0.0) {
            return Err(ConfigError::new(
                "depth_scale",
                format!("{scale} metres per depth unit must be finite and positive"),
            )
            .into());
        }
        let stage = self.machine.stage();
        let mut out = FrameResult {
            index: self.frames,
            stage,
            detections: Vec::new(),
            target_box: None,
            target_object: None,
            distance_m: None,
            objects: Vec::new(),
            switch: None,
            latency: StageLatency::default(),
        };
        let found = match stage {
            PipelineStage::Detect => self.detect(view, &mut out)?,
            PipelineStage::Track => self.track(view, &mut out)?,
            PipelineStage::Segment => self.segment(view, &mut out)?,
        };
        if let Some(d) = found {
            self.last = Some(d);
            out.target_box = Some(d.bbox);
        }
        out.switch = self.machine.observe(StageObservation {
            found: found.is_some(),
            distance_m: out.distance_m,
        });
        if let Some(s) = out.switch {
            self.hand_over(s)?;
        }
        self.frames += 1;
        out.latency.total_ms = ms(start);
        Ok(out)
    }

    /// Starts or ends the track on a change of stage.
    fn hand_over(&mut self, switch: StageSwitch) -> Result<()> {
        use PipelineStage::{Detect, Segment, Track};
        match (switch.from, switch.to) {
            // The detection that triggered the switch, or the region
            // segmentation last saw, starts the track.
            (Detect | Segment, Track) => {
                let config = TrackerConfig {
                    max_misses: self.config.stages.lost_after,
                    ..self.config.tracker
                };
                self.tracker = match self.last {
                    Some(d) => Some(CropTracker::new(d, config)?),
                    None => None,
                };
            }
            (_, Detect) => {
                self.tracker = None;
                self.last = None;
            }
            _ => {}
        }
        Ok(())
    }

    /// The distance to the target from the depths of `pixels`.
    fn range(&self, view: &RgbdView<'_>, pixels: impl Iterator<Item = usize>) -> Option<f64> {
        let scale = view.depth_scale.metres_per_unit;
        let mut d: Vec<f64> = pixels
            .filter_map(|i| view.depth.data.get(i).copied())
            .filter(|&v| v > 0)
            .map(|v| f64::from(v) * scale)
            .collect();
        if d.is_empty() {
            return None;
        }
        let k = ((d.len() - 1) as f64 * self.config.range_quantile).round() as usize;
        Some(*d.select_nth_unstable_by(k, f64::total_cmp).1)
    }

    fn box_range(&self, view: &RgbdView<'_>, b: &BBox) -> Option<f64> {
        self.range(view, box_pixels(b, view.depth.width, view.depth.height))
    }

    fn target_class(&self) -> Option<usize> {
        match self.config.target {
            Some(t) => self.models.detector.class_of_object(t),
            None => self.last.map(|d| d.class_id),
        }
    }

    fn detect(&self, view: &RgbdView<'_>, out: &mut FrameResult) -> Result<Option<Detection>> {
        let t = Instant::now();
        let dets = self
            .models
            .detector
            .detect_frame(view.rgb, &self.config.tiling)?;
        out.latency.detect_ms = Some(ms(t));
        let class = self
            .config
            .target
            .and_then(|t| self.models.detector.class_of_object(t));
        let target = dets
            .iter()
            .filter(|d| d.score >= self.config.min_detection_score)
            .filter(|d| class.is_none_or(|c| d.class_id == c))
            .max_by(|a, b| a.score.total_cmp(&b.score))
            .copied();
        out.detections = dets
            .into_iter()
            .filter(|d| d.score >= self.config.min_detection_score)
            .collect();
        if let Some(d) = target {
            out.distance_m = self.box_range(view, &d.bbox);
        }
        Ok(target)
    }

    fn track(&mut self, view: &RgbdView<'_>, out: &mut FrameResult) -> Result<Option<Detection>> {
        let t = Instant::now();
        let Some(tracker) = self.tracker.as_mut() else {
            // Track without a track cannot happen through `hand_over`; a
            // miss makes the machine fall back to detection.
            out.latency.track_ms = Some(ms(t));
            return Ok(None);
        };
        let state = tracker.update(self.models.detector.as_ref(), view.rgb)?;
        out.latency.track_ms = Some(ms(t));
        Ok(match state {
            TrackState::Tracked(d) => {
                out.detections = vec![d];
                out.distance_m = self.box_range(view, &d.bbox);
                Some(d)
            }
            TrackState::Missed { .. } | TrackState::Lost { .. } => None,
        })
    }

    fn segment(&self, view: &RgbdView<'_>, out: &mut FrameResult) -> Result<Option<Detection>> {
        let (w, h) = (view.depth.width, view.depth.height);
        let t = Instant::now();
        let labels = self.models.segmenter.segment(view, &self.device)?;
        if labels.len() != w * h {
            return Err(PipelineError::Stage {
                stage: "segmentation",
                reason: format!("{} labels for a {w}×{h} frame", labels.len()),
            });
        }
        let mut objects = regions(&labels, w, h, self.config.min_region_pixels);
        out.latency.segment_ms = Some(ms(t));

        if let Some(classifier) = &self.models.classifier {
            let t = Instant::now();
            let asked: Vec<usize> = (0..objects.len())
                .filter(|&i| self.config.look_alikes.contains(&objects[i].segmented_as))
                .collect();
            if !asked.is_empty() {
                let masks: Vec<&Mask> = asked.iter().map(|&i| &objects[i].mask).collect();
                let answers = classifier.classify(view, &masks, &self.device)?;
                for (&i, answer) in asked.iter().zip(answers) {
                    if let Some((id, p)) = answer
                        && self.config.look_alikes.contains(&id)
                    {
                        objects[i].obj_id = id;
                        objects[i].class_probability = Some(p);
                    }
                }
                out.latency.classify_ms = Some(ms(t));
            }
        }

        // The target: the region of the target object (or of any object
        // without one) with the most pixels in the last box (a box that
        // caught only part of the object still picks the whole region),
        // then the largest.
        let last = self.last.map(|d| d.bbox);
        let overlaps: Vec<usize> = objects
            .iter()
            .map(|o| last.map_or(0, |b| pixels_in(&o.mask, &b)))
            .collect();
        let target = (0..objects.len())
            .filter(|&i| self.config.target.is_none_or(|t| objects[i].obj_id == t))
            .filter(|&i| self.config.target.is_some() || overlaps[i] > 0)
            .max_by_key(|&i| (overlaps[i], objects[i].mask.count()));
        let t = Instant::now();
        let known = self.models.pose.objects();
        let asked: Vec<usize> = (0..objects.len())
            .filter(|&i| self.config.pose_all_objects || target == Some(i))
            .filter(|&i| known.contains(&objects[i].obj_id))
            .collect();
        if !asked.is_empty() {
            let queries: Vec<(&Mask, u32)> = asked
                .iter()
                .map(|&i| (&objects[i].mask, objects[i].obj_id))
                .collect();
            let poses = self.models.pose.estimate(view, &queries, &self.device)?;
            for (&i, pose) in asked.iter().zip(poses) {
                objects[i].pose = Some(pose);
            }
            out.latency.pose_ms = Some(ms(t));
        }

        let found = match target {
            Some(i) => {
                let o = &objects[i];
                out.distance_m = self.range(
                    view,
                    o.mask.data.iter().enumerate().filter(|p| *p.1).map(|p| p.0),
                );
                out.target_object = Some(i);
                // The box the tracker restarts from, in the detector's
                // class of the object.
                let class = self
                    .models
                    .detector
                    .class_of_object(o.obj_id)
                    .or_else(|| self.target_class());
                class.map(|class_id| Detection {
                    bbox: o.bbox,
                    score: o.class_probability.unwrap_or(1.0),
                    class_id,
                })
            }
            None => None,
        };
        out.objects = objects;
        Ok(found)
    }
}

/// Row-major indices of the pixels of a `width × height` image that `b`
/// touches, clipped to the image.
fn box_pixels(b: &BBox, width: usize, height: usize) -> impl Iterator<Item = usize> {
    let c = b.clip(width as f64, height as f64);
    let (x0, x1) = (c.x1.floor() as usize, (c.x2.ceil() as usize).min(width));
    let (y0, y1) = (c.y1.floor() as usize, (c.y2.ceil() as usize).min(height));
    (y0..y1).flat_map(move |y| (x0..x1).map(move |x| y * width + x))
}

/// Pixels of `mask` inside `b`.
fn pixels_in(mask: &Mask, b: &BBox) -> usize {
    box_pixels(b, mask.width, mask.height)
        .filter(|&i| mask.data[i])
        .count()
}

/// The connected regions (4-neighbours) of each object id of `labels`
/// with at least `min_pixels` pixels, largest first
/// ([`posekit_data::targets::label_regions`]), as segmented objects with
/// no class probability or pose yet.
pub fn regions(
    labels: &[u32],
    width: usize,
    height: usize,
    min_pixels: usize,
) -> Vec<SegmentedObject> {
    posekit_data::targets::label_regions(labels, width, height, min_pixels)
        .into_iter()
        .map(|r| SegmentedObject {
            obj_id: r.obj_id,
            segmented_as: r.obj_id,
            class_probability: None,
            mask: r.mask,
            bbox: r.bbox,
            pose: None,
        })
        .collect()
}
