//! A trained keypoint-voting run: loaded from its directory, estimating
//! the poses of its objects in a frame.

use std::path::Path;

use burn::tensor::Device;
use nalgebra::Point3;
use posekit_data::bop::Frame;
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::decode::{HostOutput, KeypointInference, KeypointPose, NotFound, estimate_poses};
use super::model::{KeypointVoting, KeypointVotingConfig};
use crate::decode_error::host_values;
use crate::input::frame_input;
use crate::run::{Estimate, RunError, RunFiles};
use posekit_nn::ConfigError;

/// The input size frames are resampled to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointInputConfig {
    /// Width, a multiple of 32. \[PAPER\] 640.
    pub width: usize,
    /// Height, a multiple of 32. \[PAPER\] 480.
    pub height: usize,
}

impl Default for KeypointInputConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
        }
    }
}

impl KeypointInputConfig {
    /// Checks that the sizes suit the pyramid.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.width == 0
            || self.height == 0
            || !self.width.is_multiple_of(32)
            || !self.height.is_multiple_of(32)
        {
            return Err(ConfigError {
                field: "input".into(),
                reason: format!(
                    "{}×{} must be positive multiples of 32 (the pyramid's 1/32 level)",
                    self.width, self.height
                ),
            });
        }
        Ok(())
    }
}

/// The part of a keypoint-voting run's `config.json` task section that
/// running the network needs (the training crate writes more).
#[derive(Debug, Clone, Deserialize)]
struct SavedNetwork {
    model: KeypointVotingConfig,
    input: KeypointInputConfig,
    inference: KeypointInference,
    class_ids: Vec<u32>,
    /// The objects' keypoints (object frame, metres).
    object_keypoints: Vec<Vec<[f64; 3]>>,
}

/// A trained keypoint-voting network with what its run knows: the classes'
/// objects and keypoints, the input size and the voting settings.
///
/// ```no_run
/// use std::path::Path;
///
/// use burn::tensor::Device;
/// use posekit_data::bop::BopDataset;
/// use posekit_models::keypoint_voting::Trained;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let device = Device::flex();
/// let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
/// // A run of `posekit train keypoint-voting --out runs/kpv`.
/// let trained = Trained::load(Path::new("runs/kpv"), &device)?;
/// for e in trained.estimate(&frame, &device)? {
///     println!("object {}: {:?} (score {:.2})", e.obj_id, e.pose, e.score);
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug)]
pub struct Trained {
    /// The network (best checkpoint, or the latest without validation).
    pub model: KeypointVoting,
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// Keypoints of each class's object (object frame, metres).
    pub keypoints: Vec<Vec<Point3<f64>>>,
    /// Input size of the run.
    pub input: KeypointInputConfig,
    /// Voting and PnP.
    pub inference: KeypointInference,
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
        let task: SavedNetwork = files.read_task("a keypoint-voting")?;
        task.model
            .validate()
            .map_err(|e| files.config_error(e.within("model").to_string()))?;
        task.input
            .validate()
            .map_err(|e| files.config_error(e.to_string()))?;
        if task.class_ids.len() != task.model.num_objects
            || task.object_keypoints.len() != task.class_ids.len()
            || task
                .object_keypoints
                .iter()
                .any(|k| k.len() != task.model.num_keypoints)
        {
            return Err(files.config_error(format!(
                "{} objects and {} keypoint sets for a network of {} objects × {} keypoints",
                task.class_ids.len(),
                task.object_keypoints.len(),
                task.model.num_objects,
                task.model.num_keypoints
            )));
        }
        let model = files.load_best_weights(task.model.init(device))?;
        Ok(Self {
            model,
            class_ids: task.class_ids,
            keypoints: task
                .object_keypoints
                .iter()
                .map(|k| k.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect())
                .collect(),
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
    ) -> Result<(HostOutput, posekit_geometry::Intrinsics), RunError> {
        let (w, h) = (self.input.width, self.input.height);
        let (rgb, intrinsics) = frame_input(frame, w, h, device)?;
        let out = self.model.forward(rgb);
        Ok((
            HostOutput {
                size: [w, h],
                seg: host_values(out.seg.into_data(), "class logits")?,
                vectors: host_values(out.vectors.into_data(), "direction vectors")?,
            },
            intrinsics,
        ))
    }

    /// The pose of each class's object in `frame` (at `k − 1` for class
    /// `k`), or why it has none: RANSAC voting of the keypoints and EPnP
    /// ([`estimate_poses`]), with a fixed seed, so the same frame gives
    /// the same poses.
    ///
    /// # Errors
    /// As [`Trained::outputs`].
    pub fn estimate_all(
        &self,
        frame: &Frame,
        device: &Device,
    ) -> Result<Vec<Result<KeypointPose, NotFound>>, RunError> {
        let (out, intrinsics) = self.outputs(frame, device)?;
        let mut rng = StdRng::seed_from_u64(0);
        Ok(estimate_poses(
            &out,
            &self.keypoints,
            &intrinsics,
            &self.inference,
            &mut rng,
        ))
    }

    /// The objects found in `frame` with their poses; the score is the
    /// mean inlier share of the keypoint votes.
    ///
    /// # Errors
    /// As [`Trained::outputs`].
    pub fn estimate(&self, frame: &Frame, device: &Device) -> Result<Vec<Estimate>, RunError> {
        Ok(self
            .estimate_all(frame, device)?
            .into_iter()
            .zip(&self.class_ids)
            .filter_map(|(p, &obj_id)| {
                p.ok().map(|p| Estimate {
                    obj_id,
                    pose: p.pose,
                    score: p.score,
                })
            })
            .collect())
    }
}
