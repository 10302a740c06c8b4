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

use burn::module::Module;
use burn::tensor::{Device, Tensor};
use posekit_data::augment::PhotometricConfig;
use posekit_data::bop::{BopDataset, BopResult};
use posekit_models::{CenterDepth, CenterHeadLayout, CenterVoting, CenterVotingConfig};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::common::{ClassWeighting, class_weights};
use crate::error::TrainError;
pub use crate::tasks::common::LossTermGradient;
use crate::tasks::common::has_split;
use crate::trainer::{LrSchedule, OptimizerChoice, Stage, TrainConfig, TrainTask};
pub use data::{
    CenterBatch, CenterDataset, CenterInputConfig, CenterSample, CenterSampleInstance, make_batch,
};
pub use eval::{
    CenterReport, StageBudget, estimate_split, evaluate, evaluate_each, match_instances, stage_hits,
};
pub use loss::{
    CenterLoss, CenterLossConfig, CenterTargets, InstanceTargets, RotationLoss, center_loss,
    loss_term_gradients,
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
    /// Record each loss term's value and gradient norm on the shared
    /// feature map ([`loss_term_gradients`], on the first validation
    /// frames) with every epoch's validation.
    pub loss_terms: bool,
}

/// Validation frames [`CenterVotingTask::validate`] measures the loss
/// terms on.
pub const LOSS_TERM_FRAMES: usize = 4;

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

    fn loss(&self, model: &Self::Model, batch: Self::Batch, stage: &Stage) -> Tensor<1> {
        center_loss(
            model.forward(batch.rgb),
            batch.targets,
            &self.loss.at_epoch(stage.epochs_done),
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
        let mut metrics = BTreeMap::from([
            (ADD_METRIC.to_string(), r.add_10),
            ("pairs_separated".to_string(), r.pairs_separated),
            ("found".to_string(), r.found),
            ("pixel_accuracy".to_string(), r.pixel_accuracy),
            ("direction_cosine".to_string(), r.direction_cosine),
            (
                "always_mean_depth_error_m".to_string(),
                r.always_mean_depth_error_m,
            ),
        ]);
        for (name, v) in [
            ("median_depth_error_m", r.median_depth_error_m),
            ("median_centre_error_px", r.median_centre_error_px),
            ("median_rotation_error_deg", r.median_rotation_error_deg),
        ] {
            if let Some(v) = v {
                metrics.insert(name.into(), v);
            }
        }
        if self.loss_terms {
            // At the full weights, whatever the ramp says this epoch.
            for t in self.loss_terms_of(model, &self.loss, device)? {
                metrics.insert(format!("loss_{}", t.term), t.value);
                metrics.insert(format!("grad_{}", t.term), t.feature_grad_norm);
            }
        }
        Ok(metrics)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((ADD_METRIC, true))
    }
}

impl CenterVotingTask {
    /// Each loss term (weighted as in `config`) and its gradient norm on
    /// the shared feature map for `model` on the first
    /// [`LOSS_TERM_FRAMES`] validation frames (the training frames when
    /// there are none), without colour jitter.
    ///
    /// # Errors
    /// As [`center_loss`].
    pub fn loss_terms_of(
        &self,
        model: &CenterVoting,
        config: &CenterLossConfig,
        device: &Device,
    ) -> crate::Result<Vec<LossTermGradient>> {
        let data = if self.valid.samples.is_empty() {
            &self.train
        } else {
            &self.valid
        };
        let indices: Vec<usize> = (0..data.samples.len().min(LOSS_TERM_FRAMES)).collect();
        let ad = device.clone().autodiff();
        let mut rng = <StdRng as rand::SeedableRng>::seed_from_u64(7);
        let batch = make_batch(data, &indices, self.layout, None, &mut rng, &ad);
        loss_term_gradients(&model.clone().fork(&ad), batch, config, &self.class_weights)
    }
}

/// One line of loss terms: `LABEL: seg 1.23 (gradient 4.5e-3), …`.
pub fn loss_terms_line(label: &str, terms: &[LossTermGradient]) -> String {
    let parts: Vec<String> = terms
        .iter()
        .map(|t| {
            format!(
                "{} {:.4} (gradient {:.3e})",
                t.term, t.value, t.feature_grad_norm
            )
        })
        .collect();
    format!("loss terms, {label}: {}", parts.join(", "))
}

/// What the depth head of a run regresses; the mean and spread come from
/// the training split's instances ([`CenterDepth`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DepthTarget {
    /// Metres as they are.
    Metres,
    /// Standardised by the training split's mean and standard deviation
    /// of the instances' centre depths.
    Standardised,
    /// The log of the depth relative to the training split's mean.
    Log,
}

impl DepthTarget {
    /// The network's depth encoding for the centre depths `z` (metres)
    /// of a training split.
    pub fn encoding(self, z: &[f64]) -> CenterDepth {
        let n = z.len().max(1) as f64;
        let mean_m = z.iter().sum::<f64>() / n;
        let var = z.iter().map(|v| (v - mean_m).powi(2)).sum::<f64>() / n;
        // One centimetre at least: a split of one depth has no spread.
        let spread_m = var.sqrt().max(0.01);
        let mean_m = if mean_m.is_finite() && mean_m > 0.0 {
            mean_m
        } else {
            1.0
        };
        match self {
            DepthTarget::Metres => CenterDepth::Metres,
            DepthTarget::Standardised => CenterDepth::Standardised { mean_m, spread_m },
            DepthTarget::Log => CenterDepth::Log { mean_m },
        }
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
    /// What the depth head regresses. \[GAP\]; the paper's regime
    /// (`Default`): metres.
    pub depth: DepthTarget,
    /// Record each loss term and its gradient norm on the shared map with
    /// every epoch's validation (`loss_seg`, `grad_seg`, …).
    pub loss_terms: bool,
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
            depth: DepthTarget::Metres,
            loss_terms: false,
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

    /// The paper's settings (the same as `Default`): B4 at 640×480, depth
    /// in metres, γ from the first step, the paper's SGD at 1e-3 for 200
    /// epochs, no class weights.
    pub fn paper() -> Self {
        Self::default()
    }

    /// The CPU configuration of the example in Occlusion-LINEMOD's regime
    /// (the generator's `occlusion` preset): `cpu_tiny`'s network and
    /// 160×128 frames, with the changes its loss balance needs (measured
    /// with [`loss_term_gradients`]; docs/results.md): α = 5 and γ = 50,
    /// which put the four terms' gradients on the shared map within 1.5×
    /// of one another at initialisation (the paper's α = 1, γ = 100 give the cross-entropy
    /// a seventh of the shape-match term's), γ ramped in over the first
    /// third of the `epochs` ([`CenterLossConfig::gamma_warmup_epochs`])
    /// so that the classes form first, and the depth standardised by the
    /// training split ([`DepthTarget`]); Adam at 2e-3 with cosine decay in
    /// place of the paper's SGD at 1e-3 (which barely moves in this
    /// budget), and the square root of the median-frequency class weights.
    pub fn occlusion(epochs: usize) -> Self {
        let tiny = Self::cpu_tiny();
        Self {
            depth: DepthTarget::Standardised,
            loss: CenterLossConfig {
                alpha: 5.0,
                gamma: Some(50.0),
                gamma_warmup_epochs: epochs.div_ceil(3),
                ..CenterLossConfig::default()
            },
            class_weighting: ClassWeighting::SqrtMedianFrequency,
            train: TrainConfig {
                epochs,
                learning_rate: 2e-3,
                optimizer: OptimizerChoice::Adam,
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
    /// With [`CenterVotingRun::loss_terms`]: each loss term and its
    /// gradient norm for the freshly initialised network (the trained
    /// epochs' are in the history's validation records).
    pub initial_loss_terms: Vec<LossTermGradient>,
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
        let depths: Vec<f64> = train
            .samples
            .iter()
            .flat_map(|s| s.instances.iter().map(|i| i.pose.translation.z))
            .collect();
        model.depth = self.depth.encoding(&depths);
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
            loss_terms: self.loss_terms,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let net = model.init(&device);
        let initial_loss_terms = if self.loss_terms && !resume {
            task.loss_terms_of(&net, &task.loss, &device)?
        } else {
            Vec::new()
        };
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
            initial_loss_terms,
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

    /// [`Self::evaluate_split`] and [`Self::predict_split`] from one
    /// inference over split `split`.
    pub fn test_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> crate::Result<(CenterReport, Vec<BopResult>)> {
        let mut rows = Vec::new();
        let report = evaluate_each(
            &self.model,
            &self.samples(data, split)?,
            &self.inference,
            self.match_radius_px,
            device,
            |s, found, time_s| rows.extend(self.rows(s, found, time_s)),
        )?;
        Ok((report, rows))
    }

    /// The BOP result rows of `found` in sample `s`.
    fn rows<'a>(
        &'a self,
        s: &'a CenterSample,
        found: &'a [CenterInstance],
        time_s: f64,
    ) -> impl Iterator<Item = BopResult> + 'a {
        found.iter().map(move |f| BopResult {
            scene_id: s.source.0,
            im_id: s.source.1,
            obj_id: self.class_ids[f.class - 1],
            score: f.score,
            pose: f.pose,
            time_s,
        })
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
            |s, _, found, time_s| rows.extend(self.rows(s, &found, time_s)),
        )?;
        Ok(rows)
    }
}

#[cfg(test)]
mod tests;
