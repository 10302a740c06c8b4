//! The two-branch RGB-D segmentation U-Net ([`posekit_models::RgbdUnet`])
//! on the segmentation task ([`super::segmentation`]): its run defaults,
//! the CPU configuration of the example, and loading a trained run.
//!
//! The U-Net is the segmentation stage of the UAV vision system of
//! "Vision-based UAV system for object pose estimation" (see
//! `docs/papers.md`).

use std::path::Path;

use burn::tensor::Device;
use posekit_models::{RgbdUnet, RgbdUnetConfig};

use super::common::ClassWeighting;
use super::segmentation::{
    SegAugment, SegInputConfig, SegmentationRun, SegmentationTask, TrainedSegmenter,
};
use crate::error::Result;
use crate::trainer::{LrSchedule, TrainConfig};

/// The training task of [`RgbdUnet`].
pub type RgbdUnetTask = SegmentationTask<RgbdUnet>;

/// The two-branch U-Net's run.
pub type RgbdUnetRun = SegmentationRun<RgbdUnetConfig>;

impl Default for RgbdUnetRun {
    fn default() -> Self {
        Self {
            model: RgbdUnetConfig::new(0),
            input: SegInputConfig::default(),
            augment: Some(SegAugment::default()),
            class_weighting: ClassWeighting::Uniform,
            dice_weight: 0.0,
            train: TrainConfig {
                epochs: 20,
                batch_size: 8,
                learning_rate: 1e-3,
                lr_schedule: LrSchedule::Cosine,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
            merge_look_alikes: false,
        }
    }
}

impl RgbdUnetRun {
    /// The CPU configuration of the example: 160×120 input, widths
    /// 8/16/32/64 with a 64-wide bottleneck; the square root of the
    /// median-frequency class weights plus a soft-dice term of weight 1 (on
    /// these frames 96 % of the pixels are background: the plain
    /// cross-entropy first learns to predict background everywhere, and the
    /// full median-frequency weights make every object's mask too large);
    /// the mug and the cup as one class, which the UAV system's RGB-D
    /// classifier splits; Adam 3e-3 with cosine decay, batch 8, 14 epochs:
    /// what the example's 15-minute budget holds on a 2-core machine with
    /// room for a slower host (the measured epoch times are in
    /// `docs/results.md`).
    pub fn cpu_tiny() -> Self {
        Self {
            model: RgbdUnetConfig::new(0)
                .with_widths(vec![8, 16, 32, 64])
                .with_bottleneck_width(64),
            input: SegInputConfig {
                width: 160,
                height: 120,
                ..SegInputConfig::default()
            },
            class_weighting: ClassWeighting::SqrtMedianFrequency,
            dice_weight: 1.0,
            merge_look_alikes: true,
            train: TrainConfig {
                epochs: 14,
                learning_rate: 3e-3,
                ..Self::default().train
            },
            ..Self::default()
        }
    }
}

/// A trained two-branch U-Net.
pub type TrainedRgbdUnet = TrainedSegmenter<RgbdUnet>;

impl TrainedRgbdUnet {
    /// Loads the best checkpoint of an `rgbd-unet` run (falling back to the
    /// latest) onto `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Self::load_as::<RgbdUnetConfig>(run, device)
    }
}

#[cfg(test)]
mod tests;
