//! Running the RGB-D segmentation networks (the UAV system's two-branch
//! U-Net, the three-stream network's segmentation): how a frame becomes
//! their input, how their logits become a class map at the frame's own
//! size, and a trained run loaded from its directory ([`Trained`]).
//!
//! A frame is resampled whole to the run's input size: colour bilinear and
//! ImageNet-normalised, depth nearest (never interpolated across edges) as
//! one channel `(z − offset) / scale` in metres, 0 where there is none.
//! The logits are resized bilinearly to the frame's size before the
//! arg-max, so class maps do not depend on the size the network ran at.

use std::collections::BTreeMap;
use std::path::Path;

use burn::module::Module;
use burn::tensor::{Device, Tensor, TensorData};
use posekit_data::DatasetError;
use posekit_data::bop::Frame;
use posekit_data::targets::{Crop, resize_frame};
use posekit_nn::ConfigError;
use posekit_nn::blocks::{ResizeMode, resize};
use serde::{Deserialize, Serialize};

use crate::decode_error::{DecodeError, host_values};
use crate::input::extend_imagenet_planes;
use crate::run::{RunError, RunFiles};
use crate::{RgbdUnet, RgbdUnetConfig, ThreeStreamSeg, ThreeStreamSegConfig};

/// A network that segments RGB-D frames: ImageNet-normalised colour and
/// one depth channel in, per-pixel class logits out.
pub trait RgbdSegmenter: Module {
    /// # Shapes
    /// - rgb `[B, 3, H, W]`, depth `[B, 1, H, W]`
    /// - output `[B, C, H, W]`
    fn logits(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<4>;
}

/// The config of an [`RgbdSegmenter`] as a run stores it: its class count
/// is set from the run's objects.
pub trait SegmenterConfig:
    Clone + std::fmt::Debug + Serialize + serde::de::DeserializeOwned + Send + Sync + 'static
{
    /// The network it builds.
    type Model: RgbdSegmenter;
    /// Classes, background included (0: not set yet).
    fn num_classes(&self) -> usize;
    /// The same config for `classes` classes.
    fn with_classes(&self, classes: usize) -> Self;
    /// The config's first problem, naming its field.
    fn validate(&self) -> Result<(), ConfigError>;
    /// Builds the network.
    fn build(&self, device: &Device) -> Self::Model;
    /// The name runs of this network are stored under (`config.json`'s
    /// task kind, in error messages).
    fn kind() -> &'static str;
    /// The smallest input side the network takes (default 1).
    fn min_input_side(&self) -> usize {
        1
    }
}

impl RgbdSegmenter for RgbdUnet {
    fn logits(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<4> {
        self.forward(rgb, depth)
    }
}

impl SegmenterConfig for RgbdUnetConfig {
    type Model = RgbdUnet;
    fn num_classes(&self) -> usize {
        self.num_classes
    }
    fn with_classes(&self, classes: usize) -> Self {
        let mut c = self.clone();
        c.num_classes = classes;
        c
    }
    fn validate(&self) -> Result<(), ConfigError> {
        RgbdUnetConfig::validate(self)
    }
    fn build(&self, device: &Device) -> RgbdUnet {
        self.init(device)
    }
    fn kind() -> &'static str {
        "an rgbd-unet"
    }
}

impl RgbdSegmenter for ThreeStreamSeg {
    fn logits(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<4> {
        self.forward(rgb, depth)
    }
}

impl SegmenterConfig for ThreeStreamSegConfig {
    type Model = ThreeStreamSeg;
    fn num_classes(&self) -> usize {
        self.num_classes
    }
    fn with_classes(&self, classes: usize) -> Self {
        let mut c = self.clone();
        c.num_classes = classes;
        c
    }
    fn validate(&self) -> Result<(), ConfigError> {
        ThreeStreamSegConfig::validate(self)
    }
    fn build(&self, device: &Device) -> ThreeStreamSeg {
        self.init(device)
    }
    fn kind() -> &'static str {
        "a three-stream-seg"
    }
    fn min_input_side(&self) -> usize {
        self.size_multiple()
    }
}

/// How frames become network inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegInputConfig {
    /// Width the frame is resampled to. \[VAGUE\] in the paper.
    pub width: usize,
    /// Height the frame is resampled to.
    pub height: usize,
    /// Depth offset, metres: the network sees `(z − offset) / scale`.
    /// \[VAGUE\]; posekit: 1 m, the middle of the range the segmentation
    /// stage runs at (within about 1 m of the target, background behind).
    pub depth_offset_m: f64,
    /// Depth scale, metres.
    pub depth_scale_m: f64,
}

impl Default for SegInputConfig {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            depth_offset_m: 1.0,
            depth_scale_m: 0.5,
        }
    }
}

impl SegInputConfig {
    /// Checks the value ranges.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.width < 8 || self.height < 8 || self.width > 4096 || self.height > 4096 {
            return Err(ConfigError::new(
                "input.width",
                format!("{}×{} must be within 8..=4096", self.width, self.height),
            ));
        }
        if !self.depth_offset_m.is_finite() {
            return Err(ConfigError::new(
                "input.depth_offset_m",
                format!("{} is not finite", self.depth_offset_m),
            ));
        }
        if !(self.depth_scale_m.is_finite() && self.depth_scale_m > 0.0) {
            return Err(ConfigError::new(
                "input.depth_scale_m",
                format!("{} must be a positive number of metres", self.depth_scale_m),
            ));
        }
        Ok(())
    }

    /// Checks that the input holds a network whose smallest input side
    /// (2 per pooling stage) is `side` pixels.
    pub fn fits(&self, side: usize) -> Result<(), ConfigError> {
        if self.width < side || self.height < side {
            return Err(ConfigError::new(
                "input",
                format!(
                    "{}×{} is smaller than the network's {side} pixels (2 per pooling stage)",
                    self.width, self.height
                ),
            ));
        }
        Ok(())
    }

    /// `frame` resampled to the input size (colour bilinear, depth and
    /// masks nearest) and its depth channel ([`Self::encode_depth`]).
    ///
    /// # Errors
    /// A colour image of another size than the depth image, or one that
    /// cannot be resampled.
    pub fn resample(&self, frame: &Frame) -> Result<(Crop, Vec<f32>), DatasetError> {
        frame.check_sizes()?;
        let crop = resize_frame(frame, self.width, self.height)?;
        let depth = self.encode_depth(&crop.depth.data, frame.depth_scale.metres_per_unit);
        Ok((crop, depth))
    }

    /// The network's depth channel of a raw depth map: `(z − offset) /
    /// scale`, 0 where there is no depth.
    pub fn encode_depth(&self, raw: &[u16], metres_per_unit: f64) -> Vec<f32> {
        raw.iter()
            .map(|&d| {
                if d == 0 {
                    0.0
                } else {
                    ((f64::from(d) * metres_per_unit - self.depth_offset_m) / self.depth_scale_m)
                        as f32
                }
            })
            .collect()
    }
}

/// `frame` resampled to `input` as the networks' input: colour
/// `[1, 3, H, W]` (ImageNet-normalised) and depth `[1, 1, H, W]`
/// ([`SegInputConfig::encode_depth`]).
///
/// # Errors
/// A colour image of another size than the depth image, or one that cannot
/// be resampled.
pub fn frame_input(
    frame: &Frame,
    input: &SegInputConfig,
    device: &Device,
) -> Result<(Tensor<4>, Tensor<4>), DatasetError> {
    let (crop, depth) = input.resample(frame)?;
    let (iw, ih) = (input.width, input.height);
    let mut rgb = Vec::with_capacity(3 * iw * ih);
    extend_imagenet_planes(&mut rgb, &crop.rgb);
    Ok((
        Tensor::from_data(TensorData::new(rgb, [1, 3, ih, iw]), device),
        Tensor::from_data(TensorData::new(depth, [1, 1, ih, iw]), device),
    ))
}

/// The class map (row-major, `width × height`) of one image's logits
/// `[1, C, h, w]`: resized bilinearly to `[width, height]`, then the
/// arg-max over the classes.
///
/// # Errors
/// Logits that cannot be read back.
pub fn class_map(logits: Tensor<4>, [width, height]: [usize; 2]) -> Result<Vec<u8>, DecodeError> {
    let full = resize(logits, [height, width], ResizeMode::Bilinear);
    let arg: Vec<i64> = host_values(full.argmax(1).into_data(), "class maps")?;
    Ok(arg.into_iter().map(|v| v as u8).collect())
}

/// The part of a segmentation run's `config.json` task section that
/// running the network needs (the training crate writes more).
#[derive(Debug, Clone, Deserialize)]
#[serde(bound(deserialize = "C: SegmenterConfig"))]
struct SavedNetwork<C> {
    model: C,
    input: SegInputConfig,
    class_ids: Vec<u32>,
    /// Absent in runs before merged look-alikes.
    #[serde(default)]
    aliases: BTreeMap<u32, u32>,
}

/// A trained segmentation network with its run's objects and input size.
///
/// ```no_run
/// use std::path::Path;
///
/// use burn::tensor::Device;
/// use posekit_data::bop::BopDataset;
/// use posekit_models::RgbdUnet;
/// use posekit_models::segmentation::Trained;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let device = Device::flex();
/// let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
/// // A run of `posekit train rgbd-unet --out runs/unet` (a three-stream-seg
/// // run loads with `Trained::<ThreeStreamSeg>::load_as::<ThreeStreamSegConfig>`).
/// let trained = Trained::<RgbdUnet>::load(Path::new("runs/unet"), &device)?;
/// let objects = trained.object_map(&frame, &device)?;
/// let shown = objects.iter().filter(|&&id| id != 0).count();
/// println!("{shown} of {} pixels show an object", objects.len());
/// # Ok(())
/// # }
/// ```
#[derive(Debug)]
pub struct Trained<M> {
    /// The network (best checkpoint, or the latest without validation).
    pub model: M,
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// Objects that share another's class (merged look-alikes): they are
    /// segmented, and written, as that object.
    pub aliases: BTreeMap<u32, u32>,
    /// Input settings of the run.
    pub input: SegInputConfig,
}

impl<M: RgbdSegmenter> Trained<M> {
    /// Loads the best checkpoint of the run in directory `run` (falling
    /// back to the latest) onto `device`; `C` is the network's config type
    /// ([`RgbdUnetConfig`] or [`ThreeStreamSegConfig`]).
    ///
    /// # Errors
    /// When the directory, its `config.json` or its weights are missing or
    /// do not fit one another.
    pub fn load_as<C: SegmenterConfig<Model = M>>(
        run: &Path,
        device: &Device,
    ) -> Result<Self, RunError> {
        let files = RunFiles::open(run)?;
        let task: SavedNetwork<C> = files.read_task(C::kind())?;
        task.model
            .validate()
            .map_err(|e| e.within("model"))
            .and_then(|()| {
                if task.model.num_classes() == task.class_ids.len() + 1 {
                    Ok(())
                } else {
                    Err(ConfigError::new(
                        "model.num_classes",
                        format!(
                            "{} classes for {} objects + background",
                            task.model.num_classes(),
                            task.class_ids.len()
                        ),
                    ))
                }
            })
            .and_then(|()| task.input.validate())
            .and_then(|()| task.input.fits(task.model.min_input_side()))
            .map_err(|e| files.config_error(e.to_string()))?;
        Ok(Self {
            model: files.load_best_weights(task.model.build(device))?,
            class_ids: task.class_ids,
            aliases: task.aliases,
            input: task.input,
        })
    }

    /// The class map of one frame at its own size (0 = background, `k` =
    /// object `class_ids[k − 1]`), row-major.
    ///
    /// # Errors
    /// As [`frame_input`] and [`class_map`].
    pub fn segment(&self, frame: &Frame, device: &Device) -> Result<Vec<u8>, RunError> {
        let (rgb, depth) = frame_input(frame, &self.input, device)?;
        Ok(class_map(
            self.model.logits(rgb, depth),
            [frame.width(), frame.height()],
        )?)
    }

    /// The object id of every pixel of `frame` (0 = background), row-major
    /// at its own size; a merged look-alike reads as the object whose class
    /// it shares.
    ///
    /// # Errors
    /// As [`Trained::segment`].
    pub fn object_map(&self, frame: &Frame, device: &Device) -> Result<Vec<u32>, RunError> {
        Ok(self
            .segment(frame, device)?
            .into_iter()
            .map(|k| match usize::from(k) {
                0 => 0,
                k => self.class_ids.get(k - 1).copied().unwrap_or(0),
            })
            .collect())
    }
}

impl Trained<RgbdUnet> {
    /// Loads a run of the two-branch U-Net (`posekit train rgbd-unet`).
    ///
    /// # Errors
    /// As [`Trained::load_as`].
    pub fn load(run: &Path, device: &Device) -> Result<Self, RunError> {
        Self::load_as::<RgbdUnetConfig>(run, device)
    }
}
