//! Training and evaluating the two-branch RGB-D classifier
//! ([`posekit_models::RgbdClassifier`], the UAV-system paper).
//!
//! Samples are crops of annotated instances: the visible box, made square
//! and enlarged by `context`, resampled to `crop_size`. The paper crops "the
//! target regions" from the segmentation; here the visible ground-truth mask
//! plays the segmentation's part and (with `mask_background`) everything
//! outside it is blanked: zero colour, and depth [`DEPTH_FAR`](posekit_models::rgbd_classifier::DEPTH_FAR) ("far
//! behind"), so the depth branch sees the silhouette; with `show_occluders`
//! what lies in front of the object (an occluder) keeps its depth, so a
//! notch an occluder cuts is not read as a gap. Colour is scaled to about unit
//! variance; depth becomes the distance from the median depth of the
//! object's pixels, in units of `depth_unit_m`, so the depth branch sees
//! shape rather than range.
//!
//! Labels are view classes, as in the paper ("cup" and "back of cup" are
//! separate classes, the UAV-system paper). For a pair of objects of which one
//! is the other plus a part, with one texture (the generator's mug and cup,
//! listed in the dataset's `posekit_objects.json`), a view of the object
//! that shows none of its part is pixel for pixel a view of the twin, so
//! [`ViewLabels`] labels it as the twin: a visible pixel shows the part when
//! its back-projected depth lies more than `part_distance_m` from the
//! twin's surface, and a view needs `part_min_share` of its pixels there.

mod data;
mod eval;

use std::collections::BTreeMap;
use std::path::Path;

use burn::nn::loss::CrossEntropyLossConfig;
use burn::tensor::{Device, Tensor};
use posekit_data::bop::BopDataset;
use posekit_models::RgbdClassifier;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::tasks::common::has_split;
use crate::trainer::{Stage, TrainTask};
use data::look_alike_pairs;
pub use data::{
    ClassifierAugment, ClassifierBatch, ClassifierDataset, ViewLabels, epoch_draws, make_batch,
};
pub use eval::{ClassifierReport, evaluate, predict, write_predictions_csv};
/// The settings of a run that running the network needs too.
pub use posekit_models::rgbd_classifier::{ClassPrediction, ClassifierArch, CropConfig};

/// The classifier's [`TrainTask`].
#[derive(Debug, Clone)]
pub struct RgbdClassifierTask {
    /// Training crops.
    pub train: ClassifierDataset,
    /// Validation crops (may be empty).
    pub valid: ClassifierDataset,
    /// Classes.
    pub num_classes: usize,
    /// Augmentation of training batches (`None` = off).
    pub augment: Option<ClassifierAugment>,
    /// The training crops an epoch draws, by index into `train.samples`
    /// (each once, or repeated, see [`RgbdClassifierRun::look_alike_repeat`]);
    /// empty = each crop once.
    pub epoch_draws: Vec<usize>,
}

impl RgbdClassifierTask {
    /// The crop behind position `i` of an epoch's draws.
    fn draw(&self, i: usize) -> usize {
        self.epoch_draws.get(i).copied().unwrap_or(i)
    }
}

impl TrainTask for RgbdClassifierTask {
    type Model = RgbdClassifier;
    type Batch = ClassifierBatch;

    fn train_len(&self) -> usize {
        if self.epoch_draws.is_empty() {
            self.train.samples.len()
        } else {
            self.epoch_draws.len()
        }
    }

    fn batch(
        &self,
        indices: &[usize],
        _stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self::Batch> {
        let indices: Vec<usize> = indices.iter().map(|&i| self.draw(i)).collect();
        Ok(make_batch(
            &self.train,
            &indices,
            self.augment.as_ref().map(|a| (a, rng)),
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        let logits = model.forward(batch.color, batch.depth).logits;
        CrossEntropyLossConfig::new()
            .init(&logits.device())
            .forward(logits, batch.labels)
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
        let r = evaluate(model, &self.valid, self.num_classes, device)?;
        Ok(BTreeMap::from([
            ("accuracy".to_string(), r.accuracy),
            ("loss".to_string(), r.loss),
        ]))
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some(("accuracy", true))
    }
}

/// Everything a classifier run is configured by (saved as the run's
/// `config.json` task section; settable from a JSON or TOML file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RgbdClassifierRun {
    /// Architecture.
    pub model: ClassifierArch,
    /// Cropping.
    pub crop: CropConfig,
    /// Augmentation of training crops (`null` = off).
    pub augment: Option<ClassifierAugment>,
    /// Optimisation.
    pub train: crate::trainer::TrainConfig,
    /// BOP split to train on.
    pub train_split: String,
    /// BOP split that selects the best checkpoint
    /// (none when empty or absent from the dataset: [`super::common::has_split`]).
    pub valid_split: String,
    /// Every training crop of a look-alike pair's objects (both of them,
    /// whatever their view label; the pairs of [`CropConfig::look_alikes`])
    /// is drawn this many times per epoch, so the one distinction that
    /// rests on a small part (a handle in front of the body) gets a larger
    /// share of the steps. \[EXT\] (the paper says nothing about sampling);
    /// 1 = each crop once.
    pub look_alike_repeat: usize,
}

impl Default for RgbdClassifierRun {
    fn default() -> Self {
        Self {
            model: ClassifierArch::default(),
            crop: CropConfig::default(),
            augment: Some(ClassifierAugment::default()),
            train: crate::trainer::TrainConfig {
                epochs: 16,
                batch_size: 32,
                learning_rate: 2e-3,
                ..Default::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            look_alike_repeat: 1,
        }
    }
}

/// The task section of a classifier run's `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct SavedTask {
    model: ClassifierArch,
    crop: CropConfig,
    augment: Option<ClassifierAugment>,
    train_split: String,
    valid_split: String,
    /// Object id of each class index.
    class_ids: Vec<u32>,
    /// Runs from before the field drew each crop once.
    #[serde(default = "one")]
    look_alike_repeat: usize,
}

fn one() -> usize {
    1
}

/// A finished classifier run.
#[derive(Debug)]
pub struct ClassifierRunResult {
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// History.
    pub state: crate::history::TrainState,
    /// Training crops used.
    pub train_samples: usize,
    /// Validation crops used.
    pub valid_samples: usize,
    /// Training crops of look-alikes labelled as their twin.
    pub train_relabelled: usize,
}

impl RgbdClassifierRun {
    /// Trains on the BOP dataset at `data` into `run` (see
    /// [`crate::Trainer::fit`] for `resume`).
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<ClassifierRunResult> {
        self.crop.validate()?;
        if self.look_alike_repeat == 0 {
            return Err(TrainError::Config {
                field: "look_alike_repeat".into(),
                reason: "must be at least 1 (1 = each crop once)".into(),
            });
        }
        self.model.validate(&self.crop)?;
        let (train, class_ids) = ClassifierDataset::from_bop(data, &self.train_split, &self.crop)?;
        let valid = if has_split(data, &self.valid_split) {
            ClassifierDataset::from_bop(data, &self.valid_split, &self.crop)?.0
        } else {
            ClassifierDataset::default()
        };
        let repeated: Vec<u32> = look_alike_pairs(&BopDataset::open(data)?, &self.crop)?
            .iter()
            .flat_map(|p| [p.object, p.twin])
            .collect();
        let num_classes = class_ids.len();
        let task = RgbdClassifierTask {
            num_classes,
            augment: self.augment.clone(),
            epoch_draws: epoch_draws(&train, &repeated, self.look_alike_repeat),
            train,
            valid,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let model = self
            .model
            .model_config(num_classes, &self.crop)
            .init(&device);
        let saved = SavedTask {
            model: self.model.clone(),
            crop: self.crop.clone(),
            augment: self.augment.clone(),
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
            look_alike_repeat: self.look_alike_repeat,
        };
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, model, task_json, resume)?;
        Ok(ClassifierRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
            train_relabelled: task.train.relabelled,
        })
    }
}

/// A trained classifier loaded from a run directory
/// ([`posekit_models::rgbd_classifier::Trained`]), with the split-level
/// evaluation of training.
#[derive(Debug)]
pub struct TrainedClassifier {
    /// The network, its classes and cropping.
    pub net: posekit_models::rgbd_classifier::Trained,
}

impl TrainedClassifier {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Ok(Self {
            net: posekit_models::rgbd_classifier::Trained::load(run, device)?,
        })
    }

    /// The crops of a BOP split as this run makes them (its classes and
    /// crop settings).
    pub fn crops(&self, data: &Path, split: &str) -> Result<ClassifierDataset> {
        let class_of: BTreeMap<u32, usize> = self
            .net
            .class_ids
            .iter()
            .enumerate()
            .map(|(i, &o)| (o, i))
            .collect();
        ClassifierDataset::from_bop_classes(data, split, &class_of, &self.net.crop)
    }

    /// Accuracy on a BOP split.
    pub fn evaluate_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<ClassifierReport> {
        self.evaluate(&self.crops(data, split)?, device)
    }

    /// The predicted class of each crop (from [`Self::crops`]).
    pub fn predict(
        &self,
        crops: &ClassifierDataset,
        device: &Device,
    ) -> Result<Vec<ClassPrediction>> {
        predict(&self.net.model, crops, device)
    }

    /// Accuracy on crops (from [`Self::crops`]).
    pub fn evaluate(&self, crops: &ClassifierDataset, device: &Device) -> Result<ClassifierReport> {
        evaluate(&self.net.model, crops, self.net.class_ids.len(), device)
    }
}

#[cfg(test)]
mod tests;
