//! Training and running the UAV system's pose network
//! ([`posekit_models::DenseFusion`], the UAV-system paper) on DenseFusion's
//! schedule (Wang et al., CVPR 2019; reference `tools/train.py` and
//! `datasets/ycb/dataset.py` at
//! <https://github.com/j96w/DenseFusion/blob/cb3de3f/tools/train.py>).
//!
//! Samples are annotated instances: the visible box, made square and
//! enlarged by `context`, resampled to `crop_size`; the visible mask pixels
//! with depth, back-projected with the crop's intrinsics, are the cloud.
//! Each batch draws `num_points` of them per sample (all of them repeated
//! cyclically when there are fewer, \[DF\]), `num_model_points` model
//! points, and in training a translation jitter added to both the cloud and
//! the target (\[DF\] `noise_trans`) and a colour jitter.
//!
//! The schedule is DenseFusion's: the estimator trains with the
//! confidence-weighted loss until the validation distance (ADD for
//! asymmetric objects, ADD-S for symmetric ones, metres) first drops under
//! `decay_margin_m`, when the learning rate and the confidence weight `w`
//! are multiplied by their rates; once it drops under `refine_margin_m` the
//! refiner phase starts: the estimator is frozen (run in evaluation mode,
//! without gradients) and the refiner trains on its iterations' summed
//! loss. These switches are a [`Stage`] derived from the epoch history, so
//! a resumed run switches at the same epochs. This fits posekit's trainer,
//! not burn-train's `Learner`, whose schedules cannot depend on validation
//! results (docs/training.md).
//!
//! The task, the run and the trained network are generic over the network
//! ([`DensePoseModel`], [`DensePoseArch`]): the three-stream CBAM pose network
//! trains on the same schedule with its mask crops and adaptive point
//! counts ([`super::three_stream`]).
//!
//! **NOTE:** DenseFusion trains on full-resolution crops of varying size
//! with batch size 1 and gradient accumulation; here crops are resampled to
//! one size so batches hold several samples. In the refiner phase
//! DenseFusion makes a new optimizer over the refiner; here the one Adam
//! continues, and the estimator's weights stay unchanged because they get
//! no gradients.

mod data;
mod eval;
mod loss;

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Tensor};
use posekit_data::bop::{BopDataset, BopResult};
use posekit_data::image_io::Mask;
use posekit_models::ConfigError;
use posekit_models::densefusion::DensePoseModel;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::history::EpochRecord;
use crate::tasks::common::has_split;
use crate::trainer::{Stage, TrainConfig, TrainTask};
pub use data::{
    AdaptivePoints, BatchSpec, DenseFusionBatch, ObjectPoints, PoseAugment, PoseCropConfig,
    PoseDataset, PoseSample, crop_sample, make_batch, pose_sample,
};
use eval::mean;
pub use eval::{PoseEstimates, bop_results, evaluate_poses};
pub use loss::densefusion_loss;
pub use posekit_models::dense_pose::{DensePoseArch, NoPose, PoseEstimate, RgbdView};

/// DenseFusion's margin-driven schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DenseFusionSchedule {
    /// Confidence weight `w` of the estimator's loss. \[DF\] 0.015.
    pub w: f64,
    /// Factor on `w` at the decay. \[DF\] 0.3.
    pub w_rate: f64,
    /// Factor on the learning rate at the decay. \[DF\] 0.3.
    pub lr_rate: f64,
    /// The decay fires once the validation distance drops under this,
    /// metres. \[DF\] 0.016.
    pub decay_margin_m: f64,
    /// The refiner phase starts once it drops under this, metres. \[DF\]
    /// 0.013.
    pub refine_margin_m: f64,
    /// Also decay after this many epochs whatever the distance (`null` =
    /// margins only, \[DF\]). \[EXT\] for short CPU runs.
    pub decay_after_epochs: Option<usize>,
    /// Also start the refiner after this many epochs (`null` = margin
    /// only, \[DF\]). \[EXT\] for short CPU runs.
    pub refine_after_epochs: Option<usize>,
    /// Refinement iterations, in training and at inference. \[DF\] 2.
    pub refine_iterations: usize,
}

impl Default for DenseFusionSchedule {
    fn default() -> Self {
        Self {
            w: 0.015,
            w_rate: 0.3,
            lr_rate: 0.3,
            decay_margin_m: 0.016,
            refine_margin_m: 0.013,
            decay_after_epochs: None,
            refine_after_epochs: None,
            refine_iterations: 2,
        }
    }
}

/// Stage phase of the refiner.
pub const REFINER_PHASE: usize = 1;

/// The validation metric that drives the schedule and selects the best
/// checkpoint: mean ADD(-S), metres (after refinement in the refiner phase).
pub const DISTANCE_METRIC: &str = "distance_m";

impl DenseFusionSchedule {
    /// Checks every field.
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        for (name, v) in [
            ("w", self.w),
            ("w_rate", self.w_rate),
            ("lr_rate", self.lr_rate),
            ("decay_margin_m", self.decay_margin_m),
            ("refine_margin_m", self.refine_margin_m),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(ConfigError::new(
                    format!("schedule.{name}"),
                    format!("{v} must be finite and ≥ 0"),
                ));
            }
        }
        if self.w == 0.0 {
            return Err(ConfigError::new(
                "schedule.w",
                "must be positive (the confidences would grow unbounded)",
            ));
        }
        if self.refine_iterations == 0 {
            return Err(ConfigError::new(
                "schedule.refine_iterations",
                "must be at least 1 (the refiner phase would have no loss)",
            ));
        }
        Ok(())
    }

    /// The stage after `epochs`: decayed once the best validation distance
    /// is under the decay margin (or after `decay_after_epochs`), refiner
    /// phase once it is under the refine margin (or after
    /// `refine_after_epochs`).
    pub fn stage(&self, epochs: &[EpochRecord]) -> Stage {
        let best = epochs
            .iter()
            .filter_map(|e| e.valid.get(DISTANCE_METRIC).copied())
            .fold(f64::INFINITY, f64::min);
        let done = epochs.len();
        let reached = |after: Option<usize>| after.is_some_and(|a| done >= a);
        let decays = usize::from(best < self.decay_margin_m || reached(self.decay_after_epochs));
        let refine = best < self.refine_margin_m || reached(self.refine_after_epochs);
        Stage {
            phase: if refine { REFINER_PHASE } else { 0 },
            decays,
            lr_factor: self.lr_rate.powi(decays as i32),
            ..Stage::default()
        }
    }

    /// The confidence weight in `stage`.
    pub fn w_at(&self, stage: &Stage) -> f64 {
        self.w * self.w_rate.powi(stage.decays as i32)
    }
}

/// The [`TrainTask`] of a network on DenseFusion's schedule: DenseFusion
/// itself (the UAV-system paper) or the three-stream CBAM pose network.
#[derive(Debug, Clone)]
pub struct DensePoseTask<M> {
    /// Training samples.
    pub train: PoseDataset,
    /// Validation samples (may be empty: then the schedule runs on the
    /// `*_after_epochs` settings alone).
    pub valid: PoseDataset,
    /// Cropping and point counts.
    pub crop: PoseCropConfig,
    /// Augmentation (`None` = off).
    pub augment: Option<PoseAugment>,
    /// The schedule.
    pub schedule: DenseFusionSchedule,
    /// Whether the network reads the mask crops.
    pub with_mask: bool,
    /// The network type.
    pub model: std::marker::PhantomData<fn() -> M>,
}

impl<M: DensePoseModel> TrainTask for DensePoseTask<M> {
    type Model = M;
    type Batch = DenseFusionBatch;

    fn train_len(&self) -> usize {
        self.train.samples.len()
    }

    fn batch(
        &self,
        indices: &[usize],
        stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self::Batch> {
        // The refiner phase scores with more model points. [DF]
        let num_model_points = if stage.phase >= REFINER_PHASE {
            self.crop.refine_model_points
        } else {
            self.crop.num_model_points
        };
        Ok(make_batch(
            &self.train,
            indices,
            BatchSpec {
                num_points: self.crop.num_points,
                adaptive: self.crop.adaptive_points,
                with_mask: self.with_mask,
                num_model_points,
                augment: self.augment.as_ref(),
            },
            rng,
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, stage: &Stage) -> Tensor<1> {
        densefusion_loss(model, batch, &self.schedule, stage)
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        stage: &Stage,
    ) -> Result<BTreeMap<String, f64>> {
        if self.valid.samples.is_empty() {
            return Ok(BTreeMap::new());
        }
        let iterations = if stage.phase >= REFINER_PHASE {
            self.schedule.refine_iterations
        } else {
            0
        };
        let d = evaluate_poses(model, &self.valid, &self.crop, iterations, device)?;
        let mut out = BTreeMap::new();
        let estimator = mean(&d.estimator_distance_m);
        out.insert("estimator_distance_m".to_string(), estimator);
        if d.refined.is_empty() {
            out.insert(DISTANCE_METRIC.to_string(), estimator);
        } else {
            let refined = mean(&d.refined_distance_m);
            out.insert("refined_distance_m".to_string(), refined);
            out.insert(DISTANCE_METRIC.to_string(), refined);
        }
        Ok(out)
    }

    fn stage(&self, epochs: &[EpochRecord]) -> Stage {
        self.schedule.stage(epochs)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((DISTANCE_METRIC, false))
    }
}

/// Everything a run on DenseFusion's schedule is configured by (the task
/// section of the run's `config.json`; settable from a JSON or TOML file):
/// DenseFusion's ([`DenseFusionRun`](super::densefusion::DenseFusionRun)) and the three-stream CBAM pose network's
/// (`three_stream::ThreeStreamPoseRun`).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(
    default,
    deny_unknown_fields,
    bound(deserialize = "A: DensePoseArch, DensePoseRun<A>: Default")
)]
pub struct DensePoseRun<A> {
    /// Architecture.
    pub model: A,
    /// Cropping and point counts.
    pub crop: PoseCropConfig,
    /// Augmentation (`null` = off).
    pub augment: Option<PoseAugment>,
    /// DenseFusion's schedule.
    pub schedule: DenseFusionSchedule,
    /// Optimisation. \[DF\] Adam, learning rate 1e-4, constant until the
    /// decay.
    pub train: TrainConfig,
    /// BOP split to train on.
    pub train_split: String,
    /// BOP split that drives the schedule and selects the best checkpoint
    /// (none when empty or absent from the dataset:
    /// [`super::common::has_split`]).
    pub valid_split: String,
    /// Object ids to train on (`[]` = every object of the dataset).
    pub objects: Vec<u32>,
}

/// The task section of a run's `config.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(bound(deserialize = "A: DensePoseArch"))]
struct SavedTask<A> {
    model: A,
    crop: PoseCropConfig,
    augment: Option<PoseAugment>,
    schedule: DenseFusionSchedule,
    train_split: String,
    valid_split: String,
    /// Object id of each class index.
    class_ids: Vec<u32>,
}

/// A finished run on DenseFusion's schedule.
#[derive(Debug)]
pub struct DensePoseRunResult {
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// History.
    pub state: crate::history::TrainState,
    /// Training samples.
    pub train_samples: usize,
    /// Validation samples.
    pub valid_samples: usize,
}

impl<A: DensePoseArch> DensePoseRun<A> {
    /// Trains on the BOP dataset at `data` into `run` (see
    /// [`crate::Trainer::fit`] for `resume`).
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<DensePoseRunResult> {
        self.crop.validate()?;
        self.schedule.validate()?;
        let class_ids: Vec<u32> = if self.objects.is_empty() {
            BopDataset::open(data)?
                .models_info()
                .keys()
                .copied()
                .collect()
        } else {
            self.objects.clone()
        };
        let train = PoseDataset::from_bop(data, &self.train_split, &class_ids, &self.crop)?;
        let valid = if has_split(data, &self.valid_split) {
            PoseDataset::from_bop(data, &self.valid_split, &class_ids, &self.crop)?
        } else {
            PoseDataset::default()
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let model = self.model.build(class_ids.len(), &device)?;
        let task = DensePoseTask::<A::Model> {
            train,
            valid,
            crop: self.crop.clone(),
            augment: self.augment.clone(),
            schedule: self.schedule.clone(),
            with_mask: model.uses_mask(),
            model: std::marker::PhantomData,
        };
        let saved = SavedTask {
            model: self.model.clone(),
            crop: self.crop.clone(),
            augment: self.augment.clone(),
            schedule: self.schedule.clone(),
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
        };
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, model, task_json, resume)?;
        Ok(DensePoseRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
        })
    }
}

/// A trained network on DenseFusion's schedule loaded from a run
/// directory.
#[derive(Debug)]
pub struct TrainedDensePose<M> {
    /// The network (best checkpoint, or the latest without validation).
    pub model: M,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Cropping and point counts of the run.
    pub crop: PoseCropConfig,
    /// The run's schedule (its refinement iterations).
    pub schedule: DenseFusionSchedule,
}

impl<M: DensePoseModel> TrainedDensePose<M> {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`; `A` is the run's architecture type (its kind).
    pub fn load_as<A: DensePoseArch<Model = M>>(run: &Path, device: &Device) -> Result<Self> {
        let net = posekit_models::dense_pose::Trained::<M>::load_as::<A>(run, device)?;
        let task: SavedTask<A> = crate::RunDir::open(run)?.read_task(A::kind())?;
        Ok(Self {
            model: net.model,
            class_ids: net.class_ids,
            crop: net.crop,
            schedule: task.schedule,
        })
    }

    /// The samples of a BOP split as this run makes them.
    pub fn samples(&self, data: &Path, split: &str) -> Result<PoseDataset> {
        PoseDataset::from_bop(data, split, &self.class_ids, &self.crop)
    }

    /// The pose of object `obj_id` under `mask` in `view`, or why there is
    /// none. Errors: a mask or depth image of another size than the colour
    /// image, invalid intrinsics, an object the run was not trained on.
    pub fn estimate(
        &self,
        view: &RgbdView<'_>,
        mask: &Mask,
        obj_id: u32,
        device: &Device,
    ) -> Result<std::result::Result<PoseEstimate, NoPose>> {
        Ok(self
            .estimate_batch(view, &[(mask, obj_id)], device)?
            .pop()
            .unwrap_or(Err(NoPose::EmptyMask)))
    }

    /// [`Self::estimate`] for several objects of one view, batched.
    pub fn estimate_batch(
        &self,
        view: &RgbdView<'_>,
        queries: &[(&Mask, u32)],
        device: &Device,
    ) -> Result<Vec<std::result::Result<PoseEstimate, NoPose>>> {
        let setup = posekit_models::dense_pose::PoseSetup {
            class_ids: &self.class_ids,
            crop: &self.crop,
            refine_iterations: self.schedule.refine_iterations,
        };
        Ok(posekit_models::dense_pose::estimate_queries(
            &self.model,
            setup,
            view,
            queries,
            device,
        )?)
    }

    /// BOP result rows for every usable instance of split `split`: the
    /// estimator's poses ("per") and the refined ones ("iter"). Instances
    /// with fewer than `min_points` visible pixels with depth get no row
    /// (the evaluation counts them as missed).
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<(Vec<BopResult>, Vec<BopResult>)> {
        let samples = self.samples(data, split)?;
        let e = self.evaluate(&samples, device)?;
        Ok((
            bop_results(&samples, &self.class_ids, &e.estimator, &e.confidence),
            bop_results(&samples, &self.class_ids, &e.refined, &e.confidence),
        ))
    }

    /// Estimates and scores every sample of `data`, without and with
    /// refinement.
    pub fn evaluate(&self, data: &PoseDataset, device: &Device) -> Result<PoseEstimates> {
        evaluate_poses(
            &self.model,
            data,
            &self.crop,
            self.schedule.refine_iterations,
            device,
        )
    }
}
