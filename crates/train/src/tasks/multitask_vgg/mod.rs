//! Training and evaluating the multi-task VGG16 pose network
//! ([`posekit_models::MultiTaskVgg`], the multi-task VGG paper).
//!
//! A sample is one object instance in a whole frame: the frame resampled to
//! the network's input size, the instance's visible mask as the network's
//! mask input (standing in for the paper's Mask R-CNN), and its pose. As in
//! the paper's synthetic training (§4.3):
//! - the input mask is the ground-truth mask under a random dilation or
//!   erosion ([`MaskPerturbation`]), so the network learns to cope with a
//!   segmenter's errors; the decoder's dice target is the unperturbed mask;
//! - the pixels where no object is visible are replaced by a random
//!   background image ([`BackgroundSource`]: the generator's procedural
//!   backgrounds by default, or a folder of images such as VOC2007's
//!   `JPEGImages`, the paper's source).
//!
//! Labels are the translation in metres and the canonical quaternion
//! `[w, x, y, z]` with `w ≥ 0`. For a symmetric object (the dataset's
//! `models_info`), the label is the pose among the symmetric equivalents
//! whose rotation is closest to the identity
//! ([`posekit_geometry::Symmetries::canonical_pose`]), so that the
//! regression target is a function of the image. \[EXT\]: the paper does not
//! say how it handles symmetric objects.
//!
//! The pose loss is the paper's weighted MSE with per-axis weights from the
//! training labels ([`posekit_nn::losses::AxisWeights`], computed once
//! before training and saved in the run's `config.json`; **NOTE:** the
//! corrected form of Eqs. 2–3, see that type), the mask loss soft dice; the
//! total is `λ_T L_T + λ_R L_R + λ_M L_dice` with all λ = 1 \[IMPL-CHOICE\].
//! Evaluation is the paper's Table I: the AUC of ADD (every object, also the
//! symmetric ones) over 0–10 cm.

mod data;
mod eval;
mod loss;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor};
use posekit_data::bop::{BopDataset, BopResult};
use posekit_data::image_io::{Mask, RgbImage};
use posekit_geometry::Pose;
use posekit_models::{MultiTaskVgg, MultiTaskVggConfig};
use posekit_nn::weights::{LoadOptions, LoadReport, TorchWeights};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::tasks::common::has_split;
use crate::trainer::{LrSchedule, OptimizerChoice, Stage, TrainConfig, TrainTask};
pub use data::{
    BackgroundSource, BatchAugment, FrameInputConfig, InputFrame, MaskPerturbation,
    MultiTaskAugment, MultiTaskBatch, MultiTaskDataset, MultiTaskSample, load_backgrounds,
    make_batch, morph_box, perturb_mask,
};
pub use eval::{PoseErrorSplit, Predictions, auc_of_add, predict_samples};
pub use loss::{AxisWeighting, LabelWeights, MultiTaskLoss, multitask_loss, pose_loss};
pub use posekit_models::multitask_vgg::decode::{NoPose, pose_from_output};

/// The validation metric that selects the best checkpoint: the mean over
/// objects of the ADD AUC (0–10 cm), %.
pub const AUC_METRIC: &str = "auc_add_mean";

/// Largest distance of the ADD AUC, metres. \[PAPER\] 10 cm.
pub const AUC_MAX_M: f64 = 0.1;

/// The multi-task network's [`TrainTask`].
#[derive(Debug)]
pub struct MultiTaskVggTask {
    /// Training samples.
    pub train: MultiTaskDataset,
    /// Validation samples (may be empty).
    pub valid: MultiTaskDataset,
    /// Augmentation (`None` = off).
    pub augment: Option<MultiTaskAugment>,
    /// Background bank at the input size.
    pub backgrounds: Vec<RgbImage>,
    /// The loss.
    pub loss: MultiTaskLoss,
    /// Label weights of the training set.
    pub weights: LabelWeights,
}

impl TrainTask for MultiTaskVggTask {
    type Model = MultiTaskVgg;
    type Batch = MultiTaskBatch;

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
        let augment = self.augment.as_ref().map(|settings| BatchAugment {
            settings,
            backgrounds: &self.backgrounds,
        });
        Ok(make_batch(&self.train, indices, augment, rng, device))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        multitask_loss(model, batch, &self.loss, &self.weights)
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
        let Predictions {
            poses,
            add_m,
            mask_iou,
        } = predict_samples(model, &self.valid, device)?;
        let (_, mean, all) = auc_of_add(&self.valid, &add_m)?;
        let errors = PoseErrorSplit::of(&self.valid, &poses);
        let mut out = BTreeMap::new();
        out.insert(AUC_METRIC.to_string(), mean);
        out.insert("auc_add_all".to_string(), all);
        out.insert(
            "auc_add_true_rotation".to_string(),
            auc_of_add(&self.valid, &errors.add_true_rotation_m)?.2,
        );
        out.insert(
            "auc_add_true_translation".to_string(),
            auc_of_add(&self.valid, &errors.add_true_translation_m)?.2,
        );
        out.insert(
            "median_translation_cm".to_string(),
            errors.median_translation_m * 100.0,
        );
        out.insert(
            "median_rotation_deg".to_string(),
            errors.median_rotation_deg,
        );
        out.insert("median_depth_cm".to_string(), errors.median_depth_m * 100.0);
        out.insert(
            "median_lateral_cm".to_string(),
            errors.median_lateral_m * 100.0,
        );
        if mask_iou.is_finite() {
            out.insert("mask_iou".to_string(), mask_iou);
        }
        Ok(out)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some((AUC_METRIC, true))
    }
}

/// Everything a multi-task VGG16 run is configured by (the task section of
/// the run's `config.json`; settable from a JSON or TOML file).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MultiTaskVggRun {
    /// The network.
    pub model: MultiTaskVggConfig,
    /// Frames and instances.
    pub input: FrameInputConfig,
    /// Augmentation (`null` = off).
    pub augment: Option<MultiTaskAugment>,
    /// Background images for the augmentation.
    pub backgrounds: BackgroundSource,
    /// The loss.
    pub loss: MultiTaskLoss,
    /// Optimisation. \[PAPER\] RMSprop (Keras: ρ 0.9, ε 1e-7, no
    /// momentum), learning rate 1e-3, batch 32, "10 iterations" read as 10
    /// epochs; the learning rate is constant \[MISSING\].
    pub train: TrainConfig,
    /// BOP split to train on.
    pub train_split: String,
    /// BOP split that selects the best checkpoint
    /// (none when empty or absent from the dataset: [`super::common::has_split`]).
    pub valid_split: String,
    /// Object ids to train on (`[]` = every object of the dataset).
    pub objects: Vec<u32>,
    /// A torchvision `vgg16` ImageNet checkpoint (`.pth` or
    /// `.safetensors`, a local file: nothing downloads) loaded into the
    /// trunk's 13 convolutions before training (its classifier is reported
    /// unused). \[PAPER\]: the trunk starts from ImageNet VGG16; it needs
    /// `model.vgg_width_divisor` 1 and no trunk batch norm. `null` (the
    /// default) trains from scratch.
    pub pretrained_vgg: Option<PathBuf>,
}

impl Default for MultiTaskVggRun {
    fn default() -> Self {
        Self {
            model: MultiTaskVggConfig::new(),
            input: FrameInputConfig::default(),
            augment: Some(MultiTaskAugment::default()),
            backgrounds: BackgroundSource::Synthetic {
                count: 64,
                seed: 0x6b67,
            },
            loss: MultiTaskLoss::default(),
            train: TrainConfig {
                epochs: 10,
                batch_size: 32,
                optimizer: OptimizerChoice::keras_rmsprop(),
                learning_rate: 1e-3,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
            pretrained_vgg: None,
        }
    }
}

impl MultiTaskVggRun {
    /// The CPU configuration of `cargo run --example train_multitask_vgg`
    /// (\[EXT\], sized for 20 minutes on 2 cores): the whole frame at
    /// 160×120, the VGG16 trunk at an eighth of its widths with batch norm
    /// (trained from scratch: no ImageNet weights are downloaded), the mask
    /// branch, fusion and decoder as narrow, FC layers of 256, a 3×4
    /// pooling grid, 8 epochs. λ_T = λ_R = 100: with the normalised axis
    /// weights (they sum to 1 and enter squared) the pose terms start near
    /// 0.004 (translation) and 0.06 (rotation) against a dice near 1, and
    /// the trunk would learn the mask alone. The paper's optimiser,
    /// learning rate and batch.
    pub fn cpu_tiny() -> Self {
        Self {
            model: MultiTaskVggConfig::new()
                .with_vgg_width_divisor(8)
                .with_vgg_batch_norm(true)
                .with_batch_norm(true)
                .with_mask_widths([8, 16, 32])
                .with_fusion_widths(vec![64])
                .with_pool_grid([3, 4])
                .with_fc_width(256)
                .with_decoder_widths([32, 16, 8, 8, 8]),
            loss: MultiTaskLoss {
                lambda_translation: 100.0,
                lambda_rotation: 100.0,
                ..MultiTaskLoss::default()
            },
            input: FrameInputConfig {
                width: 160,
                height: 120,
                ..FrameInputConfig::default()
            },
            train: TrainConfig {
                epochs: 8,
                ..Self::default().train
            },
            ..Self::default()
        }
    }
}

impl MultiTaskVggRun {
    /// The CPU configuration of the example in LINEMOD's regime (the
    /// generator's `linemod` preset: one object, seen from its upper
    /// hemisphere within ±45° of upright; train on it alone with
    /// [`Self::objects`]): `cpu_tiny`'s network for `epochs` epochs, the
    /// per-axis weights from the labels' spread
    /// ([`AxisWeighting::PerAxisSpread`]: the paper's, from their mean size,
    /// weigh the depth a sixth to a ninth of the image-plane components;
    /// docs/results.md measures the two), the quaternion scored against the
    /// nearer of `q` and `−q` ([`MultiTaskLoss::quaternion_sign_invariant`]:
    /// views whose rotation nears 180° flip the canonical label's sign),
    /// and the rate decayed by a cosine to a twentieth (\[EXT\]: the paper
    /// keeps it constant over its 10 epochs; here the budget holds many
    /// more).
    pub fn linemod(epochs: usize) -> Self {
        let tiny = Self::cpu_tiny();
        Self {
            loss: MultiTaskLoss {
                weighting: AxisWeighting::PerAxisSpread,
                quaternion_sign_invariant: true,
                ..tiny.loss.clone()
            },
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

/// Loads a torchvision `vgg16` checkpoint into `model`'s trunk; every
/// convolution must receive its tensor.
pub fn load_pretrained_vgg(
    model: &mut MultiTaskVgg,
    config: &MultiTaskVggConfig,
    path: &Path,
) -> Result<LoadReport> {
    if config.vgg_width_divisor != 1 || config.vgg_batch_norm {
        return Err(TrainError::Config {
            field: "pretrained_vgg".into(),
            reason: format!(
                "{}: ImageNet VGG16 weights need model.vgg_width_divisor 1 (not {}) and model.vgg_batch_norm false",
                path.display(),
                config.vgg_width_divisor
            ),
        });
    }
    model
        .vgg
        .load_torch(path, &LoadOptions::default())
        .map_err(|e| TrainError::Checkpoint {
            path: path.to_path_buf(),
            reason: format!("the VGG16 weights do not load: {e}"),
        })
}

fn check_model(model: &MultiTaskVggConfig) -> Result<()> {
    model
        .validate()
        .map_err(|e| TrainError::from(e.within("model")))
}

/// The task section of a multi-task run's `config.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct SavedTask {
    model: MultiTaskVggConfig,
    input: FrameInputConfig,
    augment: Option<MultiTaskAugment>,
    backgrounds: BackgroundSource,
    loss: MultiTaskLoss,
    train_split: String,
    valid_split: String,
    /// Object id of each class index.
    class_ids: Vec<u32>,
    /// The label weights of the training set.
    weights: LabelWeights,
}

/// A finished multi-task run.
#[derive(Debug)]
pub struct MultiTaskVggRunResult {
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// History.
    pub state: crate::history::TrainState,
    /// Training samples.
    pub train_samples: usize,
    /// Validation samples.
    pub valid_samples: usize,
    /// The label weights.
    pub weights: LabelWeights,
}

impl MultiTaskVggRun {
    /// Trains on the BOP dataset at `data` into `run` (see
    /// [`crate::Trainer::fit`] for `resume`).
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<MultiTaskVggRunResult> {
        self.input.validate()?;
        check_model(&self.model)?;
        let class_ids = if self.objects.is_empty() {
            BopDataset::open(data)?
                .models_info()
                .keys()
                .copied()
                .collect()
        } else {
            self.objects.clone()
        };
        let train = MultiTaskDataset::from_bop(data, &self.train_split, &class_ids, &self.input)?;
        let valid = if has_split(data, &self.valid_split) {
            MultiTaskDataset::from_bop(data, &self.valid_split, &class_ids, &self.input)?
        } else {
            MultiTaskDataset::default()
        };
        let labels: Vec<[f64; 7]> = train.samples.iter().map(|s| s.label).collect();
        let weights = LabelWeights::from_labels(&labels, self.loss.joint, self.loss.weighting)?;
        let backgrounds = match &self.augment {
            Some(a) if a.background_probability > 0.0 => {
                load_backgrounds(&self.backgrounds, self.input.width, self.input.height)?
            }
            _ => Vec::new(),
        };
        let saved = SavedTask {
            model: self.model.clone(),
            input: self.input.clone(),
            augment: self.augment.clone(),
            backgrounds: self.backgrounds.clone(),
            loss: self.loss.clone(),
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
            weights: weights.clone(),
        };
        let task = MultiTaskVggTask {
            train,
            valid,
            augment: self.augment.clone(),
            backgrounds,
            loss: self.loss.clone(),
            weights: weights.clone(),
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let mut model = self.model.init(&device);
        if let Some(path) = &self.pretrained_vgg {
            let report = load_pretrained_vgg(&mut model, &self.model, path)?;
            if output != crate::progress::Output::Quiet {
                crate::progress::note(format_args!("{}: {report}", path.display()));
            }
        }
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, model, task_json, resume)?;
        Ok(MultiTaskVggRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
            weights,
        })
    }
}

/// A trained multi-task network with its run's settings.
#[derive(Debug)]
pub struct TrainedMultiTaskVgg {
    /// The network (best checkpoint, or the latest without validation).
    pub model: MultiTaskVgg,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Input settings of the run.
    pub input: FrameInputConfig,
    /// The label weights the run trained with.
    pub weights: LabelWeights,
}

impl TrainedMultiTaskVgg {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask = dir.read_task("a multitask-vgg")?;
        check_model(&task.model)?;
        let model = task.model.init(device);
        Ok(Self {
            model: dir.load_best_model(model)?,
            class_ids: task.class_ids,
            input: task.input,
            weights: task.weights,
        })
    }

    /// Every instance of a BOP split with at least one visible pixel (the
    /// training filters on visibility are not applied: a segmenter hands
    /// over whatever it finds).
    pub fn samples(&self, data: &Path, split: &str) -> Result<MultiTaskDataset> {
        let input = FrameInputConfig {
            min_visib_fract: 0.0,
            min_visible_pixels: 1,
            ..self.input.clone()
        };
        MultiTaskDataset::from_bop(data, split, &self.class_ids, &input)
    }

    /// The pose of the object under `mask` in a whole colour frame (any
    /// size: both are resampled to the run's input size), or why there is
    /// none. Errors: a mask of another size than the image.
    pub fn estimate(
        &self,
        rgb: &RgbImage,
        mask: &Mask,
        device: &Device,
    ) -> Result<std::result::Result<Pose, NoPose>> {
        let input = posekit_models::multitask_vgg::FrameSize {
            width: self.input.width,
            height: self.input.height,
        };
        Ok(posekit_models::multitask_vgg::pose_of_mask(
            &self.model,
            input,
            rgb,
            mask,
            device,
        )?)
    }

    /// BOP result rows for every instance of split `split` with a visible
    /// pixel ([`Self::samples`]), with the split's visible masks as the
    /// network's mask input (the paper's Mask R-CNN stage is not part of
    /// this network). Instances with no pose get no row (the evaluation
    /// counts them, and the fully hidden ones, as missed); the score is 1
    /// (the network has no confidence output).
    pub fn predict_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<Vec<BopResult>> {
        let samples = self.samples(data, split)?;
        let poses = predict_samples(&self.model, &samples, device)?.poses;
        Ok(self.results_of(&samples, &poses))
    }

    /// The BOP result rows of `poses` (one per sample of `samples`, as
    /// [`predict_samples`] returns them): a row per sample with a pose,
    /// score 1.
    pub fn results_of(
        &self,
        samples: &MultiTaskDataset,
        poses: &[std::result::Result<Pose, NoPose>],
    ) -> Vec<BopResult> {
        samples
            .samples
            .iter()
            .zip(poses)
            .filter_map(|(s, pose)| {
                let pose = *pose.as_ref().ok()?;
                let (scene_id, im_id) = samples.frames[s.frame].source;
                Some(BopResult {
                    scene_id,
                    im_id,
                    obj_id: self.class_ids[s.class],
                    score: 1.0,
                    pose,
                    time_s: -1.0,
                })
            })
            .collect()
    }
}

#[cfg(test)]
mod tests;
