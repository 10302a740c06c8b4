//! Training and evaluating the SSD300 detector ([`posekit_models::Ssd300`],
//! the UAV-system paper); running it, tiled detection of large frames and
//! the crop tracker are [`posekit_models::ssd`]'s.
//!
//! Samples are 300×300 windows of BOP frames at their own scale, as the
//! UAV system detects 300×300 tiles of its frames: a frame of exactly that
//! size is one window; a larger one gives a random window per training
//! batch and, in evaluation, the tiles of a [`TileGrid`](posekit_geometry::boxes::TileGrid) (48 px least
//! overlap); a frame smaller than 300 in either direction, or any frame
//! with `resize_frames`, is resized to 300×300 as torchvision's SSD does
//! (not keeping the aspect ratio). A window's targets are the boxes whose
//! centre lies inside it, clipped to it. Targets are the
//! instances' visible boxes ([`GtInfo::bbox_visib`](posekit_data::bop::GtInfo::bbox_visib)); one class per object,
//! except that look-alike pairs of the dataset's catalog (the generator's
//! mug and cup: one texture, one differs by a part) share one detection
//! class by default, because the UAV system resolves them with its RGB-D
//! classifier after detection (the UAV-system paper, stage 3).
//!
//! Validation and [`evaluate_detections`] report AP at IoU 0.5 per class
//! and its mean ([`posekit_metrics::DetectionEvaluator`]); ground-truth
//! boxes smaller than `difficult_below` of the input area are "difficult"
//! (neither missed nor matched), the issue's "objects covering at least 2%
//! of a tile".

mod data;
mod eval;

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Tensor};
use posekit_data::bop::BopDataset;
use posekit_metrics::DetectionReport;
use posekit_models::ConfigError;
use posekit_models::ssd::tiling::TilingConfig;
use posekit_models::ssd::{
    DefaultBoxes, MatchConfig, PostprocessConfig, Ssd300, Trained as Detector, ssd300_priors,
};
use posekit_nn::losses::MultiboxLossConfig;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::tasks::common::has_split;
use crate::trainer::{Stage, TrainTask};
pub use data::{
    DetectionAugment, DetectionDataConfig, DetectionDataset, DetectionSample, DetectionWindow,
    SsdBatch, make_batch,
};
pub use eval::evaluate_detections;
/// The settings of a run that running the network needs too.
pub use posekit_models::ssd::{DetectionClasses, SsdArch};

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
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        if !(self.match_iou > 0.0 && self.match_iou <= 1.0) {
            return Err(ConfigError::new(
                "loss.match_iou",
                format!("{} must be in (0, 1]", self.match_iou),
            ));
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return Err(ConfigError::new(
                "loss.alpha",
                format!("{} must be finite and non-negative", self.alpha),
            ));
        }
        Ok(())
    }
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
                crate::progress::note(format_args!("warning: SSD loss: {e}"));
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
    /// BOP split that selects the best checkpoint
    /// (none when empty or absent from the dataset: [`super::common::has_split`]).
    pub valid_split: String,
}

impl Default for SsdRun {
    /// SSD300 at full width. \[VAGUE\] in the paper (no SSD schedule,
    /// the UAV-system paper); torchvision's reference recipe trains with SGD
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
        self.postprocess
            .validate()
            .map_err(|e| e.within("postprocess"))?;
        let ds = BopDataset::open(data)?;
        let classes = DetectionClasses::for_dataset(&ds, self.data.merge_look_alikes)?;
        let config = self.model.model_config(classes.num_classes())?;
        let train = DetectionDataset::from_bop(data, &self.train_split, &classes, &self.data)?;
        let valid = if has_split(data, &self.valid_split) {
            DetectionDataset::from_bop(data, &self.valid_split, &classes, &self.data)?
        } else {
            DetectionDataset::default()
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

/// A trained SSD300 loaded from a run directory: the detector
/// ([`posekit_models::ssd::Trained`]) and how the run made its samples
/// (for evaluating it on a BOP split as it trained).
#[derive(Debug)]
pub struct TrainedSsd {
    /// The network, its classes and post-processing.
    pub detector: Detector,
    /// How the run made its samples.
    pub data: DetectionDataConfig,
}

/// The part of the task section that evaluation adds to the detector's.
#[derive(Debug, Clone, Deserialize)]
struct SavedData {
    data: DetectionDataConfig,
}

impl TrainedSsd {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        let detector = Detector::load(run, device)?;
        let saved: SavedData = crate::RunDir::open(run)?.read_task("an ssd300")?;
        Ok(Self {
            detector,
            data: saved.data,
        })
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
        let detector = Detector::new(model, classes, data.resize_frames, postprocess, device)?;
        Ok(Self { detector, data })
    }

    /// The frames of a BOP split as this run makes them.
    pub fn samples(&self, data: &Path, split: &str) -> Result<DetectionDataset> {
        DetectionDataset::from_bop(data, split, &self.detector.classes, &self.data)
    }

    /// AP at IoU 0.5 on a BOP split.
    pub fn evaluate_split(&self, data: &Path, split: &str) -> Result<DetectionReport> {
        let d = &self.detector;
        evaluate_detections(
            &d.model,
            &self.samples(data, split)?,
            &self.data,
            &d.priors,
            &d.postprocess,
            EVAL_BATCH,
            d.device(),
        )
    }

    /// Detections of every frame of a BOP split.
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        tiling: &TilingConfig,
    ) -> Result<Vec<FrameDetection>> {
        let ds = BopDataset::open(data)?;
        let classes = &self.detector.classes;
        let ids = classes.object_ids();
        let mut out = Vec::new();
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                let frame = scene.load_frame(im)?;
                for d in self.detector.detect_frame(&frame.rgb, tiling)? {
                    // Classes come from the network's own outputs (1 …).
                    let k = d.class_id.wrapping_sub(1);
                    let Some(&category_id) = ids.get(k) else {
                        continue;
                    };
                    out.push(FrameDetection {
                        scene_id,
                        image_id: im,
                        category_id,
                        category: classes.names[k].clone(),
                        bbox: [d.bbox.x1, d.bbox.y1, d.bbox.width(), d.bbox.height()],
                        score: d.score,
                    });
                }
            }
        }
        Ok(out)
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

/// Writes detections as a JSON array (atomically).
pub fn write_detections_json(path: &Path, detections: &[FrameDetection]) -> Result<()> {
    let text = serde_json::to_string_pretty(detections).map_err(|e| TrainError::Config {
        field: "detections".into(),
        reason: e.to_string(),
    })?;
    crate::files::write_atomic(path, text.as_bytes())
}

#[cfg(test)]
mod tests;
