//! # posekit
//!
//! 6D object pose estimation in pure Rust. This facade re-exports the member
//! crates under short names:
//!
//! - [`geometry`]: poses, cameras, PnP, RANSAC voting, boxes
//!   (`posekit-geometry`);
//! - [`metrics`]: ADD, ADD-S, AUC, 2D projection, segmentation, detection and
//!   classification metrics with report types (`posekit-metrics`);
//! - [`data`]: BOP, YCB-Video, LINEMOD and PLY formats, the dataset doctor,
//!   the built-in synthetic generator, training targets and augmentation
//!   (`posekit-data`).
//!
//! See the README for the two commands that run the demo and the tests.
#![warn(missing_docs)]

pub use posekit_data as data;
pub use posekit_geometry as geometry;
pub use posekit_metrics as metrics;
