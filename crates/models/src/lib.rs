//! # posekit-models
//!
//! The networks of posekit's papers, built from [`posekit_nn`]'s blocks and
//! backbones. Each network has a config (every open choice of its paper is a
//! field, tagged in its doc comment as docs/papers.md explains), a named output
//! struct and a `# Shapes` section.
//!
//! - [`rgbd_classifier`]: the two-branch RGB-D object classifier of the UAV
//!   system (the UAV-system paper).
//! - [`densefusion`]: the UAV system's RGB-D pose network, DenseFusion with
//!   a ResNet-18-PPM-RRB colour stream, and its iterative refiner (the UAV-system paper).
//! - [`ssd`]: the UAV system's detector, SSD300 on VGG16 as torchvision's
//!   `ssd300_vgg16`, with its default boxes, box coder, matcher and
//!   post-processing (the UAV-system paper).
//! - [`multitask_vgg`]: the multi-task VGG16 pose network, direct
//!   translation and quaternion regression from an image and a mask with an
//!   auxiliary mask decoder (the multi-task VGG paper).
//! - [`rgbd_unet`]: the UAV system's two-branch RGB-D segmentation U-Net
//!   with a pyramid pooling module and refinement residual blocks (the UAV-system paper).
//! - [`center_voting`]: the centre-voting network, EfficientDet with a
//!   BiFPN over P2–P7 decoded to full resolution: per-pixel classes, centre
//!   directions, centre depth and quaternions (the centre-voting paper).
//! - [`keypoint_voting`]: the keypoint-voting network, per-pixel classes
//!   and keypoint direction fields from a ResNet-50 v2 feature pyramid, or
//!   PVNet's ResNet-18 design (the keypoint-voting paper).
//! - [`three_stream_seg`]: the hybrid network's three-stream RGB-D
//!   segmentation (RGB, depth and fused streams with cross-modal and
//!   cross-layer modules, max-unpooling decoders; the three-stream paper).
//! - [`segmentation`]: running either segmentation network on a frame.
//! - [`three_stream_pose`]: the hybrid network's pose stage, RGB, mask and
//!   point features recalibrated by CBAM, DenseFusion's heads and refiner
//!   (the three-stream paper).
//!
//! Running a trained network needs nothing else: each pose network's
//! `Trained::load(run_dir, device)` reads a run directory written by
//! `posekit-train` ([`run::RunFiles`]) and `estimate(frame, device)` gives
//! its poses ([`Estimate`]); the decoders from outputs to poses are plain
//! functions (each network's `decode`, [`dense_pose`] for the networks on
//! DenseFusion's scheme).
#![warn(missing_docs)]

pub mod center_voting;
pub mod decode_error;
pub mod dense_pose;
pub mod densefusion;
pub mod input;
pub mod keypoint_voting;
pub mod multitask_vgg;
pub mod rgbd_classifier;
pub mod rgbd_unet;
pub mod run;
pub mod segmentation;
pub mod ssd;
pub mod three_stream_pose;
pub mod three_stream_seg;

pub use center_voting::{
    CenterDepth, CenterHeadLayout, CenterVoting, CenterVotingConfig, CenterVotingOutput,
};
pub use decode_error::DecodeError;
pub use densefusion::{
    ColorStream, ColorStreamConfig, ColorStreamVariant, DenseFusion, DenseFusionPoseNet,
    DenseFusionPoseNetConfig, DensePoseInput, DensePoseModel, PoseNetOutput, PoseRefineNet,
    PoseRefineNetConfig, PoseRefineOutput,
};
pub use keypoint_voting::{
    KeypointBackbone, KeypointVoting, KeypointVotingConfig, KeypointVotingOutput, PyramidSource,
};
pub use multitask_vgg::{
    FeaturePool, HeadLayout, MaskInput, MultiTaskVgg, MultiTaskVggConfig, MultiTaskVggOutput,
};
pub use posekit_nn::ConfigError;
pub use rgbd_classifier::{RgbdClassifier, RgbdClassifierConfig, RgbdClassifierOutput};
pub use rgbd_unet::{BranchFusion, RgbdUnet, RgbdUnetConfig};
pub use run::{Estimate, RunError, RunFiles};
pub use ssd::{Ssd300, Ssd300Config, SsdError, SsdOutput};
pub use three_stream_pose::{
    CbamPoseNet, CbamPoseNetConfig, PointAttentionAt, ThreeStreamPose, ThreeStreamPoseConfig,
};
pub use three_stream_seg::{
    FusedStreamInput, InitialFusion, SkipMerge, ThreeStreamSeg, ThreeStreamSegConfig,
};
