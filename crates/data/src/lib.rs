//! # posekit-data
//!
//! Dataset formats, a dataset doctor, the built-in synthetic generator, and
//! training targets and augmentation, with no deep-learning dependency.
//! Every format is documented field by field in `datasets-spec/`.
//!
//! - [`bop`]: BOP read and write (models, `models_info.json`, scenes,
//!   masks, `scene_gt_info`), results CSV read and write;
//! - [`ycbv`]: YCB-Video native frames (MAT-file meta), point sets, image
//!   sets, conversion to BOP;
//! - [`linemod`]: LINEMOD in DenseFusion's layout, conversion to BOP;
//! - [`ply`]: PLY meshes, ASCII and binary;
//! - [`doctor`]: dataset checks, including pose consistency;
//! - [`synth`]: the software-rasterised synthetic BOP generator;
//! - [`targets`], [`augment`]: training targets and augmentation.
//!
//! Every reader returns a [`DatasetError`] naming the file and the problem
//! for missing, truncated or corrupt files, wrong bit depths, mismatched
//! image sizes, NaN and unknown object ids; nothing panics on user data.
//!
//! ## Measured speed
//! `cargo bench -p posekit-data --bench synth` (2-core machine, December
//! 2026): one 640×480 frame with three ~10k-triangle objects renders in
//! 35 ms (~28 frames/s) and renders + writes as BOP PNGs in 67 ms.
#![warn(missing_docs)]

pub mod augment;
pub mod bop;
pub mod doctor;
pub mod error;
pub mod image_io;
pub mod linemod;
pub mod mat;
pub mod ply;
pub mod synth;
pub mod targets;
pub mod ycbv;

pub use error::{DatasetError, Result};
