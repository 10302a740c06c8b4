//! # posekit-data
//!
//! Dataset formats, a dataset doctor, the built-in synthetic generator, and
//! training targets and augmentation, with no deep-learning dependency.
#![warn(missing_docs)]

pub mod augment;
pub mod bop;
pub mod doctor;
pub mod error;
pub mod image_io;
pub mod linemod;
pub mod ply;
pub mod synth;
pub mod targets;
pub mod ycbv;

pub use error::{DatasetError, Result};
