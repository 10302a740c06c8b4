//! The error type of training and evaluation.

use std::path::PathBuf;

use thiserror::Error;

/// What can go wrong while training, checkpointing or evaluating.
#[derive(Debug, Error)]
pub enum TrainError {
    /// A file or directory could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A run directory or checkpoint is incomplete or corrupt.
    #[error("{}: {reason}", path.display())]
    Checkpoint {
        /// The file or directory at fault.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A configuration value is out of range or a config file is malformed.
    #[error("config {field}: {reason}")]
    Config {
        /// The field (or file) at fault.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// The requested device is not compiled in or not available.
    #[error("device `{name}`: {reason}")]
    Device {
        /// The device as the user named it.
        name: String,
        /// Why it cannot be used.
        reason: String,
    },
    /// Reading or preparing the dataset failed.
    #[error(transparent)]
    Data(#[from] posekit_data::DatasetError),
    /// A network's outputs could not be decoded.
    #[error(transparent)]
    Decode(#[from] posekit_models::DecodeError),
    /// The dataset has nothing usable for this task.
    #[error("{}: {reason}", path.display())]
    EmptyData {
        /// The dataset root.
        path: PathBuf,
        /// What was missing.
        reason: String,
    },
    /// Too many consecutive steps had a non-finite loss.
    #[error(
        "{count} non-finite losses in a row, the last at step {step} (epoch {epoch}, batch {batch}, samples {samples:?}); stopping. Lower the learning rate, enable gradient clipping, or check those samples"
    )]
    NonFinite {
        /// Consecutive non-finite steps.
        count: usize,
        /// Global step of the last one.
        step: usize,
        /// Epoch (from 1).
        epoch: usize,
        /// Batch within the epoch (from 0).
        batch: usize,
        /// Dataset indices of the batch's samples.
        samples: Vec<usize>,
    },
    /// A tensor could not be copied to the host.
    #[error("reading {what} back from the device: {reason}")]
    Tensor {
        /// What was read.
        what: &'static str,
        /// The backend's message.
        reason: String,
    },
    /// Drawing a plot failed.
    #[error("{}: plotting failed: {reason}", path.display())]
    Plot {
        /// The PNG being written.
        path: PathBuf,
        /// The plotting backend's message.
        reason: String,
    },
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, TrainError>;

/// Wraps an I/O error with its path.
pub(crate) fn io_err(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> TrainError {
    let path = path.into();
    move |source| TrainError::Io { path, source }
}

impl From<posekit_models::run::RunError> for TrainError {
    fn from(e: posekit_models::run::RunError) -> Self {
        use posekit_models::run::RunError;
        match e {
            RunError::Io { path, source } => TrainError::Io { path, source },
            RunError::Checkpoint { path, reason } => TrainError::Checkpoint { path, reason },
            RunError::Data(e) => TrainError::Data(e),
            RunError::Decode(e) => TrainError::Decode(e),
            RunError::Config(e) => e.into(),
        }
    }
}

impl From<posekit_models::ConfigError> for TrainError {
    fn from(e: posekit_models::ConfigError) -> Self {
        TrainError::Config {
            field: e.field,
            reason: e.reason,
        }
    }
}
