//! A trained RGB-D classifier run: loaded from its directory, telling
//! which object each instance crop shows.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use posekit_data::bop::Instance;
use posekit_data::image_io::Mask;
use posekit_nn::ConfigError;
use serde::{Deserialize, Serialize};

use super::input::{ClassifierSample, CropConfig, crop_instance, depth_channels};
use super::model::{RgbdClassifier, RgbdClassifierConfig};
use crate::decode_error::{DecodeError, host_values};
use crate::dense_pose::RgbdView;
use crate::run::{RunError, RunFiles};

/// The architecture fields of [`RgbdClassifierConfig`] that a run sets
/// (the class count comes from the dataset, the input size from
/// [`CropConfig::crop_size`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierArch {
    /// Widths of the four stages of each branch. \[VAGUE\]; posekit:
    /// 32/64/128/256.
    pub widths: [usize; 4],
    /// Batch norm after each convolution (\[EXT\], see the model's config).
    pub batch_norm: bool,
    /// 3×3 convolutions per stage (\[VAGUE\]; posekit: 1; see the model's
    /// config). Runs saved before the field read as 1.
    pub convs_per_stage: usize,
}

impl Default for ClassifierArch {
    fn default() -> Self {
        Self {
            widths: [32, 64, 128, 256],
            batch_norm: true,
            convs_per_stage: 1,
        }
    }
}

impl ClassifierArch {
    /// Checks the architecture through the network's own
    /// [`RgbdClassifierConfig::validate`] (with one class: the class count
    /// comes from the dataset later), as a `model` error.
    ///
    /// # Errors
    /// A zero width or convolution count; crops too small for four
    /// poolings.
    pub fn validate(&self, crop: &CropConfig) -> Result<(), ConfigError> {
        self.model_config(1, crop)
            .validate()
            .map_err(|e| e.within("model"))
    }

    /// The network's config for `num_classes` classes and the crops
    /// `crop` makes (their size and depth channels).
    pub fn model_config(&self, num_classes: usize, crop: &CropConfig) -> RgbdClassifierConfig {
        RgbdClassifierConfig::new(num_classes)
            .with_widths(self.widths)
            .with_batch_norm(self.batch_norm)
            .with_convs_per_stage(self.convs_per_stage)
            .with_input_size(crop.crop_size)
            .with_depth_channels(depth_channels(crop))
    }
}

/// One crop's prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassPrediction {
    /// Predicted class.
    pub class: usize,
    /// Its softmax probability.
    pub probability: f64,
}

/// The colour `[B, 3, S, S]` and depth `[B, C, S, S]` tensors of the crops
/// at `indices` of `samples` (side `crop_size`), unchanged.
pub fn crop_tensors(
    samples: &[ClassifierSample],
    indices: &[usize],
    crop_size: usize,
    device: &Device,
) -> (Tensor<4>, Tensor<4>) {
    let s = crop_size;
    let dc = samples
        .first()
        .map_or(1, |x| x.depth.len() / (s * s).max(1));
    let mut color = Vec::with_capacity(indices.len() * 3 * s * s);
    let mut depth = Vec::with_capacity(indices.len() * dc * s * s);
    for &i in indices {
        color.extend_from_slice(&samples[i].color);
        depth.extend_from_slice(&samples[i].depth);
    }
    let b = indices.len();
    (
        Tensor::from_data(TensorData::new(color, [b, 3, s, s]), device),
        Tensor::from_data(TensorData::new(depth, [b, dc, s, s]), device),
    )
}

/// The predicted class of every crop of `samples` (side `crop_size`), in
/// order (batches of 64).
///
/// # Errors
/// Probabilities that cannot be read back or are not finite.
pub fn predict(
    model: &RgbdClassifier,
    samples: &[ClassifierSample],
    crop_size: usize,
    device: &Device,
) -> Result<Vec<ClassPrediction>, DecodeError> {
    let mut out = Vec::with_capacity(samples.len());
    let all: Vec<usize> = (0..samples.len()).collect();
    for chunk in all.chunks(64) {
        let (color, depth) = crop_tensors(samples, chunk, crop_size, device);
        let probs = burn::tensor::activation::softmax(model.forward(color, depth).logits, 1);
        let k = probs.dims()[1];
        let values: Vec<f32> = host_values(probs.into_data(), "class probabilities")?;
        for row in values.chunks(k) {
            let (class, &p) = row
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .ok_or_else(|| DecodeError::Tensor {
                    what: "class probabilities",
                    reason: "no classes".into(),
                })?;
            if !p.is_finite() {
                return Err(DecodeError::Tensor {
                    what: "class probabilities",
                    reason: format!("non-finite probability {p}"),
                });
            }
            out.push(ClassPrediction {
                class,
                probability: p as f64,
            });
        }
    }
    Ok(out)
}

/// The part of a classifier run's `config.json` task section that running
/// the network needs (the training crate writes more).
#[derive(Debug, Clone, Deserialize)]
struct SavedNetwork {
    model: ClassifierArch,
    crop: CropConfig,
    class_ids: Vec<u32>,
}

/// A trained RGB-D classifier with its run's classes and cropping.
///
/// ```no_run
/// use std::path::Path;
///
/// use burn::tensor::Device;
/// use posekit_data::bop::BopDataset;
/// use posekit_models::rgbd_classifier::Trained;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let device = Device::flex();
/// let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
/// // A run of `posekit train rgbd-classifier --out runs/cls`; the masks
/// // (here the dataset's) come from a segmentation.
/// let trained = Trained::load(Path::new("runs/cls"), &device)?;
/// let masks: Vec<_> = frame.instances.iter().filter_map(|i| i.mask_visib.as_ref()).collect();
/// let view = posekit_models::dense_pose::RgbdView::of(&frame);
/// for (mask, found) in masks.iter().zip(trained.classify_masks(&view, &masks, &device)?) {
///     println!("{} pixels: {found:?}", mask.count());
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug)]
pub struct Trained {
    /// The network (best checkpoint, or the latest without validation).
    pub model: RgbdClassifier,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Cropping the run trained with.
    pub crop: CropConfig,
}

impl Trained {
    /// Loads the best checkpoint of the run in directory `run` (falling
    /// back to the latest) onto `device`.
    ///
    /// # Errors
    /// When the directory, its `config.json` or its weights are missing or
    /// do not fit one another.
    pub fn load(run: &Path, device: &Device) -> Result<Self, RunError> {
        let files = RunFiles::open(run)?;
        let task: SavedNetwork = files.read_task("an rgbd-classifier")?;
        let config = task.model.model_config(task.class_ids.len(), &task.crop);
        config
            .validate()
            .and_then(|()| task.crop.validate())
            .map_err(|e| files.config_error(e.within("model").to_string()))?;
        Ok(Self {
            model: files.load_best_weights(config.init(device))?,
            class_ids: task.class_ids,
            crop: task.crop,
        })
    }

    /// The predicted class of each crop (side [`CropConfig::crop_size`]).
    ///
    /// # Errors
    /// As [`predict`].
    pub fn predict(
        &self,
        crops: &[ClassifierSample],
        device: &Device,
    ) -> Result<Vec<ClassPrediction>, DecodeError> {
        predict(&self.model, crops, self.crop.crop_size, device)
    }

    /// The object shown under each mask of `view` and its probability, or
    /// `None` where a region is too small or too occluded to crop.
    ///
    /// # Errors
    /// A mask of another size than the view; outputs that cannot be read.
    pub fn classify_masks(
        &self,
        view: &RgbdView<'_>,
        masks: &[&Mask],
        device: &Device,
    ) -> Result<Vec<Option<(u32, f64)>>, RunError> {
        let frame = view.frame(
            masks
                .iter()
                .map(|m| Instance::of_mask(0, (*m).clone()))
                .collect(),
        );
        let mut crops = Vec::new();
        let mut slots = Vec::new();
        for k in 0..masks.len() {
            if let Some(sample) = crop_instance(&frame, k, 0, &self.crop)? {
                crops.push(sample);
                slots.push(k);
            }
        }
        let mut out = vec![None; masks.len()];
        if crops.is_empty() {
            return Ok(out);
        }
        for (k, p) in slots.into_iter().zip(self.predict(&crops, device)?) {
            out[k] = self.class_ids.get(p.class).map(|&id| (id, p.probability));
        }
        Ok(out)
    }
}
