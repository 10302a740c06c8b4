//! One trait for a network the command trains, runs and describes: what
//! `posekit train`, `predict` and `info MODEL` do with it. Adding a network
//! is one [`Network`] impl and one [`Model`] variant.

use std::process::ExitCode;

use posekit_models::{RgbdUnetConfig, ThreeStreamSegConfig};
use posekit_train::tasks::center_voting::CenterVotingRun;
use posekit_train::tasks::dense_pose::DensePoseRun;
use posekit_train::tasks::densefusion::DenseFusionArch;
use posekit_train::tasks::keypoint_voting::KeypointVotingRun;
use posekit_train::tasks::multitask_vgg::MultiTaskVggRun;
use posekit_train::tasks::rgbd_classifier::RgbdClassifierRun;
use posekit_train::tasks::segmentation::SegmentationRun;
use posekit_train::tasks::ssd::SsdRun;
use posekit_train::tasks::three_stream::ThreeStreamPoseArch;

use super::train::{CliRun, train_run};
use super::{Failure, predict, report};
use crate::{InfoArgs, Model, PredictArgs, TrainArgs};

/// A network as the command knows it.
pub trait Network {
    /// Its run settings (`--config`, with the flags applied over them).
    type Run: CliRun;

    /// `posekit train`: trains a run into `--out`.
    fn train(args: TrainArgs) -> Result<ExitCode, Failure> {
        train_run::<Self::Run>(args)
    }

    /// `posekit predict`: runs a trained run over a BOP split and writes
    /// its predictions.
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure>;

    /// `posekit info`: the network's parameter count and layers.
    fn info(args: InfoArgs) -> Result<ExitCode, Failure>;
}

/// The commands of one network.
pub struct Commands {
    /// `posekit train`.
    pub train: fn(TrainArgs) -> Result<ExitCode, Failure>,
    /// `posekit predict`.
    pub predict: fn(PredictArgs) -> Result<ExitCode, Failure>,
    /// `posekit info`.
    pub info: fn(InfoArgs) -> Result<ExitCode, Failure>,
}

fn commands_of<N: Network>() -> Commands {
    Commands {
        train: N::train,
        predict: N::predict,
        info: N::info,
    }
}

impl Model {
    /// The commands of this network: the one place a model name meets its
    /// types.
    pub fn commands(self) -> Commands {
        match self {
            Model::RgbdClassifier => commands_of::<RgbdClassifier>(),
            Model::Densefusion => commands_of::<DenseFusion>(),
            Model::Ssd300 => commands_of::<Ssd300>(),
            Model::MultitaskVgg => commands_of::<MultitaskVgg>(),
            Model::RgbdUnet => commands_of::<RgbdUnet>(),
            Model::KeypointVoting => commands_of::<KeypointVoting>(),
            Model::CenterVoting => commands_of::<CenterVoting>(),
            Model::ThreeStreamSeg => commands_of::<ThreeStreamSeg>(),
            Model::ThreeStreamPose => commands_of::<ThreeStreamPose>(),
        }
    }
}

/// The UAV system's RGB-D classifier.
struct RgbdClassifier;
/// The UAV system's DenseFusion.
struct DenseFusion;
/// The UAV system's detector.
struct Ssd300;
/// The multi-task VGG16 pose network.
struct MultitaskVgg;
/// The UAV system's segmentation U-Net.
struct RgbdUnet;
/// The keypoint-voting network.
struct KeypointVoting;
/// The centre-voting network.
struct CenterVoting;
/// The hybrid network's segmentation.
struct ThreeStreamSeg;
/// The hybrid network's pose stage.
struct ThreeStreamPose;

impl Network for RgbdClassifier {
    type Run = RgbdClassifierRun;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_rgbd_classifier(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        report::info_rgbd_classifier(args)
    }
}

impl Network for DenseFusion {
    type Run = DensePoseRun<DenseFusionArch>;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_densefusion(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        super::info_dense_pose::<DenseFusionArch>(
            "densefusion",
            args.config.as_deref(),
            args.classes,
        )
    }
}

impl Network for ThreeStreamPose {
    type Run = DensePoseRun<ThreeStreamPoseArch>;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_three_stream_pose(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        super::info_dense_pose::<ThreeStreamPoseArch>(
            "three-stream-pose",
            args.config.as_deref(),
            args.classes,
        )
    }
}

impl Network for Ssd300 {
    type Run = SsdRun;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_ssd300(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        report::info_ssd300(args)
    }
}

impl Network for MultitaskVgg {
    type Run = MultiTaskVggRun;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_multitask_vgg(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        report::info_multitask_vgg(args)
    }
}

impl Network for RgbdUnet {
    type Run = SegmentationRun<RgbdUnetConfig>;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_segmentation(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        super::info_segmenter::<RgbdUnetConfig>("rgbd-unet", args.config.as_deref(), args.classes)
    }
}

impl Network for ThreeStreamSeg {
    type Run = SegmentationRun<ThreeStreamSegConfig>;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_segmentation(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        super::info_segmenter::<ThreeStreamSegConfig>(
            "three-stream-seg",
            args.config.as_deref(),
            args.classes,
        )
    }
}

impl Network for KeypointVoting {
    type Run = KeypointVotingRun;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_keypoint_voting(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        report::info_keypoint_voting(args)
    }
}

impl Network for CenterVoting {
    type Run = CenterVotingRun;
    fn predict(args: PredictArgs) -> Result<ExitCode, Failure> {
        predict::predict_center_voting(args)
    }
    fn info(args: InfoArgs) -> Result<ExitCode, Failure> {
        report::info_center_voting(args)
    }
}
