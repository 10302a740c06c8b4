//! The training tasks of posekit's networks.
//!
//! | network | loop | why |
//! |---|---|---|
//! | RGB-D classifier ([`rgbd_classifier`]) | [`crate::Trainer`] | one supervised loss per batch |
pub mod rgbd_classifier;
