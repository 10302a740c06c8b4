//! The error type of the metrics crate.

use posekit_geometry::GeometryError;
use thiserror::Error;

/// What went wrong while computing a metric.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum MetricsError {
    /// A geometric step failed (empty or non-finite model, points behind
    /// the camera for the 2D projection error).
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    /// Two inputs that must match in length do not.
    #[error("{what}: length mismatch ({left} vs {right})")]
    LengthMismatch {
        /// What was compared.
        what: &'static str,
        /// First length.
        left: usize,
        /// Second length.
        right: usize,
    },
    /// A label outside `0..num_classes`.
    #[error("{what}: label {label} at index {index} is outside 0..{num_classes}")]
    LabelOutOfRange {
        /// Which input.
        what: &'static str,
        /// The label.
        label: usize,
        /// Its position.
        index: usize,
        /// The number of classes.
        num_classes: usize,
    },
    /// A parameter outside its valid range.
    #[error("invalid {name}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// An object id that was never registered with the evaluator.
    #[error("unknown object id {0}")]
    UnknownObject(u32),
    /// A report file that cannot be written or read.
    #[error("{}: {reason}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// What went wrong.
        reason: String,
    },
}

/// Short alias.
pub type Result<T> = std::result::Result<T, MetricsError>;
