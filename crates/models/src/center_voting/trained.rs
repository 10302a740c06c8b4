//! A trained centre-voting run: loaded from its directory, estimating the
//! poses of every instance of its objects in a frame.

use std::path::Path;

use burn::tensor::Device;
use posekit_data::bop::Frame;
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::decode::{CenterHostOutput, CenterInference, CenterInstance, estimate_instances};
use super::model::{CenterVoting, CenterVotingConfig};
use crate::input::frame_input;
use crate::run::{Estimate, RunError, RunFiles};
use posekit_nn::ConfigError;

/// Input size of the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CenterInputConfig {
    /// Width, pixels. \[PAPER\] 640.
    pub width: usize,
    /// Height, pixels. \[PAPER\] 480.
    pub height: usize,
}

impl Default for CenterInputConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
        }
    }
}

impl CenterInputConfig {
    /// Checks the size.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.width == 0 || self.height == 0 || self.width > 4096 || self.height > 4096 {
            return Err(ConfigError {
                field: "input".into(),
                reason: format!("{}×{} must be within 1..=4096", self.width, self.height),
            });
        }
        Ok(())
    }
}

/// The part of a centre-voting run's `config.json` task section that
/// running the network needs (the training crate writes more).
#[derive(Debug, Clone, Deserialize)]
struct SavedNetwork {
    model: CenterVotingConfig,
    input: CenterInputConfig,
    inference: CenterInference,
    class_ids: Vec<u32>,
}

/// A trained centre-voting network with what its run knows: the classes'
/// objects, the input size and the voting settings.
///
/// ```no_run
/// use std::path::Path;
///
/// use burn::tensor::Device;
/// use posekit_data::bop::BopDataset;
/// use posekit_models::center_voting::Trained;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let device = Device::flex();
/// let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
/// // A run of `posekit train center-voting --out runs/cv`.
/// let trained = Trained::load(Path::new("runs/cv"), &device)?;
/// for e in trained.estimate(&frame, &device)? {
///     println!("object {}: {:?} (score {:.2})", e.obj_id, e.pose, e.score);
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug)]
pub struct Trained {
    /// The network (best checkpoint, or the latest without validation).
    pub model: CenterVoting,
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// Input size of the run.
    pub input: CenterInputConfig,
    /// Voting.
    pub inference: CenterInference,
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
        let task: SavedNetwork = files.read_task("a centre-voting")?;
        task.model
            .validate()
            .map_err(|e| files.config_error(e.within("model").to_string()))?;
        task.input
            .validate()
            .map_err(|e| files.config_error(e.to_string()))?;
        if task.class_ids.len() != task.model.num_objects {
            return Err(files.config_error(format!(
                "{} objects for a network of {}",
                task.class_ids.len(),
                task.model.num_objects
            )));
        }
        let model = files.load_best_weights(task.model.init(device))?;
        Ok(Self {
            model,
            class_ids: task.class_ids,
            input: task.input,
            inference: task.inference,
        })
    }

    /// The network's outputs for `frame`, resampled to the run's input
    /// size as in training, with the intrinsics of the resampled image.
    ///
    /// # Errors
    /// When the frame cannot be resampled or the outputs read back.
    pub fn outputs(
        &self,
        frame: &Frame,
        device: &Device,
    ) -> Result<(CenterHostOutput, posekit_geometry::Intrinsics), RunError> {
        let (w, h) = (self.input.width, self.input.height);
        let (rgb, intrinsics) = frame_input(frame, w, h, device)?;
        let out = CenterHostOutput::from_batch(self.model.forward(rgb))?
            .pop()
            .ok_or(crate::DecodeError::Shape {
                what: "centre-voting outputs",
                reason: "an empty batch".into(),
            })?;
        Ok((out, intrinsics))
    }

    /// Every instance found in `frame` ([`estimate_instances`]: one RANSAC
    /// voting layer for the centres, the depth and the rotations), with a
    /// fixed seed, so the same frame gives the same instances.
    ///
    /// # Errors
    /// As [`Trained::outputs`].
    pub fn instances(
        &self,
        frame: &Frame,
        device: &Device,
    ) -> Result<Vec<CenterInstance>, RunError> {
        let (out, intrinsics) = self.outputs(frame, device)?;
        let mut rng = StdRng::seed_from_u64(0);
        Ok(estimate_instances(
            &out,
            &intrinsics,
            &self.inference,
            &mut rng,
        )?)
    }

    /// The instances found in `frame` under their object ids; the score is
    /// the quaternion consensus times the mean class probability.
    ///
    /// # Errors
    /// As [`Trained::outputs`].
    pub fn estimate(&self, frame: &Frame, device: &Device) -> Result<Vec<Estimate>, RunError> {
        Ok(self
            .instances(frame, device)?
            .into_iter()
            .filter_map(|i| {
                let obj_id = *self.class_ids.get(i.class.checked_sub(1)?)?;
                Some(Estimate {
                    obj_id,
                    pose: i.pose,
                    score: i.score,
                })
            })
            .collect())
    }
}
