//! `posekit predict MODEL`.

use posekit_models::ssd::tiling::TilingConfig;
use posekit_train::tasks::center_voting::TrainedCenterVoting;
use posekit_train::tasks::densefusion::TrainedDenseFusion;
use posekit_train::tasks::keypoint_voting::TrainedKeypointVoting;
use posekit_train::tasks::multitask_vgg::TrainedMultiTaskVgg;
use posekit_train::tasks::rgbd_classifier::write_predictions_csv;
use posekit_train::tasks::rgbd_unet::TrainedRgbdUnet;
use posekit_train::tasks::ssd::{TrainedSsd, write_detections_json};
use posekit_train::tasks::three_stream::{
    ThreeStreamSystem, TrainedThreeStreamPose, TrainedThreeStreamSeg,
};
use std::process::ExitCode;

use burn::tensor::Device;
use posekit_data::bop::BopResult;

use super::{Failure, classifier_on_split, parse_device};
use crate::out::{say, say_part};
use crate::{Model, PoseStage, PredictArgs};

/// Runs `predict` (a trained pose network over `args`' split) and writes its
/// BOP result rows to `--out`.
fn write_pose_rows(
    args: PredictArgs,
    predict: impl FnOnce(&PredictArgs, &Device) -> Result<Vec<BopResult>, Failure>,
) -> Result<ExitCode, Failure> {
    let device = parse_device(&args.device)?;
    let rows = predict(&args, &device)?;
    posekit_data::bop::write_results_csv(&rows, &args.out)?;
    say!(
        "{} pose estimates written to {}",
        rows.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

pub fn predict_center_voting(args: PredictArgs) -> Result<ExitCode, Failure> {
    write_pose_rows(args, |a, device| {
        Ok(TrainedCenterVoting::load(&a.run, device)?.predict_split(&a.data, &a.split, device)?)
    })
}

pub fn predict_keypoint_voting(args: PredictArgs) -> Result<ExitCode, Failure> {
    write_pose_rows(args, |a, device| {
        Ok(
            TrainedKeypointVoting::load(&a.run, device)?
                .predict_split(&a.data, &a.split, device)?,
        )
    })
}

pub fn predict_segmentation(args: PredictArgs) -> Result<ExitCode, Failure> {
    let PredictArgs {
        model,
        run,
        data,
        split,
        out,
        device,
        stage: _,
        segmentation: _,
    } = args;
    let device = parse_device(&device)?;
    let pred = match model {
        // The three-stream paper's label-image measures go with its network.
        Model::RgbdUnet => {
            TrainedRgbdUnet::load(&run, &device)?.predict_split(&data, &split, &out, &device)?
        }
        _ => TrainedThreeStreamSeg::load(&run, &device)?
            .predict_split(&data, &split, &out, &device)?,
    };
    say_part!("{}", pred.report.to_markdown());
    if let (Model::ThreeStreamSeg, Some(m)) = (model, pred.similarity) {
        say!(
            "label images against the visible masks (mean of {} frames): aHash {:.2}, \
                 dHash {:.2}, pHash {:.2}, one-channel histogram {:.2} %, three-channel \
                 histogram {:.2} %",
            pred.files.len(),
            m.a_hash,
            m.d_hash,
            m.p_hash,
            m.hist_gray_pct,
            m.hist_rgb_pct
        );
    }
    say!(
        "{} label images written to {}",
        pred.files.len(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}

pub fn predict_multitask_vgg(args: PredictArgs) -> Result<ExitCode, Failure> {
    write_pose_rows(args, |a, device| {
        Ok(TrainedMultiTaskVgg::load(&a.run, device)?.predict_split(&a.data, &a.split, device)?)
    })
}

pub fn predict_ssd300(args: PredictArgs) -> Result<ExitCode, Failure> {
    let PredictArgs {
        model: _,
        run,
        data,
        split,
        out,
        device,
        stage: _,
        segmentation: _,
    } = args;
    let device = parse_device(&device)?;
    let trained = TrainedSsd::load(&run, &device)?;
    let dets = trained.predict_split(&data, &split, &TilingConfig::default())?;
    write_detections_json(&out, &dets)?;
    say!("{} detections written to {}", dets.len(), out.display());
    Ok(ExitCode::SUCCESS)
}

pub fn predict_densefusion(args: PredictArgs) -> Result<ExitCode, Failure> {
    write_pose_rows(args, |a, device| {
        let (per, iter) =
            TrainedDenseFusion::load(&a.run, device)?.predict_split(&a.data, &a.split, device)?;
        Ok(if a.stage == PoseStage::Per { per } else { iter })
    })
}

pub fn predict_three_stream_pose(args: PredictArgs) -> Result<ExitCode, Failure> {
    write_pose_rows(args, |a, device| {
        let trained = TrainedThreeStreamPose::load(&a.run, device)?;
        let (per, iter) = match &a.segmentation {
            None => trained.predict_split(&a.data, &a.split, device)?,
            Some(seg) => {
                let system = ThreeStreamSystem {
                    segmenter: TrainedThreeStreamSeg::load(seg, device)?,
                    pose: trained,
                    config: Default::default(),
                };
                let p = system.predict_split(&a.data, &a.split, device)?;
                say!(
                    "{} frames: segmentation {:.0} ms, pose {:.0} ms per frame",
                    p.frames,
                    1e3 * p.segmentation_s / p.frames as f64,
                    1e3 * p.pose_s / p.frames as f64
                );
                (p.per, p.iter)
            }
        };
        Ok(if a.stage == PoseStage::Per { per } else { iter })
    })
}

pub fn predict_rgbd_classifier(args: PredictArgs) -> Result<ExitCode, Failure> {
    let PredictArgs {
        model: _,
        run,
        data,
        split,
        out,
        device,
        stage: _,
        segmentation: _,
    } = args;
    let (trained, crops, device) = classifier_on_split(&run, &data, &split, &device)?;
    let predictions = trained.predict(&crops, &device)?;
    write_predictions_csv(&out, &crops, &predictions, &trained.net.class_ids)?;
    say!(
        "{} predictions written to {}",
        predictions.len(),
        out.display()
    );
    Ok(ExitCode::SUCCESS)
}
