//! Reading a trained run's directory: what a network needs to run again.
//!
//! A run directory (written by `posekit-train`) holds:
//!
//! ```text
//! RUN/config.json            {"task": {...}, "train": {...}}: the network's settings under "task"
//! RUN/best/model.safetensors the weights of the best epoch, with RUN/best/state.json
//! RUN/checkpoint/...         the latest epoch (used when the run kept no best)
//! ```
//!
//! [`RunFiles`] reads the task section and the weights; each pose network's
//! `Trained::load` builds on it, so a crate that only runs networks needs
//! no training crate.
//!
//! ```no_run
//! use std::path::Path;
//!
//! use burn::tensor::Device;
//! use posekit_data::bop::BopDataset;
//! use posekit_models::keypoint_voting::Trained;
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let device = Device::flex();
//! // A run of `posekit train keypoint-voting --out runs/kpv`.
//! let trained = Trained::load(Path::new("runs/kpv"), &device)?;
//! // A frame: here one of a BOP dataset; any colour image with its
//! // intrinsics in a `Frame` will do.
//! let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
//! for estimate in trained.estimate(&frame, &device)? {
//!     println!("object {}: {:?} (score {:.2})", estimate.obj_id, estimate.pose, estimate.score);
//! }
//! # Ok(())
//! # }
//! ```

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::{ModuleSnapshot, SafetensorsStore};

use crate::decode_error::DecodeError;

/// The weights file inside a checkpoint directory.
pub const MODEL_FILE: &str = "model.safetensors";
/// Progress, history and best metric; its presence marks a complete
/// checkpoint.
pub const STATE_FILE: &str = "state.json";
/// The effective configuration of the run.
pub const CONFIG_FILE: &str = "config.json";
/// The checkpoint of the latest completed epoch.
pub const LATEST_DIR: &str = "checkpoint";
/// The checkpoint of the epoch with the best validation metric.
pub const BEST_DIR: &str = "best";

/// Why a trained run could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A file could not be read.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The run directory, its config or its weights are incomplete, corrupt
    /// or do not fit one another.
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file or directory at fault.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A frame could not be prepared for the network.
    #[error(transparent)]
    Data(#[from] posekit_data::DatasetError),
    /// The network's outputs could not be decoded.
    #[error(transparent)]
    Decode(#[from] DecodeError),
    /// Settings out of range (the caller's, or a run's that parse but do
    /// not fit the network).
    #[error(transparent)]
    Config(#[from] posekit_nn::ConfigError),
}

/// The files of one run directory, for reading.
#[derive(Debug, Clone)]
pub struct RunFiles {
    root: PathBuf,
}

impl RunFiles {
    /// Opens an existing run directory.
    pub fn open(root: impl Into<PathBuf>) -> Result<Self, RunError> {
        let root = root.into();
        if !root.is_dir() {
            return Err(RunError::Checkpoint {
                path: root,
                reason: "no such run directory".into(),
            });
        }
        Ok(Self { root })
    }

    /// The files of `root`, a directory the caller has created or opened.
    pub fn at(root: impl Into<PathBuf>) -> Self {
        Self { root: root.into() }
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// The directory of a checkpoint (`LATEST_DIR` or `BEST_DIR`) if a
    /// complete one exists; an interrupted swap leaves the previous one as
    /// `NAME.old`.
    pub fn checkpoint_dir(&self, name: &str) -> Option<PathBuf> {
        let dir = self.root.join(name);
        if dir.join(STATE_FILE).is_file() {
            return Some(dir);
        }
        let old = self.root.join(format!("{name}.old"));
        old.join(STATE_FILE).is_file().then_some(old)
    }

    /// The task section of the run's `config.json` as `T`; `kind` (such as
    /// `"a keypoint-voting"`) names the network in the error when it does
    /// not parse as one.
    pub fn read_task<T: serde::de::DeserializeOwned>(&self, kind: &str) -> Result<T, RunError> {
        let path = self.root.join(CONFIG_FILE);
        let text = fs::read_to_string(&path).map_err(|source| RunError::Io {
            path: path.clone(),
            source,
        })?;
        let mut value: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| RunError::Checkpoint {
                path: path.clone(),
                reason: format!("corrupt run config: {e}"),
            })?;
        serde_json::from_value(value["task"].take()).map_err(|e| RunError::Checkpoint {
            path,
            reason: format!("not {kind} run: {e}"),
        })
    }

    /// A checkpoint's weights (`LATEST_DIR` or `BEST_DIR`) loaded into
    /// `model`, which must have the run's architecture: every parameter
    /// must be present with its shape.
    pub fn load_weights<M: Module>(&self, checkpoint: &str, model: M) -> Result<M, RunError> {
        let dir = self
            .checkpoint_dir(checkpoint)
            .ok_or_else(|| RunError::Checkpoint {
                path: self.root.join(checkpoint),
                reason: "no checkpoint in this run directory".into(),
            })?;
        let path = dir.join(MODEL_FILE);
        let bytes = fs::read(&path).map_err(|source| RunError::Io {
            path: path.clone(),
            source,
        })?;
        load_model_bytes(model, bytes).map_err(|reason| RunError::Checkpoint { path, reason })
    }

    /// The best checkpoint's weights loaded into `model`, or the latest
    /// ones when the run keeps no best (no validation set).
    pub fn load_best_weights<M: Module>(&self, model: M) -> Result<M, RunError> {
        let name = if self.checkpoint_dir(BEST_DIR).is_some() {
            BEST_DIR
        } else {
            LATEST_DIR
        };
        self.load_weights(name, model)
    }

    /// The error of a config that parses but does not fit itself (a class
    /// count that differs from the network's, say).
    pub fn config_error(&self, reason: String) -> RunError {
        RunError::Checkpoint {
            path: self.root.join(CONFIG_FILE),
            reason,
        }
    }
}

/// A module's parameters and buffers as SafeTensors bytes.
pub fn model_bytes<M: Module>(model: &M) -> Result<Vec<u8>, String> {
    let mut store = SafetensorsStore::from_bytes(None);
    model.save_into(&mut store).map_err(|e| e.to_string())?;
    store.get_bytes().map_err(|e| e.to_string())
}

/// Applies SafeTensors bytes written by [`model_bytes`] to `model`; every
/// parameter must be present with its shape.
pub fn load_model_bytes<M: Module>(mut model: M, bytes: Vec<u8>) -> Result<M, String> {
    let mut store = SafetensorsStore::from_bytes(Some(bytes));
    let result = model.load_from(&mut store).map_err(|e| e.to_string())?;
    if !result.errors.is_empty() {
        let list: Vec<String> = result.errors.iter().map(|e| e.to_string()).collect();
        return Err(format!(
            "weights do not fit the network: {}",
            list.join("; ")
        ));
    }
    if !result.missing.is_empty() {
        let list: Vec<&str> = result.missing.iter().map(|(p, _)| p.as_str()).collect();
        return Err(format!(
            "weights for {} tensors are missing: {}",
            list.len(),
            list.join(", ")
        ));
    }
    Ok(model)
}

/// A pose found in a frame by a trained network.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// The object's id in the run's dataset.
    pub obj_id: u32,
    /// Object → camera, metres.
    pub pose: posekit_geometry::Pose,
    /// The network's confidence in `[0, 1]` (what each network scores is
    /// in its `Trained::estimate`).
    pub score: f64,
}
