//! Training and running the hybrid three-stream network (the three-stream paper;
//! the three-stream paper): the CM/CL segmentation stage
//! ([`posekit_models::ThreeStreamSeg`]) and the CBAM pose stage
//! ([`posekit_models::ThreeStreamPose`]), trained separately as the paper
//! does ("not an end-to-end network").
//!
//! - Segmentation runs on the segmentation tasks of
//!   [`super::segmentation`], which serve every RGB-D segmenter: whole frames
//!   resampled to the input size, per-pixel cross-entropy (\[DF\] the
//!   paper's loss is not given), mIoU and the paper's label-image scores
//!   (aHash, dHash, pHash, histogram similarity) at the frame's size.
//! - The pose stage runs on DenseFusion's schedule and loss
//!   ([`super::dense_pose`]: the confidence-weighted loss, the margin
//!   decay, the refiner phase; \[PAPER\] "the identical loss function
//!   utilized in the Densefusion framework"), with the mask crops and the
//!   paper's adaptive point count ([`AdaptivePoints`]).
//! - [`ThreeStreamSystem`] chains them as the paper's inference does: the
//!   segmentation's regions (connected, per class) are the masks the pose
//!   stage crops.

mod eval;

use std::path::Path;

use burn::tensor::Device;
use posekit_models::{ThreeStreamPose, ThreeStreamSeg, ThreeStreamSegConfig};

use super::common::ClassWeighting;
pub use super::dense_pose::AdaptivePoints;
use super::dense_pose::{
    DenseFusionSchedule, DensePoseRun, PoseAugment, PoseCropConfig, TrainedDensePose,
};
use super::segmentation::{SegAugment, SegInputConfig, SegmentationRun, TrainedSegmenter};
use crate::error::Result;
use crate::trainer::{LrSchedule, TrainConfig};
pub use eval::{FoundObject, FrameResult, SplitPoses, SystemConfig, ThreeStreamSystem};
pub use posekit_models::three_stream_pose::ThreeStreamPoseArch;

/// The segmentation stage's run (`posekit train three-stream-seg`).
pub type ThreeStreamSegRun = SegmentationRun<ThreeStreamSegConfig>;

/// A trained segmentation stage.
pub type TrainedThreeStreamSeg = TrainedSegmenter<ThreeStreamSeg>;

/// A trained pose stage.
pub type TrainedThreeStreamPose = TrainedDensePose<ThreeStreamPose>;

impl Default for ThreeStreamSegRun {
    /// \[PAPER\] Adam 1e-4, batch 2, 300 epochs (of 5000 sampled training
    /// images each; here an epoch is the whole training split); \[GAP\]
    /// 320×256 inputs (the paper presumably ran at 640×480), posekit's
    /// reconstruction of the network (SegNet streams).
    fn default() -> Self {
        Self {
            model: ThreeStreamSegConfig::new(0),
            input: SegInputConfig {
                width: 320,
                height: 256,
                ..SegInputConfig::default()
            },
            augment: Some(SegAugment::default()),
            class_weighting: ClassWeighting::Uniform,
            dice_weight: 0.0,
            train: TrainConfig {
                epochs: 300,
                batch_size: 2,
                learning_rate: 1e-4,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
            merge_look_alikes: false,
        }
    }
}

impl ThreeStreamSegRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_three_stream`: 160×128 input, four stages of widths
    /// 16/32/64/64 with 1/1/2/2 convolutions per stream, the square root of
    /// the median-frequency class weights plus a soft-dice term of weight 1
    /// (the U-Net's recipe: the full weights make every object's mask too
    /// large), Adam 3e-3 with cosine decay, batch 8, 22 epochs: well inside
    /// the example's 25 minutes on a 2-core machine (measured in
    /// `docs/results.md`).
    /// \[EXT\]
    pub fn cpu_tiny() -> Self {
        Self {
            model: ThreeStreamSegConfig::new(0)
                .with_widths(vec![16, 32, 64, 64])
                .with_convs(vec![1, 1, 2, 2]),
            input: SegInputConfig {
                width: 160,
                height: 128,
                ..SegInputConfig::default()
            },
            class_weighting: ClassWeighting::SqrtMedianFrequency,
            dice_weight: 1.0,
            train: TrainConfig {
                epochs: 22,
                batch_size: 8,
                learning_rate: 3e-3,
                lr_schedule: LrSchedule::Cosine,
                ..TrainConfig::default()
            },
            ..Self::default()
        }
    }
}

/// The pose stage's run (`posekit train three-stream-pose`): the
/// architecture, the crops and point counts (\[PAPER\] the adaptive count of
/// Table 1; \[DF\] the rest), DenseFusion's augmentation (the paper
/// mentions none) and schedule (\[PAPER\] refinement "after about 30
/// epochs", its iteration count not given; DenseFusion: 2), and the
/// training settings (\[PAPER\] Adam 1e-4, batch 8, 300 epochs).
pub type ThreeStreamPoseRun = DensePoseRun<ThreeStreamPoseArch>;

impl Default for ThreeStreamPoseRun {
    fn default() -> Self {
        Self {
            model: ThreeStreamPoseArch::default(),
            crop: PoseCropConfig {
                adaptive_points: Some(AdaptivePoints::default()),
                ..PoseCropConfig::default()
            },
            augment: Some(PoseAugment::default()),
            schedule: DenseFusionSchedule::default(),
            train: TrainConfig {
                epochs: 300,
                batch_size: 8,
                learning_rate: 1e-4,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
        }
    }
}

impl ThreeStreamPoseRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_three_stream`: [`ThreeStreamPoseArch::tiny`], DenseFusion's
    /// CPU schedule (48-pixel crops, 100 model points, 500 for the refiner,
    /// Adam 1e-3 with batch 8, seven estimator epochs, then the decay and
    /// three refiner epochs), and the paper's adaptive rule scaled to the smaller
    /// point budget: 256 points for boxes of at least 2000 pixels, 512
    /// below. \[EXT\]
    pub fn cpu_tiny() -> Self {
        Self {
            model: ThreeStreamPoseArch::tiny(),
            crop: PoseCropConfig {
                crop_size: 48,
                num_points: 256,
                num_model_points: 100,
                refine_model_points: 500,
                adaptive_points: Some(AdaptivePoints {
                    area_threshold_px: 2000,
                    large_box_points: 256,
                    small_box_points: 512,
                }),
                ..PoseCropConfig::default()
            },
            schedule: DenseFusionSchedule {
                decay_after_epochs: Some(7),
                refine_after_epochs: Some(7),
                ..DenseFusionSchedule::default()
            },
            train: TrainConfig {
                epochs: 10,
                batch_size: 8,
                learning_rate: 1e-3,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            ..Self::default()
        }
    }
}

impl TrainedThreeStreamSeg {
    /// Loads the best checkpoint of a `three-stream-seg` run (falling back
    /// to the latest) onto `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Self::load_as::<ThreeStreamSegConfig>(run, device)
    }
}

impl TrainedThreeStreamPose {
    /// Loads the best checkpoint of a `three-stream-pose` run (falling back
    /// to the latest) onto `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Self::load_as::<ThreeStreamPoseArch>(run, device)
    }
}

#[cfg(test)]
mod tests;
