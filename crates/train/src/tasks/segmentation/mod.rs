//! Training and evaluating the two-branch RGB-D segmentation U-Net
//! ([`posekit_models::RgbdUnet`], the UAV-system paper), and
//! through the same functions and types any [`RgbdSegmenter`]: the
//! three-stream network trains here too
//! ([`super::three_stream`]).
//!
//! A sample is one whole frame resampled to the input size: colour
//! (bilinear), depth (nearest: depth is never interpolated across edges)
//! and the label map built from the visible masks (nearest). Class 0 is the
//! background; class `k ≥ 1` is the `k`-th object of the run (objects of the
//! frame that are not in the run count as background).
//!
//! Depth goes to the network as one channel, `(z − offset) / scale` with `z`
//! in metres ([`SegInputConfig`]); pixels without depth are 0. \[VAGUE\]: the
//! paper does not give its depth encoding.
//!
//! The loss is per-pixel softmax cross-entropy, optionally class-weighted
//! ([`ClassWeighting`]). **NOTE:** the paper's Eq. (1) takes the log of the
//! ground truth and is a plain sum; this is the corrected, standard one-hot
//! cross-entropy with the mean over pixels.
//!
//! Evaluation is the paper's: mIoU and mPA over all classes, background
//! included, at the frame's own resolution: the logits are
//! resized bilinearly to the frame size before the arg-max, so the figures
//! do not depend on the input size the network ran at.

mod data;
mod eval;
mod loss;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor};
use posekit_data::bop::{BopDataset, Frame};
use posekit_data::image_io::write_labels;
use posekit_metrics::confusion::SegmentationReport;
use posekit_metrics::mask_similarity::{MaskSimilarity, MaskSimilarityMean};
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::common::{ClassWeighting, class_weights};
use crate::error::{Result, TrainError};
use crate::tasks::common::has_split;
use crate::trainer::{Stage, TrainConfig, TrainTask};
pub use data::{SegAugment, SegBatch, SegDataset, SegFrame, make_batch};

pub(crate) use eval::report_names;
use eval::{confusion_over, frame_similarity};
pub use eval::{evaluate, evaluate_with_similarity, look_alike_aliases, predict_frames};
pub use loss::segmentation_loss;

/// The validation metric that selects the best checkpoint: mIoU (fraction).
pub const MIOU_METRIC: &str = "miou";

pub use posekit_models::segmentation::{RgbdSegmenter, SegInputConfig, SegmenterConfig};

/// The training task of a segmentation network `M`.
#[derive(Debug)]
pub struct SegmentationTask<M> {
    /// Training frames.
    pub train: SegDataset,
    /// Validation frames (with full-size labels).
    pub valid: SegDataset,
    /// Augmentation (`None`: off).
    pub augment: Option<SegAugment>,
    /// Cross-entropy weight of each class.
    pub class_weights: Vec<f32>,
    /// Weight of the soft dice term (0: cross-entropy alone).
    pub dice_weight: f64,
    /// The network type.
    pub model: std::marker::PhantomData<fn() -> M>,
}

impl<M: RgbdSegmenter> TrainTask for SegmentationTask<M> {
    type Model = M;
    type Batch = SegBatch;

    fn train_len(&self) -> usize {
        self.train.frames.len()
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

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        segmentation_loss(model, batch, &self.class_weights, self.dice_weight)
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        _stage: &Stage,
    ) -> Result<BTreeMap<String, f64>> {
        if self.valid.frames.is_empty() {
            return Ok(BTreeMap::new());
        }
        let (report, similarity) = evaluate_with_similarity(model, &self.valid, &[], device)?;
        let mut out = BTreeMap::new();
        let mut put = |k: &str, v: Option<f64>| {
            out.insert(k.to_string(), v.unwrap_or(f64::NAN));
        };
        put(MIOU_METRIC, report.mean_iou);
        put("mpa", report.mean_accuracy);
        put("pixel_accuracy", report.overall_accuracy);
        put("a_hash", similarity.map(|s| s.a_hash));
        put("p_hash", similarity.map(|s| s.p_hash));
        put("hist_rgb_pct", similarity.map(|s| s.hist_rgb_pct));
        Ok(out)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.frames.is_empty()).then_some((MIOU_METRIC, true))
    }
}

/// Everything `posekit train rgbd-unet` and `posekit train
/// three-stream-seg` need: network `C`, inputs, augmentation, loss
/// weighting and training settings (JSON/TOML).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(
    default,
    deny_unknown_fields,
    bound(deserialize = "C: SegmenterConfig, SegmentationRun<C>: Default")
)]
pub struct SegmentationRun<C> {
    /// The network. `num_classes` 0 (the default) takes the objects + 1;
    /// any other value must equal it.
    pub model: C,
    /// Input resampling and depth encoding.
    pub input: SegInputConfig,
    /// Augmentation (`null` = off).
    pub augment: Option<SegAugment>,
    /// Class weights of the cross-entropy.
    pub class_weighting: ClassWeighting,
    /// Weight of a multi-class soft dice term added to the cross-entropy
    /// ([`segmentation_loss`]). \[EXT\]: the paper's loss is the
    /// cross-entropy alone (0).
    pub dice_weight: f64,
    /// Training settings. \[VAGUE\]: the paper gives none for the
    /// segmentation network; posekit: Adam 1e-3 with cosine decay.
    pub train: TrainConfig,
    /// Training split.
    pub train_split: String,
    /// Validation split
    /// (none when empty or absent from the dataset: [`super::common::has_split`]).
    pub valid_split: String,
    /// Object ids to segment (empty = every object of `models_info.json`).
    pub objects: Vec<u32>,
    /// Segment look-alikes (the dataset catalogue's pairs of objects with
    /// the same texture and different geometry, such as the mug and the
    /// cup) as one class, named after both; the RGB-D classifier tells
    /// them apart (the UAV system of `posekit-pipeline`). \[PAPER\] the system corrects
    /// the class of such objects with the classifier; whether the
    /// segmentation kept them apart is \[VAGUE\]; default off.
    pub merge_look_alikes: bool,
}

impl<C: SegmenterConfig> SegmentationRun<C> {
    /// The network's config for `objects` objects.
    pub fn model_config(&self, objects: usize) -> Result<C> {
        let classes = objects + 1;
        let set = self.model.num_classes();
        if set != 0 && set != classes {
            return Err(TrainError::Config {
                field: "model.num_classes".into(),
                reason: format!(
                    "{set} does not match the {objects} objects + background; leave it 0"
                ),
            });
        }
        let config = self.model.with_classes(classes);
        check_model(&config)?;
        self.input.fits(config.min_input_side())?;
        Ok(config)
    }
}

fn check_model<C: SegmenterConfig>(model: &C) -> Result<()> {
    model
        .validate()
        .map_err(|e| TrainError::from(e.within("model")))
}

/// What a run stores in `config.json` besides the training settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(bound(deserialize = "C: SegmenterConfig"))]
struct SavedTask<C> {
    model: C,
    input: SegInputConfig,
    augment: Option<SegAugment>,
    class_weighting: ClassWeighting,
    dice_weight: f64,
    train_split: String,
    valid_split: String,
    class_ids: Vec<u32>,
    /// Objects that share another's class (absent in runs before it).
    #[serde(default)]
    aliases: BTreeMap<u32, u32>,
    class_weights: Vec<f32>,
}

/// What [`SegmentationRun::train`] returns.
#[derive(Debug)]
pub struct SegmentationRunResult {
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// Objects that share another's class.
    pub aliases: BTreeMap<u32, u32>,
    /// History and best metric.
    pub state: crate::history::TrainState,
    /// Training frames.
    pub train_samples: usize,
    /// Validation frames.
    pub valid_samples: usize,
    /// The loss's class weights.
    pub class_weights: Vec<f32>,
}

impl<C: SegmenterConfig> SegmentationRun<C> {
    /// Trains on BOP dataset `data` into run directory `run`.
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<SegmentationRunResult> {
        self.input.validate()?;
        let ds = BopDataset::open(data)?;
        let objects: Vec<u32> = if self.objects.is_empty() {
            ds.object_ids()
        } else {
            self.objects.clone()
        };
        let aliases = if self.merge_look_alikes {
            look_alike_aliases(&ds, &objects)?
        } else {
            BTreeMap::new()
        };
        let class_ids: Vec<u32> = objects
            .into_iter()
            .filter(|o| !aliases.contains_key(o))
            .collect();
        let model = self.model_config(class_ids.len())?;
        let load = |split: &str, keep_full| {
            SegDataset::from_bop_merged(data, split, &class_ids, &aliases, &self.input, keep_full)
        };
        let train = load(&self.train_split, false)?;
        let has_valid = has_split(data, &self.valid_split);
        let valid = if has_valid {
            load(&self.valid_split, true)?
        } else {
            SegDataset::new(class_ids.clone())?.with_aliases(aliases.clone())?
        };
        let maps: Vec<&[u8]> = train.frames.iter().map(|f| f.labels.as_slice()).collect();
        let weights = class_weights(self.class_weighting, &maps, train.num_classes());
        let saved = SavedTask {
            model: model.clone(),
            input: self.input.clone(),
            augment: self.augment.clone(),
            class_weighting: self.class_weighting,
            dice_weight: self.dice_weight,
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
            aliases: aliases.clone(),
            class_weights: weights.clone(),
        };
        let task = SegmentationTask::<C::Model> {
            train,
            valid,
            augment: self.augment.clone(),
            class_weights: weights.clone(),
            dice_weight: self.dice_weight,
            model: std::marker::PhantomData,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let net = model.build(&device);
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, net, task_json, resume)?;
        Ok(SegmentationRunResult {
            class_ids,
            aliases,
            state: outcome.state,
            train_samples: task.train.frames.len(),
            valid_samples: task.valid.frames.len(),
            class_weights: weights,
        })
    }
}

/// A trained segmentation network ([`posekit_models::segmentation::Trained`])
/// with the split-level evaluation and prediction of training.
#[derive(Debug)]
pub struct TrainedSegmenter<M> {
    /// The network, its objects and input size.
    pub net: posekit_models::segmentation::Trained<M>,
}

impl<M: RgbdSegmenter> TrainedSegmenter<M> {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`; `C` is the network's config type (the run's kind).
    pub fn load_as<C: SegmenterConfig<Model = M>>(run: &Path, device: &Device) -> Result<Self> {
        Ok(Self {
            net: posekit_models::segmentation::Trained::load_as::<C>(run, device)?,
        })
    }

    /// Every frame of BOP split `split`, with full-size labels.
    pub fn frames(&self, data: &Path, split: &str) -> Result<SegDataset> {
        SegDataset::from_bop_merged(
            data,
            split,
            &self.net.class_ids,
            &self.net.aliases,
            &self.net.input,
            true,
        )
    }

    /// The class map of one frame at its own size (0 = background, `k` =
    /// object `class_ids[k − 1]`).
    pub fn segment(&self, frame: &Frame, device: &Device) -> Result<Vec<u8>> {
        Ok(self.net.segment(frame, device)?)
    }

    /// mIoU / mPA on the frames of `data`, rows named after the objects of
    /// dataset `root`, and the mean label-image similarity scores.
    pub fn evaluate(
        &self,
        root: &Path,
        data: &SegDataset,
        device: &Device,
    ) -> Result<(SegmentationReport, Option<MaskSimilarity>)> {
        evaluate_with_similarity(
            &self.net.model,
            data,
            &report_names(root, &self.net.class_ids, &self.net.aliases)?,
            device,
        )
    }

    /// Segments every frame of split `split` and writes one 8-bit label PNG
    /// per frame, `out/SCENE/IMAGE.png` (six-digit ids, as BOP), whose
    /// pixels are object ids (0 = background), YCB-Video's label
    /// convention. Returns the files written, the report against the
    /// split's visible masks and the mean label-image similarity scores.
    pub fn predict_split(
        &self,
        root: &Path,
        split: &str,
        out: &Path,
        device: &Device,
    ) -> Result<SplitSegmentation> {
        let ids: Vec<u8> = self
            .net
            .class_ids
            .iter()
            .map(|&id| u8::try_from(id))
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| TrainError::Config {
                field: "objects".into(),
                reason: format!(
                    "object ids {:?} do not fit an 8-bit label image",
                    self.net.class_ids
                ),
            })?;
        let data = self.frames(root, split)?;
        let names = report_names(root, &self.net.class_ids, &self.net.aliases)?;
        let mut files = Vec::with_capacity(data.frames.len());
        let mut similarity = MaskSimilarityMean::default();
        let cm = confusion_over(&self.net.model, &data, device, |f, pred| {
            similarity.push(&frame_similarity(f, pred)?);
            let labels: Vec<u8> = pred
                .iter()
                .map(|&c| if c == 0 { 0 } else { ids[usize::from(c) - 1] })
                .collect();
            let dir = out.join(format!("{:06}", f.source.0));
            std::fs::create_dir_all(&dir).map_err(crate::error::io_err(&dir))?;
            let path = dir.join(format!("{:06}.png", f.source.1));
            let [w, h] = f.full_size;
            write_labels(w, h, &labels, &path)?;
            files.push(path);
            Ok(())
        })?;
        Ok(SplitSegmentation {
            files,
            report: cm.segmentation_report(&names),
            similarity: similarity.mean(),
        })
    }
}

/// What [`TrainedSegmenter::predict_split`] returns.
#[derive(Debug, Clone)]
pub struct SplitSegmentation {
    /// The label PNGs written, one per frame.
    pub files: Vec<PathBuf>,
    /// Per-class IoU and pixel accuracy against the visible masks.
    pub report: SegmentationReport,
    /// Mean label-image similarity scores (`None` for an empty split).
    pub similarity: Option<MaskSimilarity>,
}
