//! # posekit-metrics
//!
//! The evaluation metrics of 6D pose estimation, as pure functions first and
//! accumulators second, with units in the names:
//!
//! - pose errors per instance ([`pose_errors`]): ADD, ADD-S (exact, k-d
//!   tree), ADD(-S) by a per-object symmetry flag, 2D projection error with
//!   the perspective division, rotation and translation errors, n°/n cm;
//! - the YCB-Video AUC exactly as the YCB toolbox computes it ([`auc`]);
//! - [`PoseEvaluator`]: per-object and pooled ("ALL") accuracy under the
//!   standard thresholds (ADD(-S) < 10% of the diameter, ADD-S < 2 cm, 2D
//!   projection < 5 px, 5°5cm) and AUCs;
//! - segmentation and classification ([`ConfusionMatrix`]): per-class IoU,
//!   mIoU, per-class pixel accuracy, mPA, accuracy;
//! - detection AP at an IoU threshold, VOC all-point interpolation
//!   ([`detection`]);
//! - report types that print as Markdown tables and serialise to JSON
//!   ([`report`]).
//!
//! Poses are object→camera with translations in metres
//! (`posekit_geometry::Pose`); model points are converted to metres once,
//! with their unit stated, in [`ObjectModel::new`].
//!
//! ## Measured speed
//! `cargo bench -p posekit-metrics --bench metrics` on the project's 2-core
//! machine (December 2026), 2621-point YCB-Video model: ADD 14.5 µs, ADD-S
//! 0.72 ms (exact, k-d tree), building the [`ObjectModel`] 0.22 ms
//! (`docs/performance.md`).
#![warn(missing_docs)]

pub mod auc;
pub mod confusion;
pub mod detection;
pub mod error;
pub mod model;
pub mod pose_errors;
pub mod pose_eval;
pub mod report;

pub use auc::{accuracy_below, ycb_auc};
pub use confusion::{ConfusionMatrix, SegmentationReport};
pub use detection::{DetectionEvaluator, DetectionReport, GroundTruthBox};
pub use error::MetricsError;
pub use model::ObjectModel;
pub use pose_errors::{
    add_m, add_or_add_s_m, add_s_m, proj_2d_px, rotation_error_deg, translation_error_m,
    within_deg_cm,
};
pub use pose_eval::{InstanceErrors, PoseEvaluator, PoseMetricsConfig};
pub use report::{PoseReport, PoseRow};
