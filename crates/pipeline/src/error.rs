//! Why the pipeline could not process a frame.

use std::path::PathBuf;

use posekit_data::DatasetError;
use posekit_models::{ConfigError, RunError};

/// Why a pipeline call failed.
#[derive(Debug, thiserror::Error)]
pub enum PipelineError {
    /// A trained network could not be loaded or run.
    #[error(transparent)]
    Run(#[from] RunError),
    /// Settings out of range, or networks that do not fit together.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// A frame or file could not be read.
    #[error(transparent)]
    Data(#[from] DatasetError),
    /// A stage returned something that does not fit the frame.
    #[error("{stage}: {reason}")]
    Stage {
        /// The stage.
        stage: &'static str,
        /// What does not fit.
        reason: String,
    },
    /// A picture could not be drawn or written.
    #[error("{}: {reason}", path.display())]
    Picture {
        /// The file.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// The pipeline's result type.
pub type Result<T> = std::result::Result<T, PipelineError>;
