//! Training data, loss and inference of the keypoint-voting network
//! ([`posekit_models::KeypointVoting`], the keypoint-voting paper).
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
//! background; posekit sums over all pixels. λ₂ follows the
//! paper's schedule: from 1e-3, × 1.1 per epoch, up to 1e-2.
//!
//! **Inference** ([`estimate_poses`], a plain function on the network's
//! outputs): per class, the pixels whose arg-max is that class; fewer than
//! `min_mask_pixels` is "not found"; RANSAC voting per keypoint (PVNet's
//! defaults); EPnP (\[PAPER\], no refinement), or with `refine` a
//! Levenberg–Marquardt refinement weighted by each keypoint's vote
//! covariance (PVNet's uncertainty PnP, \[EXT\]).

mod data;
mod eval;
mod loss;

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Tensor};
use nalgebra::Point3;
use posekit_data::bop::{BopDataset, BopResult};
use posekit_models::{KeypointVoting, KeypointVotingConfig};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::common::{ClassWeighting, class_weights};
use crate::error::{Result, TrainError};
pub use crate::tasks::common::LossTermGradient;
use crate::tasks::common::has_split;
use crate::trainer::{LrSchedule, Stage, TrainConfig, TrainTask};
pub use data::{
    KeypointAugment, KeypointBatch, KeypointCrop, KeypointDataset, KeypointInputConfig,
    KeypointSample, KeypointSettings, SampleInstance, make_batch,
};
pub use eval::{KeypointReport, estimate_split, evaluate, evaluate_each, host_outputs};
pub use loss::{
    KeypointLoss, KeypointLossConfig, VectorLossReduction, keypoint_loss, loss_term_gradients,
};
pub use posekit_models::keypoint_voting::decode::{
    HostOutput, KeypointInference, KeypointPose, NotFound, estimate_poses,
};

/// The network's config for `data`'s objects and keypoints.
pub fn model_config(base: &KeypointVotingConfig, data: &KeypointDataset) -> KeypointVotingConfig {
    let mut c = base.clone();
    c.num_objects = data.class_ids.len();
    c.num_keypoints = data.num_keypoints();
    c
}

/// The validation metric that selects the best checkpoint by default:
/// ADD(-S) below 10 % of the diameter, fraction.
pub const ADD_METRIC: &str = "add_10";

/// Which validation figure selects a run's best checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum KeypointSelection {
    /// ADD(-S) below 10 % of the diameter (higher is better).
    #[default]
    Add10,
    /// The median keypoint error in pixels (lower is better): on a small
    /// validation split it moves in finer steps than a pass rate.
    MedianKeypointPx,
}

impl KeypointSelection {
    /// The metric's name and whether higher is better.
    pub fn metric(self) -> (&'static str, bool) {
        match self {
            KeypointSelection::Add10 => (ADD_METRIC, true),
            KeypointSelection::MedianKeypointPx => ("median_keypoint_px", false),
        }
    }
}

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
    /// The figure that selects the best checkpoint.
    pub selection: KeypointSelection,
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
        let mut m = BTreeMap::from([
            (ADD_METRIC.to_string(), r.add_10),
            ("proj_5px".to_string(), r.proj_5px),
            ("direction_cosine".to_string(), r.direction_cosine),
            ("mask_recall".to_string(), r.mask_recall),
            ("mask_precision".to_string(), r.mask_precision),
        ]);
        // NaN when nothing was found: left out rather than logged as such.
        if r.median_keypoint_px.is_finite() {
            m.insert("median_keypoint_px".to_string(), r.median_keypoint_px);
        }
        Ok(m)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some(self.selection.metric())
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
    /// Validation split
    /// (none when empty or absent from the dataset: [`super::common::has_split`]).
    pub valid_split: String,
    /// Objects (empty = every object of `models_info.json`).
    pub objects: Vec<u32>,
    /// The validation figure that selects the best checkpoint.
    pub selection: KeypointSelection,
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
            selection: KeypointSelection::Add10,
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

impl KeypointVotingRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_keypoint_voting` in LINEMOD's regime (one network per object,
    /// PVNet's protocol): trained on 128×128 crops around the object at the
    /// frame's own scale, turned by up to 30° and scaled by 0.8–1.2 about
    /// it, a quarter of them anywhere in the frame; tested on the whole
    /// 640×480 frame, voting over the class's largest region; the best
    /// epoch by the median keypoint error. `cpu_tiny`'s network
    /// (ResNet-50 v2 to stage 1, 64-wide pyramid and decoder); plain
    /// cross-entropy (one object: the classes are balanced enough); batch
    /// 8, `epochs` epochs of Adam 1e-3 with a cosine decay to 5e-5 (at or
    /// above 1e-4 for the first 85 % of the steps). `objects` names the
    /// one object.
    pub fn linemod(epochs: usize) -> Self {
        let tiny = Self::cpu_tiny();
        Self {
            input: KeypointInputConfig {
                width: 640,
                height: 480,
            },
            augment: Some(KeypointAugment {
                crop: Some(data::KeypointCrop {
                    context_share: 0.25,
                    ..data::KeypointCrop::default()
                }),
                ..KeypointAugment::default()
            }),
            loss: KeypointLossConfig::default(),
            inference: KeypointInference {
                largest_region: true,
                ..KeypointInference::default()
            },
            selection: KeypointSelection::MedianKeypointPx,
            train: TrainConfig {
                epochs,
                lr_schedule: LrSchedule::Cosine,
                min_lr_factor: 0.05,
                ..tiny.train.clone()
            },
            ..tiny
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
        let has_valid = has_split(data, &self.valid_split);
        let valid = if has_valid {
            load(&self.valid_split)?
        } else {
            KeypointDataset {
                samples: Vec::new(),
                class_ids: class_ids.clone(),
                keypoints: train.keypoints.clone(),
                models: Vec::new(),
                symmetries: Vec::new(),
            }
        };
        let model = model_config(&self.model, &train);
        model
            .validate()
            .map_err(|e| TrainError::from(e.within("model")))?;
        if let Some(augment) = &self.augment {
            augment.validate()?;
        }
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
            selection: self.selection,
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
        let net = posekit_models::keypoint_voting::Trained::load(run, device)?;
        let task: SavedTask = crate::RunDir::open(run)?.read_task("a keypoint-voting")?;
        Ok(Self {
            model: net.model,
            class_ids: net.class_ids,
            keypoints: net.keypoints,
            settings: task.keypoints,
            input: net.input,
            inference: net.inference,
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
            |s, poses, time_s| self.push_rows(&mut rows, s, &poses, time_s),
        )?;
        Ok(rows)
    }

    /// [`Self::evaluate_split`] and [`Self::predict_split`] in one pass.
    pub fn test_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<(KeypointReport, Vec<BopResult>)> {
        let samples = self.samples(data, split)?;
        let mut rows = Vec::new();
        let report = evaluate_each(
            &self.model,
            &samples,
            &self.keypoints,
            &self.inference,
            device,
            |s, poses, time_s| self.push_rows(&mut rows, s, poses, time_s),
        )?;
        Ok((report, rows))
    }

    /// The BOP rows of sample `s`'s found objects.
    fn push_rows(
        &self,
        rows: &mut Vec<BopResult>,
        s: &KeypointSample,
        poses: &[std::result::Result<KeypointPose, NotFound>],
        time_s: f64,
    ) {
        for (c, p) in poses.iter().enumerate() {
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
    }
}

#[cfg(test)]
mod tests;
