//! Inference and loss of the centre-voting network
//! ([`posekit_models::CenterVoting`], the centre-voting paper).
//!
//! **Inference** ([`estimate_instances`], a plain function on the
//! network's outputs, §3): per class, the pixels whose arg-max is that
//! class; one RANSAC voting layer over their centre directions finds a
//! centre, its inliers become an instance and leave the pool, and voting
//! repeats (sequential RANSAC, §3.2) until an instance is too weak. Each
//! instance's depth is the mean predicted depth over its inliers (§3.3),
//! its translation the pinhole back-projection of the centre at that depth
//! (Eq. 1), and its rotation the weighted RANSAC of its inliers'
//! quaternions (§3.4), each weighted by the pixel's class probability
//! (\[GAP\]; posekit's proposal).
//!
//! **Loss** ([`center_loss`], §4): `α·CE + β·L_T + γ·L_R` with
//! `L_T = (1/|F|) Σ_F [smoothL1(v̂ − v*) + λ_z·smoothL1(d̂ − T_z*)]` over
//! the ground-truth foreground `F` (\[GAP\]: the paper never defines L_T;
//! posekit's proposal) and `L_R` the shape-match loss with translation
//! (γ = 100) or QLoss (γ = 1). The shape-match loss needs one pose per
//! instance; RANSAC is not differentiable, so training aggregates the dense
//! predictions per ground-truth instance: the
//! quaternions of its pixels, sign-aligned to the ground truth and weighted
//! by the class probability, averaged and normalised; the translation is
//! the true centre back-projected at the mean predicted depth, so the loss
//! reaches the depth head too. **NOTE:** Eqs. (3)–(4) print no norm bars;
//! the squared Euclidean norm is meant.

mod data;
mod eval;
mod loss;

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Tensor};
use posekit_data::augment::PhotometricConfig;
use posekit_data::bop::{BopDataset, BopResult};
use posekit_models::{CenterHeadLayout, CenterVoting, CenterVotingConfig};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::common::{ClassWeighting, class_weights};
use crate::error::TrainError;
use crate::tasks::common::has_split;
use crate::trainer::{LrSchedule, OptimizerChoice, Stage, TrainConfig, TrainTask};
pub use data::{
    CenterBatch, CenterDataset, CenterInputConfig, CenterSample, CenterSampleInstance, make_batch,
};
pub use eval::{CenterReport, estimate_split, evaluate, match_instances};
pub use loss::{
    CenterLoss, CenterLossConfig, CenterTargets, InstanceTargets, RotationLoss, center_loss,
};
pub use posekit_models::center_voting::decode::{
    CenterHostOutput, CenterInference, CenterInstance, estimate_instances,
};

/// The validation metric that selects the best checkpoint: ADD(-S) below
/// 10 % of the diameter, fraction.
pub const ADD_METRIC: &str = "add_10";

/// The training task of [`CenterVoting`].
#[derive(Debug)]
pub struct CenterVotingTask {
    /// Training frames.
    pub train: CenterDataset,
    /// Validation frames.
    pub valid: CenterDataset,
    /// Head layout of the network.
    pub layout: CenterHeadLayout,
    /// Colour jitter of the training frames (`None`: off).
    pub color: Option<PhotometricConfig>,
    /// Loss weights.
    pub loss: CenterLossConfig,
    /// Inference settings of the validation.
    pub inference: CenterInference,
    /// Centre distance within which an estimate counts as an instance's.
    pub match_radius_px: f64,
    /// Cross-entropy weight of each class (background first).
    pub class_weights: Vec<f32>,
}

impl TrainTask for CenterVotingTask {
    type Model = CenterVoting;
    type Batch = CenterBatch;

    fn train_len(&self) -> usize {
        self.train.samples.len()
    }

    fn batch(
        &self,
        indices: &[usize],
        _stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> crate::Result<Self::Batch> {
        Ok(make_batch(
            &self.train,
            indices,
            self.layout,
            self.color.as_ref(),
            rng,
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        center_loss(
            model.forward(batch.rgb),
            batch.targets,
            &self.loss,
            &self.class_weights,
        )
        .expect("centre-voting batches are built consistent with the network")
        .total
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        _stage: &Stage,
    ) -> crate::Result<BTreeMap<String, f64>> {
        if self.valid.samples.is_empty() {
            return Ok(BTreeMap::new());
        }
        let r = evaluate(
            model,
            &self.valid,
            &self.inference,
            self.match_radius_px,
            device,
        )?;
        Ok(BTreeMap::from([
            (ADD_METRIC.to_string(), r.add_10),
            ("pairs_separated".to_string(), r.pairs_separated),
        ]))
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((ADD_METRIC, true))
    }
}

/// Everything a `posekit train center-voting` run needs besides the data.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CenterVotingRun {
    /// The network; `num_objects` is set from the data.
    pub model: CenterVotingConfig,
    /// Input size.
    pub input: CenterInputConfig,
    /// Colour jitter (`null` = off). \[PAPER\] colour jittering and
    /// channel shift; the geometric augmentations change the pose label
    /// and are not applied.
    pub color: Option<PhotometricConfig>,
    /// Loss weights.
    pub loss: CenterLossConfig,
    /// Model points per object for the shape-match loss. \[GAP\]; spec
    /// 500–3000: 500.
    pub loss_points: usize,
    /// Class weights of the cross-entropy. \[PAPER\] none.
    pub class_weighting: ClassWeighting,
    /// Voting.
    pub inference: CenterInference,
    /// Centre distance within which an estimate counts as an instance's
    /// in evaluation, pixels at the input scale. \[GAP\] 8.
    pub match_radius_px: f64,
    /// Training settings. \[PAPER\] SGD, momentum 0.9, lr 1e-3, 200
    /// epochs; \[GAP\] batch 8, no decay.
    pub train: TrainConfig,
    /// Training split.
    pub train_split: String,
    /// Validation split
    /// (none when empty or absent from the dataset: [`super::common::has_split`]).
    pub valid_split: String,
    /// Objects (empty = every object of `models_info.json`).
    pub objects: Vec<u32>,
}

impl Default for CenterVotingRun {
    fn default() -> Self {
        Self {
            model: CenterVotingConfig::new(1),
            input: CenterInputConfig::default(),
            color: Some(PhotometricConfig::default()),
            loss: CenterLossConfig::default(),
            loss_points: 500,
            class_weighting: ClassWeighting::Uniform,
            inference: CenterInference::default(),
            match_radius_px: 8.0,
            train: TrainConfig {
                epochs: 200,
                batch_size: 8,
                learning_rate: 1e-3,
                optimizer: OptimizerChoice::Sgd { momentum: 0.9 },
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
        }
    }
}

impl CenterVotingRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_center_voting`: frames at 160×128 (padded to a multiple of
    /// 32, not 128), B0 with EfficientDet-D0's BiFPN (64 × 3), decoder
    /// 64 → 32, median-frequency class weights, 200 loss points, batch 8,
    /// 5 epochs, the paper's SGD.
    pub fn cpu_tiny() -> Self {
        Self {
            model: CenterVotingConfig::new(1)
                .with_variant(posekit_nn::backbones::EfficientNetVariant::B0)
                .with_decoder_widths([64, 32])
                .with_pad_multiple(32),
            input: CenterInputConfig {
                width: 160,
                height: 128,
            },
            loss_points: 200,
            class_weighting: ClassWeighting::MedianFrequency,
            match_radius_px: 4.0,
            train: TrainConfig {
                epochs: 5,
                ..Self::default().train
            },
            ..Self::default()
        }
    }
}

/// What a run stores in `config.json` besides the training settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SavedTask {
    model: CenterVotingConfig,
    input: CenterInputConfig,
    inference: CenterInference,
    match_radius_px: f64,
    class_ids: Vec<u32>,
    loss_points: usize,
}

/// What [`CenterVotingRun::train`] returns.
#[derive(Debug)]
pub struct CenterVotingRunResult {
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// History and best metric.
    pub state: crate::history::TrainState,
    /// Training frames.
    pub train_samples: usize,
    /// Validation frames.
    pub valid_samples: usize,
}

impl CenterVotingRun {
    /// Trains on BOP dataset `data` into run directory `run`.
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> crate::Result<CenterVotingRunResult> {
        let ds = BopDataset::open(data)?;
        let class_ids: Vec<u32> = if self.objects.is_empty() {
            ds.object_ids()
        } else {
            self.objects.clone()
        };
        let load = |split: &str| {
            CenterDataset::from_bop(data, split, &class_ids, &self.input, self.loss_points)
        };
        let train = load(&self.train_split)?;
        let has_valid = has_split(data, &self.valid_split);
        let valid = if has_valid {
            load(&self.valid_split)?
        } else {
            CenterDataset {
                samples: Vec::new(),
                class_ids: class_ids.clone(),
                models: Vec::new(),
                loss_points: train.loss_points.clone(),
            }
        };
        let mut model = self.model.clone();
        model.num_objects = class_ids.len();
        model
            .validate()
            .map_err(|e| TrainError::from(e.within("model")))?;
        let saved = SavedTask {
            model: model.clone(),
            input: self.input,
            inference: self.inference,
            match_radius_px: self.match_radius_px,
            class_ids: class_ids.clone(),
            loss_points: self.loss_points,
        };
        let maps = train.label_maps();
        let refs: Vec<&[u8]> = maps.iter().map(Vec::as_slice).collect();
        let class_weights = class_weights(self.class_weighting, &refs, train.num_classes());
        let task = CenterVotingTask {
            train,
            valid,
            layout: model.head_layout,
            color: self.color,
            loss: self.loss,
            inference: self.inference,
            match_radius_px: self.match_radius_px,
            class_weights,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let net = model.init(&device);
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, net, task_json, resume)?;
        Ok(CenterVotingRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
        })
    }
}

/// A trained centre-voting network with its run's settings.
#[derive(Debug)]
pub struct TrainedCenterVoting {
    /// The network (best checkpoint, or the latest without validation).
    pub model: CenterVoting,
    /// Object id of each class `k ≥ 1`.
    pub class_ids: Vec<u32>,
    /// Input size of the run.
    pub input: CenterInputConfig,
    /// Voting.
    pub inference: CenterInference,
    /// Evaluation's matching radius.
    pub match_radius_px: f64,
    loss_points: usize,
}

impl TrainedCenterVoting {
    /// Loads the best checkpoint of `run` (falling back to the latest).
    pub fn load(run: &Path, device: &Device) -> crate::Result<Self> {
        let net = posekit_models::center_voting::Trained::load(run, device)?;
        let task: SavedTask = crate::RunDir::open(run)?.read_task("a centre-voting")?;
        Ok(Self {
            model: net.model,
            class_ids: net.class_ids,
            input: net.input,
            inference: net.inference,
            match_radius_px: task.match_radius_px,
            loss_points: task.loss_points,
        })
    }

    /// The frames of a BOP split as this run makes them.
    pub fn samples(&self, data: &Path, split: &str) -> crate::Result<CenterDataset> {
        CenterDataset::from_bop(data, split, &self.class_ids, &self.input, self.loss_points)
    }

    /// ADD(-S) accuracy and pair separation on a BOP split.
    pub fn evaluate_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> crate::Result<CenterReport> {
        evaluate(
            &self.model,
            &self.samples(data, split)?,
            &self.inference,
            self.match_radius_px,
            device,
        )
    }

    /// BOP result rows (one per found instance) for split `split`.
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> crate::Result<Vec<BopResult>> {
        let samples = self.samples(data, split)?;
        let mut rows = Vec::new();
        estimate_split(
            &self.model,
            &samples,
            &self.inference,
            device,
            |s, found, time_s| {
                for f in found {
                    rows.push(BopResult {
                        scene_id: s.source.0,
                        im_id: s.source.1,
                        obj_id: self.class_ids[f.class - 1],
                        score: f.score,
                        pose: f.pose,
                        time_s,
                    });
                }
            },
        )?;
        Ok(rows)
    }
}

#[cfg(test)]
mod tests;
