//! A trained SSD300 run: loaded from its directory, detecting boxes in
//! images of any size.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use image::imageops::{FilterType, resize};
use posekit_data::image_io::RgbImage;
use posekit_geometry::boxes::Detection;
use posekit_nn::ConfigError;
use serde::{Deserialize, Serialize};

use super::classes::DetectionClasses;
use super::model::{Ssd300, Ssd300Config};
use super::postprocess::{PostprocessConfig, postprocess};
use super::priors::{DefaultBoxConfig, DefaultBoxes};
use super::tiling::{Detector, TilingConfig, detect_tiled};
use super::{BoxCoder, SsdError};
use crate::decode_error::{DecodeError, host_values};
use crate::run::{RunError, RunFiles};

/// The side of SSD300's square input, pixels.
pub const INPUT_SIZE: usize = 300;

/// The architecture fields of [`Ssd300Config`] a run sets (the classes come
/// from the dataset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SsdArch {
    /// Width divisor of the whole network. \[EXT\]: 1 = SSD300.
    pub width_divisor: usize,
    /// Batch norm after every convolution. \[EXT\]: off in SSD300.
    pub batch_norm: bool,
}

impl Default for SsdArch {
    fn default() -> Self {
        Self {
            width_divisor: 1,
            batch_norm: false,
        }
    }
}

impl SsdArch {
    /// The network's config for `num_classes` (background included).
    ///
    /// # Errors
    /// A width divisor that does not divide 64.
    pub fn model_config(&self, num_classes: usize) -> Result<Ssd300Config, ConfigError> {
        if !(1..=64).contains(&self.width_divisor) || 64 % self.width_divisor != 0 {
            return Err(ConfigError::new(
                "model.width_divisor",
                format!(
                    "{} must divide 64 (1, 2, 4, 8, 16, 32 or 64)",
                    self.width_divisor
                ),
            ));
        }
        Ok(Ssd300Config::new(num_classes)
            .with_width_divisor(self.width_divisor)
            .with_batch_norm(self.batch_norm))
    }
}

/// The default boxes of a 300×300 input for the box shapes `boxes`.
///
/// # Errors
/// Box shapes that are not SSD300's six maps.
pub fn ssd300_priors(boxes: &DefaultBoxConfig) -> Result<DefaultBoxes, ConfigError> {
    DefaultBoxes::generate(
        boxes,
        [INPUT_SIZE, INPUT_SIZE],
        &DefaultBoxes::ssd300_feature_sizes(),
    )
    .map_err(|e| ConfigError::new("model.default_boxes", e.to_string()))
}

/// `image` resized to the detector's input (bilinear; unchanged when it is
/// already that size) as `S × S × 3` bytes.
pub fn input_rgb(image: &RgbImage) -> Vec<u8> {
    let s = INPUT_SIZE as u32;
    if image.width() == s && image.height() == s {
        image.as_raw().clone()
    } else {
        resize(image, s, s, FilterType::Triangle).into_raw()
    }
}

/// 300×300 RGB windows (row-major bytes) as `[B, 3, 300, 300]` values in
/// `[0, 1]`, mirrored and colour-jittered by `jitter[i] = (flip, gain,
/// contrast)` when given (training's augmentation; `None` at inference).
pub fn image_tensor(
    windows: &[&[u8]],
    jitter: Option<&[(bool, f32, f32)]>,
    device: &Device,
) -> Tensor<4> {
    let s = INPUT_SIZE;
    let mut out = Vec::with_capacity(windows.len() * 3 * s * s);
    for (i, rgb) in windows.iter().enumerate() {
        let (flip, gain, contrast) = jitter.map_or((false, 1.0, 1.0), |j| j[i]);
        let mean = if contrast != 1.0 {
            rgb.iter().map(|&v| v as f32).sum::<f32>() / (rgb.len() as f32 * 255.0)
        } else {
            0.0
        };
        for c in 0..3 {
            for y in 0..s {
                for x in 0..s {
                    let sx = if flip { s - 1 - x } else { x };
                    let v = rgb[(y * s + sx) * 3 + c] as f32 / 255.0;
                    let v = ((v - mean) * contrast + mean) * gain;
                    out.push(v.clamp(0.0, 1.0));
                }
            }
        }
    }
    Tensor::from_data(TensorData::new(out, [windows.len(), 3, s, s]), device)
}

/// Detections of a batch of 300×300 images `[B, 3, 300, 300]` in `[0, 1]`,
/// in input pixels.
///
/// # Errors
/// Outputs that cannot be read back or do not fit `priors`.
pub fn detect_batch(
    model: &Ssd300,
    images: Tensor<4>,
    priors: &DefaultBoxes,
    post: &PostprocessConfig,
) -> Result<Vec<Vec<Detection>>, DecodeError> {
    let b = images.dims()[0];
    let out = model.forward(images);
    let c = model.num_classes;
    let reg: Vec<f32> = host_values(out.bbox_regression.into_data(), "SSD box offsets")?;
    let cls: Vec<f32> = host_values(out.cls_logits.into_data(), "SSD class logits")?;
    let p = priors.len();
    let shape = |e: SsdError| DecodeError::Shape {
        what: "SSD outputs",
        reason: e.to_string(),
    };
    (0..b)
        .map(|i| {
            postprocess(
                &reg[i * p * 4..(i + 1) * p * 4],
                &cls[i * p * c..(i + 1) * p * c],
                c,
                priors,
                &BoxCoder::default(),
                post,
            )
            .map_err(shape)
        })
        .collect()
}

/// The part of an SSD run's `config.json` task section that detecting
/// needs (the training crate writes more).
#[derive(Debug, Clone, Deserialize)]
struct SavedNetwork {
    model: SsdArch,
    data: SavedInput,
    postprocess: PostprocessConfig,
    classes: DetectionClasses,
}

/// How the run fed frames to the network.
#[derive(Debug, Clone, Copy, Default, Deserialize)]
struct SavedInput {
    #[serde(default)]
    resize_frames: bool,
}

/// A trained SSD300 with its run's classes and post-processing.
///
/// ```no_run
/// use std::path::Path;
///
/// use burn::tensor::Device;
/// use posekit_data::bop::BopDataset;
/// use posekit_models::ssd::Trained;
/// use posekit_models::ssd::tiling::TilingConfig;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let device = Device::flex();
/// let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
/// // A run of `posekit train ssd300 --out runs/ssd`.
/// let trained = Trained::load(Path::new("runs/ssd"), &device)?;
/// let ids = trained.classes.object_ids();
/// for d in trained.detect_frame(&frame.rgb, &TilingConfig::default())? {
///     println!("object {} at {:?} ({:.2})", ids[d.class_id - 1], d.bbox, d.score);
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug)]
pub struct Trained {
    /// The network (best checkpoint, or the latest without validation).
    pub model: Ssd300,
    /// Its classes.
    pub classes: DetectionClasses,
    /// Post-processing.
    pub postprocess: PostprocessConfig,
    /// The run resized whole frames to 300×300 (else it took windows at
    /// the frame's scale, and large frames are detected tile by tile).
    pub resize_frames: bool,
    /// Default boxes.
    pub priors: DefaultBoxes,
    device: Device,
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
        let task: SavedNetwork = files.read_task("an ssd300")?;
        let config = task
            .model
            .model_config(task.classes.num_classes())
            .map_err(|e| files.config_error(e.to_string()))?;
        let model = files.load_best_weights(config.init(device))?;
        Self::new(
            model,
            task.classes,
            task.data.resize_frames,
            task.postprocess,
            device,
        )
        .map_err(|e| files.config_error(e.to_string()))
    }

    /// A detector from a network built or loaded elsewhere (for example a
    /// torchvision checkpoint through
    /// [`TorchWeights::load_torch`](posekit_nn::weights::TorchWeights::load_torch))
    /// on `device`.
    ///
    /// # Errors
    /// Classes that do not fit the network's outputs, post-processing out
    /// of range, or heads that are not SSD300's default boxes.
    pub fn new(
        model: Ssd300,
        classes: DetectionClasses,
        resize_frames: bool,
        postprocess: PostprocessConfig,
        device: &Device,
    ) -> Result<Self, ConfigError> {
        postprocess
            .validate()
            .map_err(|e| e.within("postprocess"))?;
        classes.validate()?;
        if classes.num_classes() != model.num_classes {
            return Err(ConfigError::new(
                "classes",
                format!(
                    "{} classes and the background, but the network has {} outputs",
                    classes.names.len(),
                    model.num_classes
                ),
            ));
        }
        let boxes = DefaultBoxConfig::ssd300();
        let heads: Vec<usize> = model
            .head
            .regression
            .iter()
            .map(|conv| conv.weight.dims()[0] / 4)
            .collect();
        if heads != boxes.boxes_per_cell() {
            return Err(ConfigError::new(
                "model",
                format!(
                    "the network predicts {heads:?} boxes per cell; SSD300's default boxes are {:?}",
                    boxes.boxes_per_cell()
                ),
            ));
        }
        let priors = ssd300_priors(&boxes)?;
        Ok(Self {
            model,
            classes,
            postprocess,
            resize_frames,
            priors,
            device: device.clone(),
        })
    }

    /// The device the network runs on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Detections of a frame of any size in its pixels: tile by tile
    /// ([`detect_tiled`]) when it is at least 300×300 and the run did not
    /// resize frames, else resized to 300×300. `class_id` is the class
    /// (1 …; [`DetectionClasses::object_ids`] gives its object).
    ///
    /// # Errors
    /// A tiling out of range; outputs that cannot be decoded.
    pub fn detect_frame(
        &self,
        image: &RgbImage,
        tiling: &TilingConfig,
    ) -> Result<Vec<Detection>, RunError> {
        let s = INPUT_SIZE as u32;
        if !self.resize_frames && image.width() >= s && image.height() >= s {
            Ok(detect_tiled(self, image, tiling)?.detections)
        } else {
            Ok(self
                .detect(std::slice::from_ref(image))?
                .pop()
                .unwrap_or_default())
        }
    }
}

impl Detector for Trained {
    /// Each image resized to 300×300, detected in one batch, boxes mapped
    /// back to the image's pixels.
    fn detect(&self, images: &[RgbImage]) -> Result<Vec<Vec<Detection>>, RunError> {
        if images.is_empty() {
            return Ok(Vec::new());
        }
        let rgb: Vec<Vec<u8>> = images.iter().map(input_rgb).collect();
        let refs: Vec<&[u8]> = rgb.iter().map(Vec::as_slice).collect();
        let dets = detect_batch(
            &self.model,
            image_tensor(&refs, None, &self.device),
            &self.priors,
            &self.postprocess,
        )?;
        Ok(images
            .iter()
            .zip(dets)
            .map(|(im, d)| {
                let sx = im.width() as f64 / INPUT_SIZE as f64;
                let sy = im.height() as f64 / INPUT_SIZE as f64;
                d.into_iter()
                    .map(|d| Detection {
                        bbox: d.bbox.scale(sx, sy),
                        ..d
                    })
                    .collect()
            })
            .collect())
    }
}
