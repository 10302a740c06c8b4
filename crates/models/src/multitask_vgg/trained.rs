//! A trained multi-task VGG16 run: loaded from its directory, estimating
//! the pose of an object from a colour frame and the object's mask.

use std::path::Path;

use burn::tensor::{Device, Tensor, TensorData};
use posekit_data::DatasetError;
use posekit_data::bop::{Frame, Instance};
use posekit_data::image_io::{DepthImage, Mask, RgbImage};
use posekit_data::targets::resize_frame;
use posekit_geometry::{DepthScale, Intrinsics, Pose};
use serde::Deserialize;

use super::decode::{NoPose, pose_from_output};
use super::model::{MultiTaskVgg, MultiTaskVggConfig};
use crate::decode_error::host_values;
use crate::input::extend_imagenet_planes;
use crate::run::{Estimate, RunError, RunFiles};

/// The input size of a run (its `input` section holds the training
/// crate's sample filters besides).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
pub struct FrameSize {
    /// Width the whole frame is resampled to.
    pub width: usize,
    /// Height the whole frame is resampled to.
    pub height: usize,
}

/// The part of a multi-task run's `config.json` task section that running
/// the network needs (the training crate writes more).
#[derive(Debug, Clone, Deserialize)]
struct SavedNetwork {
    model: MultiTaskVggConfig,
    input: FrameSize,
    class_ids: Vec<u32>,
}

/// A trained multi-task VGG16 network with its run's objects and input
/// size.
///
/// ```no_run
/// use std::path::Path;
///
/// use burn::tensor::Device;
/// use posekit_data::bop::BopDataset;
/// use posekit_models::multitask_vgg::Trained;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let device = Device::flex();
/// let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
/// // A run of `posekit train multitask-vgg --out runs/mt`; the frame's
/// // instance masks (here the dataset's) say where the objects are.
/// let trained = Trained::load(Path::new("runs/mt"), &device)?;
/// for e in trained.estimate(&frame, &device)? {
///     println!("object {}: {:?}", e.obj_id, e.pose);
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug)]
pub struct Trained {
    /// The network (best checkpoint, or the latest without validation).
    pub model: MultiTaskVgg,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Input size of the run.
    pub input: FrameSize,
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
        let task: SavedNetwork = files.read_task("a multitask-vgg")?;
        task.model
            .validate()
            .map_err(|e| files.config_error(e.within("model").to_string()))?;
        if task.input.width < 32 || task.input.height < 32 {
            return Err(files.config_error(format!(
                "input {}×{} must be at least 32×32",
                task.input.width, task.input.height
            )));
        }
        let model = files.load_best_weights(task.model.init(device))?;
        Ok(Self {
            model,
            class_ids: task.class_ids,
            input: task.input,
        })
    }

    /// The pose of the object under `mask` in a whole colour frame
    /// ([`pose_of_mask`] with this run's network and input size).
    ///
    /// # Errors
    /// A mask of another size than the image.
    pub fn estimate_masked(
        &self,
        rgb: &RgbImage,
        mask: &Mask,
        device: &Device,
    ) -> Result<Result<Pose, NoPose>, RunError> {
        pose_of_mask(&self.model, self.input, rgb, mask, device)
    }

    /// The pose of every instance of `frame` that is one of the run's
    /// objects and has a visible mask (from a segmenter, or the dataset's
    /// annotation); the score is 1 (the network has no confidence output).
    ///
    /// # Errors
    /// As [`Trained::estimate_masked`].
    pub fn estimate(&self, frame: &Frame, device: &Device) -> Result<Vec<Estimate>, RunError> {
        let mut found = Vec::new();
        for inst in &frame.instances {
            let Some(mask) = inst.mask_visib.as_ref().or(inst.mask.as_ref()) else {
                continue;
            };
            if !self.class_ids.contains(&inst.obj_id) {
                continue;
            }
            if let Ok(pose) = self.estimate_masked(&frame.rgb, mask, device)? {
                found.push(Estimate {
                    obj_id: inst.obj_id,
                    pose,
                    score: 1.0,
                });
            }
        }
        Ok(found)
    }
}

/// The pose that `model` gives the object under `mask` in a whole colour
/// frame (any size: both are resampled to `input`, as in training), or why
/// there is none. The network regresses the pose directly, so
/// no intrinsics are needed: it assumes the camera of its training
/// frames.
///
/// # Errors
/// A mask of another size than the image.
pub fn pose_of_mask(
    model: &MultiTaskVgg,
    input: FrameSize,
    rgb: &RgbImage,
    mask: &Mask,
    device: &Device,
) -> Result<Result<Pose, NoPose>, RunError> {
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    if (mask.width, mask.height) != (w, h) {
        return Err(RunError::Data(DatasetError::Config {
            field: "mask",
            reason: format!(
                "the mask is {}×{}, the image {w}×{h}",
                mask.width, mask.height
            ),
        }));
    }
    if !mask.data.iter().any(|&v| v) {
        return Ok(Err(NoPose::EmptyMask));
    }
    // A frame of the colour image alone (no depth, nominal camera): the
    // resampling only needs the pixels.
    let config = |field: &'static str| {
        move |e: posekit_geometry::GeometryError| {
            RunError::Data(DatasetError::Config {
                field,
                reason: e.to_string(),
            })
        }
    };
    let frame = Frame {
        scene_id: 0,
        im_id: 0,
        rgb: rgb.clone(),
        depth: DepthImage {
            width: w,
            height: h,
            data: vec![0; w * h],
        },
        depth_scale: DepthScale::new(1e-3).map_err(config("depth_scale"))?,
        intrinsics: Intrinsics::new(1.0, 1.0, w as f64 / 2.0, h as f64 / 2.0)
            .map_err(config("intrinsics"))?,
        instances: vec![Instance::of_mask(0, mask.clone())],
    };
    let (iw, ih) = (input.width, input.height);
    let crop = resize_frame(&frame, iw, ih)?;
    let Some(mask) = crop
        .masks
        .into_iter()
        .next()
        .filter(|m| m.data.iter().any(|&v| v))
    else {
        return Ok(Err(NoPose::EmptyMask));
    };
    let mut planes = Vec::with_capacity(3 * iw * ih);
    extend_imagenet_planes(&mut planes, &crop.rgb);
    let m: Vec<f32> = mask.data.iter().map(|&v| f32::from(u8::from(v))).collect();
    let t4 =
        |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [1, c, ih, iw]), device);
    let out = model.forward(t4(planes, 3), t4(m, 1));
    let t: Vec<f32> = host_values(out.translation.into_data(), "translations")?;
    let q: Vec<f32> = host_values(out.quaternion.into_data(), "quaternions")?;
    Ok(pose_from_output(&t, &q))
}
