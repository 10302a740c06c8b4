//! The one error type of the geometry crate.

use thiserror::Error;

/// What went wrong in a geometric computation.
///
/// Degenerate input (too few points, collinear points, NaN, points behind the
/// camera) is reported through this type; no function of this crate panics on
/// user data or returns a silent zero pose.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeometryError {
    /// Fewer inputs than the algorithm needs.
    #[error("{what}: needs at least {needed} points, got {got}")]
    TooFewPoints {
        /// The algorithm or argument.
        what: &'static str,
        /// Minimum number of points.
        needed: usize,
        /// Number given.
        got: usize,
    },
    /// Two inputs that must have the same length do not.
    #[error("{what}: length mismatch ({left} vs {right})")]
    LengthMismatch {
        /// What was compared.
        what: &'static str,
        /// Length of the first input.
        left: usize,
        /// Length of the second input.
        right: usize,
    },
    /// A NaN or infinite value where a finite one is required.
    #[error("{what}: non-finite value at index {index}")]
    NonFinite {
        /// The argument holding the value.
        what: &'static str,
        /// Index of the first offending element.
        index: usize,
    },
    /// A geometric configuration the algorithm cannot solve (collinear or
    /// coincident points, parallel rays, a singular system).
    #[error("{what}: degenerate configuration: {reason}")]
    Degenerate {
        /// The algorithm.
        what: &'static str,
        /// Why the configuration is degenerate.
        reason: String,
    },
    /// A 3D point at or behind the camera plane where a projection is needed.
    #[error("{what}: point {index} has depth {depth} m, not in front of the camera")]
    BehindCamera {
        /// The operation.
        what: &'static str,
        /// Index of the point.
        index: usize,
        /// Its camera-frame depth.
        depth: f64,
    },
    /// A parameter outside its valid range.
    #[error("invalid {name}: {reason}")]
    InvalidParameter {
        /// Parameter name.
        name: &'static str,
        /// What is wrong with it.
        reason: String,
    },
    /// RANSAC found no hypothesis with enough support.
    #[error("{what}: no consensus ({reason})")]
    NoConsensus {
        /// The algorithm.
        what: &'static str,
        /// Details (best support found, requirement).
        reason: String,
    },
}

/// Short alias used throughout the crate.
pub type Result<T> = std::result::Result<T, GeometryError>;

/// Checks that every coordinate of every point is finite.
pub(crate) fn check_finite<const D: usize>(
    what: &'static str,
    points: &[nalgebra::Point<f64, D>],
) -> Result<()> {
    match points
        .iter()
        .position(|p| p.coords.iter().any(|c| !c.is_finite()))
    {
        Some(index) => Err(GeometryError::NonFinite { what, index }),
        None => Ok(()),
    }
}

/// Checks that a parameter is finite and strictly positive.
pub(crate) fn check_positive(name: &'static str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(GeometryError::InvalidParameter {
            name,
            reason: format!("must be finite and > 0, got {value}"),
        })
    }
}

/// Checks that a parameter is finite and in `[lo, hi]`.
pub(crate) fn check_range(name: &'static str, value: f64, lo: f64, hi: f64) -> Result<()> {
    if value.is_finite() && (lo..=hi).contains(&value) {
        Ok(())
    } else {
        Err(GeometryError::InvalidParameter {
            name,
            reason: format!("must be in [{lo}, {hi}], got {value}"),
        })
    }
}
