//! The training tasks of posekit's networks.
//!
//! | network | loop | why |
//! |---|---|---|
//! | RGB-D classifier ([`rgbd_classifier`]) | [`crate::Trainer`] | one supervised loss per batch |
//! | SSD300 detector ([`ssd`]) | [`crate::Trainer`] | one supervised loss per batch (multibox with hard negatives) |
//! | DenseFusion pose network ([`densefusion`]) | [`crate::Trainer`] with a [`crate::Stage`] | the learning-rate decay and the refiner phase start when the validation distance crosses DenseFusion's margins |
//! | multi-task VGG16 pose network ([`multitask_vgg`]) | [`crate::Trainer`] | one supervised loss per batch (weighted MSE + dice) |
//! | RGB-D segmentation U-Net ([`rgbd_unet`]) | [`crate::Trainer`] | one supervised loss per batch (pixel cross-entropy) |
//! | keypoint-voting network ([`keypoint_voting`]) | [`crate::Trainer`] reading [`crate::Stage::epochs_done`] | one supervised loss per batch whose voting weight λ₂ grows per epoch |
//! | centre-voting network ([`center_voting`]) | [`crate::Trainer`] | one supervised loss per batch (the shape-match term on the batch's instances) |
pub mod center_voting;
pub mod densefusion;
pub mod keypoint_voting;
pub mod multitask_vgg;
pub mod rgbd_classifier;
pub mod rgbd_unet;
pub mod ssd;
