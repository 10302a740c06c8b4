//! # posekit-train
//!
//! The one training and evaluation path of posekit's networks.
//!
//! - [`Trainer`] runs a [`TrainTask`] into a run directory ([`RunDir`]):
//!   Adam with optional weight decay and gradient clipping, a learning-rate
//!   schedule, seeded and resumable (`config.json`, SafeTensors weights,
//!   optimizer state, metrics as JSON Lines and CSV, loss plots as PNG, the
//!   latest and the best checkpoint, all written atomically), skipping and
//!   counting non-finite steps.
//! - [`DeviceChoice`] picks `flex`, `ndarray`, `wgpu` or `cuda` at run time.
//! - [`tasks`] holds each network's batching, loss and validation metrics.
//! - [`plot`] draws line plots (loss curves, accuracy-vs-threshold curves).
#![warn(missing_docs)]

#[cfg(feature = "dashboard")]
pub mod dashboard;
pub mod device;
pub mod error;
pub mod evaluate;
pub mod files;
pub mod history;
pub mod plot;
pub mod progress;
pub mod run_dir;
pub mod settings;
pub mod tasks;
pub mod trainer;

pub use device::DeviceChoice;
pub use error::{Result, TrainError};
pub use history::{EpochRecord, StepRecord, TrainState};
pub use progress::Output;
pub use run_dir::{RunDir, Slot};
pub use trainer::{LrSchedule, OptimizerChoice, Outcome, Stage, TrainConfig, TrainTask, Trainer};
