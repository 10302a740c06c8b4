//! The error type of the data crate: every variant names the file at fault.

use std::path::{Path, PathBuf};

use thiserror::Error;

/// What went wrong while reading, writing or checking a dataset.
#[derive(Debug, Error)]
pub enum DatasetError {
    /// The file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The file's contents do not follow its format.
    #[error("{}: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, with a position where one is known.
        reason: String,
    },
    /// A required field or variable is absent.
    #[error("{}: missing {field}", path.display())]
    MissingField {
        /// The file.
        path: PathBuf,
        /// The field, variable or key.
        field: String,
    },
    /// An object id that the dataset's models do not define.
    #[error("{}: unknown object id {obj_id}", path.display())]
    UnknownObject {
        /// The file that refers to it.
        path: PathBuf,
        /// The id.
        obj_id: u32,
    },
    /// A configuration value is out of range (no file involved).
    #[error("invalid {field}: {reason}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// A geometric value in the file is invalid (not a rotation, NaN, …).
    #[error("{}: {source}", path.display())]
    Geometry {
        /// The file.
        path: PathBuf,
        /// The geometric error.
        #[source]
        source: posekit_geometry::GeometryError,
    },
}

/// Short alias.
pub type Result<T> = std::result::Result<T, DatasetError>;

impl DatasetError {
    /// A format error for `path`.
    pub fn format(path: impl AsRef<Path>, reason: impl Into<String>) -> Self {
        DatasetError::Format {
            path: path.as_ref().to_path_buf(),
            reason: reason.into(),
        }
    }

    /// A missing-field error for `path`.
    pub fn missing(path: impl AsRef<Path>, field: impl Into<String>) -> Self {
        DatasetError::MissingField {
            path: path.as_ref().to_path_buf(),
            field: field.into(),
        }
    }

    /// Wraps a geometry error with the file it came from.
    pub fn geometry(path: impl AsRef<Path>, source: posekit_geometry::GeometryError) -> Self {
        DatasetError::Geometry {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// The file the error is about (empty for configuration errors).
    pub fn path(&self) -> &Path {
        match self {
            DatasetError::Config { .. } => Path::new(""),
            DatasetError::Io { path, .. }
            | DatasetError::Format { path, .. }
            | DatasetError::MissingField { path, .. }
            | DatasetError::UnknownObject { path, .. }
            | DatasetError::Geometry { path, .. } => path,
        }
    }
}

/// Reads a whole file, naming it in the error.
pub(crate) fn read_bytes(path: &Path) -> Result<Vec<u8>> {
    std::fs::read(path).map_err(|source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Reads a UTF-8 text file, naming it in the error; a byte-order mark is
/// skipped.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = read_bytes(path)?;
    let text = String::from_utf8(bytes)
        .map_err(|e| DatasetError::format(path, format!("not UTF-8 text: {e}")))?;
    Ok(match text.strip_prefix('\u{feff}') {
        Some(rest) => rest.to_string(),
        None => text,
    })
}

/// Writes a file atomically (temporary file in the same folder, then
/// rename), creating parent folders.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let io = |source| DatasetError::Io {
        path: path.to_path_buf(),
        source,
    };
    if let Some(parent) = path.parent() {
        std::fs::create_dir_all(parent).map_err(io)?;
    }
    let tmp = path.with_extension(format!(
        "{}.tmp",
        path.extension().and_then(|e| e.to_str()).unwrap_or("")
    ));
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}
