//! The two-branch RGB-D object classifier of the UAV vision system
//! (the UAV-system paper).
//!
//! It tells apart objects with similar textures but different geometry (the
//! paper's example: a cup with its handle in view and the back of the same
//! cup). A colour branch and a depth branch each run four
//! convolution + max-pool stages and end in feature vectors of the same
//! size; the two vectors are multiplied element by element and a fully
//! connected layer gives the class scores.
//!
//! \[PAPER\]: two convolutional branches, features "after the fourth layer of
//! convolution" of the same dimension, element-wise product, a fully
//! connected layer. \[VAGUE\] in the paper, posekit's suggested instantiation
//! here: 3×3 convolutions of widths 32/64/128/256, ReLU, 2×2 max-pooling,
//! global average pooling to a 256-d vector per branch, one `Linear(256, K)`,
//! softmax cross-entropy.

//!
//! [`input`] crops a frame's instances as the network sees them;
//! [`Trained`] loads a run directory of `posekit train rgbd-classifier` and
//! tells which object each mask of a frame shows.

pub mod input;
mod model;
mod trained;

pub use input::{ClassifierSample, CropConfig, DEPTH_FAR, crop_instance, depth_channels};
pub use model::{RgbdClassifier, RgbdClassifierConfig, RgbdClassifierOutput};
pub use trained::{ClassPrediction, ClassifierArch, Trained, crop_tensors, predict};
