//! `posekit train MODEL`: every network's run is read from `--config` (or
//! its defaults), the flags are applied, and it trains into `--out`.

use std::path::Path;
use std::process::ExitCode;

use posekit_train::tasks::center_voting::{
    CenterVotingRun, CenterVotingRunResult, loss_terms_line,
};
use posekit_train::tasks::dense_pose::{DensePoseArch, DensePoseRun, DensePoseRunResult};
use posekit_train::tasks::keypoint_voting::{KeypointVotingRun, KeypointVotingRunResult};
use posekit_train::tasks::multitask_vgg::{MultiTaskVggRun, MultiTaskVggRunResult};
use posekit_train::tasks::rgbd_classifier::{ClassifierRunResult, RgbdClassifierRun};
use posekit_train::tasks::segmentation::{SegmentationRun, SegmentationRunResult, SegmenterConfig};
use posekit_train::tasks::ssd::{SsdRun, SsdRunResult};
use posekit_train::{Output, TrainConfig, TrainState};

use super::{
    Failure, fail, output_of, override_splits, override_training, run_summary, settings_or_default,
};
use crate::TrainArgs;
use crate::out::{say, warn_line};

/// A network's run as `posekit train` handles it.
pub(crate) trait CliRun: serde::Serialize + serde::de::DeserializeOwned + Default {
    /// What training returns.
    type Outcome;
    /// The training settings and the training and validation splits, for
    /// the flags to override.
    fn settings(&mut self) -> (&mut TrainConfig, &mut String, &mut String);
    /// Trains on `data` into `out`.
    fn fit(
        &self,
        data: &Path,
        out: &Path,
        resume: bool,
        output: Output,
    ) -> posekit_train::Result<Self::Outcome>;
    /// The line printed after training.
    fn summary(outcome: &Self::Outcome, out: &Path) -> String;
}

/// `settings` and `fit` of a run type whose fields and `train` have the
/// common names.
macro_rules! run_basics {
    ($outcome:ty) => {
        type Outcome = $outcome;
        fn settings(&mut self) -> (&mut TrainConfig, &mut String, &mut String) {
            (
                &mut self.train,
                &mut self.train_split,
                &mut self.valid_split,
            )
        }
        fn fit(
            &self,
            data: &Path,
            out: &Path,
            resume: bool,
            output: Output,
        ) -> posekit_train::Result<Self::Outcome> {
            self.train(data, out, resume, output)
        }
    };
}

fn percent(v: f64) -> String {
    format!("{:.1}%", v * 100.0)
}

impl CliRun for RgbdClassifierRun {
    run_basics!(ClassifierRunResult);
    fn summary(r: &ClassifierRunResult, out: &Path) -> String {
        format!(
            "trained rgbd-classifier on {} crops ({} showing only a part two objects share, labelled as the object they look like; {} validation) into {}; {}",
            r.train_samples,
            r.train_relabelled,
            r.valid_samples,
            out.display(),
            run_summary(&r.state, "accuracy", percent)
        )
    }
}

impl CliRun for SsdRun {
    run_basics!(SsdRunResult);
    fn summary(r: &SsdRunResult, out: &Path) -> String {
        format!(
            "trained ssd300 ({} classes) on {} frames ({} validation) into {}; {}",
            r.classes.names.len(),
            r.train_samples,
            r.valid_samples,
            out.display(),
            run_summary(&r.state, "mAP@0.5", |v| format!("{v:.3}"))
        )
    }
}

impl CliRun for MultiTaskVggRun {
    run_basics!(MultiTaskVggRunResult);
    fn summary(r: &MultiTaskVggRunResult, out: &Path) -> String {
        format!(
            "trained multitask-vgg on {} samples ({} validation) into {}; {}",
            r.train_samples,
            r.valid_samples,
            out.display(),
            run_summary(&r.state, "ADD AUC", |v| format!("{v:.1}"))
        )
    }
}

/// The summary of the two voting networks.
fn voting_summary(
    name: &str,
    objects: usize,
    samples: [usize; 2],
    state: &TrainState,
    out: &Path,
) -> String {
    format!(
        "trained {name} ({objects} objects) on {} frames ({} validation) into {}; {}",
        samples[0],
        samples[1],
        out.display(),
        run_summary(state, "ADD(-S) < 10% d", percent)
    )
}

impl CliRun for KeypointVotingRun {
    run_basics!(KeypointVotingRunResult);
    fn summary(r: &KeypointVotingRunResult, out: &Path) -> String {
        let samples = [r.train_samples, r.valid_samples];
        voting_summary("keypoint-voting", r.class_ids.len(), samples, &r.state, out)
    }
}

impl CliRun for CenterVotingRun {
    run_basics!(CenterVotingRunResult);
    fn summary(r: &CenterVotingRunResult, out: &Path) -> String {
        let samples = [r.train_samples, r.valid_samples];
        let summary = voting_summary("center-voting", r.class_ids.len(), samples, &r.state, out);
        if r.initial_loss_terms.is_empty() {
            summary
        } else {
            // The trained epochs' terms are in each epoch's line.
            format!(
                "{}\n{summary}",
                loss_terms_line("initial network", &r.initial_loss_terms)
            )
        }
    }
}

/// The command's name of a network kind (`"an rgbd-unet"` → `rgbd-unet`).
fn name_of(kind: &str) -> &str {
    kind.split_once(' ').map_or(kind, |(_, name)| name)
}

impl<C: SegmenterConfig> CliRun for SegmentationRun<C>
where
    SegmentationRun<C>: Default,
{
    run_basics!(SegmentationRunResult);
    fn summary(r: &SegmentationRunResult, out: &Path) -> String {
        format!(
            "trained {} ({} classes + background{}) on {} frames ({} validation) into {}; {}",
            name_of(C::kind()),
            r.class_ids.len(),
            if r.aliases.is_empty() {
                String::new()
            } else {
                format!("; merged objects {:?}", r.aliases)
            },
            r.train_samples,
            r.valid_samples,
            out.display(),
            run_summary(&r.state, "mIoU", percent)
        )
    }
}

impl<A: DensePoseArch> CliRun for DensePoseRun<A>
where
    DensePoseRun<A>: Default,
{
    run_basics!(DensePoseRunResult);
    fn summary(r: &DensePoseRunResult, out: &Path) -> String {
        format!(
            "trained {} on {} samples ({} validation) into {}; {}",
            name_of(A::kind()),
            r.train_samples,
            r.valid_samples,
            out.display(),
            run_summary(&r.state, "ADD(-S)", |v| format!("{:.2} cm", v * 100.0))
        )
    }
}

/// The training split must be in `data`; a validation split that is not
/// means training without validation, which the command says, naming the
/// flag and the setting that choose it.
fn check_splits(data: &Path, train: &str, valid: &str) -> Result<(), Failure> {
    let splits = posekit_data::bop::BopDataset::open(data)?.splits()?;
    let have = |s: &str| splits.iter().any(|x| x == s);
    let listed = if splits.is_empty() {
        "none".to_string()
    } else {
        splits.join(", ")
    };
    if !have(train) {
        return fail(format!(
            "--train-split: {} has no split `{train}` (its splits: {listed}); the flag or the \
             config's `train_split` names it",
            data.display()
        ));
    }
    if !have(valid) {
        warn_line!(
            "note: {} has no split `{valid}` (--val-split, or the config's `valid_split`): \
             training without validation; the latest checkpoint is also the best",
            data.display()
        );
    }
    Ok(())
}

/// Trains run type `R` as `args` ask.
pub(crate) fn train_run<R: CliRun>(args: TrainArgs) -> Result<ExitCode, Failure> {
    let mut run: R = settings_or_default(args.config.as_deref())?;
    let (train, train_split, valid_split) = run.settings();
    override_training(train, args.device.as_deref(), args.epochs, args.seed)?;
    override_splits(train_split, valid_split, args.train_split, args.val_split);
    check_splits(&args.data, train_split, valid_split)?;
    let outcome = run.fit(&args.data, &args.out, args.resume, output_of(args.plain))?;
    say!("{}", R::summary(&outcome, &args.out));
    Ok(ExitCode::SUCCESS)
}
