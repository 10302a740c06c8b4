//! `posekit eval-classifier`, `eval` and `info MODEL`.

use posekit_train::tasks::center_voting::CenterVotingRun;
use posekit_train::tasks::common::class_names;
use posekit_train::tasks::keypoint_voting::KeypointVotingRun;
use posekit_train::tasks::multitask_vgg::MultiTaskVggRun;
use posekit_train::tasks::rgbd_classifier::RgbdClassifierRun;
use posekit_train::tasks::ssd::SsdRun;
use std::process::ExitCode;

use super::{
    Failure, Message, NOT_A_RESULT, classifier_on_split, fail, print_summary, settings_or_default,
    write_file,
};
use crate::out::{say, say_part, warn_line};
use crate::{EvalArgs, EvalClassifierArgs, InfoArgs};

pub fn eval_classifier(args: EvalClassifierArgs) -> Result<ExitCode, Failure> {
    let EvalClassifierArgs {
        run,
        data,
        split,
        device,
        json,
    } = args;
    let (trained, crops, device) = classifier_on_split(&run, &data, &split, &device)?;
    let report = trained.evaluate(&crops, &device)?;
    let names = class_names(&data, &trained.net.class_ids)?;
    say_part!("{}", report.to_markdown(&names));
    if crops.relabelled > 0 {
        say!(
            "{} of {} crops show only the part two objects share (a mug seen from the side that hides its handle looks like the cup): they are labelled as the object they look like",
            crops.relabelled,
            crops.samples.len()
        );
    }
    if let Some(p) = json {
        let text = serde_json::to_string_pretty(&report).map_err(|e| Message(e.to_string()))?;
        write_file(&p, &text)?;
    }
    Ok(ExitCode::SUCCESS)
}

pub fn eval(args: EvalArgs) -> Result<ExitCode, Failure> {
    let EvalArgs {
        data,
        split,
        results,
        json,
        plot,
        objects,
        allow_unmatched,
    } = args;
    let only = (!objects.is_empty()).then_some(objects.as_slice());
    let eval = posekit_train::evaluate::evaluate_results_of(
        &data,
        &split,
        &results,
        Default::default(),
        only,
    )?;
    say!("{}", eval.report.to_markdown());
    say!(
        "estimates: {} matched a ground-truth instance, {} matched none; ground truth: {} of {} instances missed",
        eval.matched_estimates,
        eval.unmatched_estimates,
        eval.missed_instances,
        eval.instances
    );
    if let Some(p) = json {
        write_file(&p, &eval.report.to_json())?;
    }
    if let Some(p) = plot {
        eval.plot(&p)?;
    }
    if eval.matched_estimates == 0 && !allow_unmatched {
        warn_line!(
            "error: {}: no estimate matched a ground-truth instance of split {split} \
             (an empty file, or scene, image or object ids of another dataset?); \
             --allow-unmatched accepts it",
            results.display()
        );
        return Ok(ExitCode::from(NOT_A_RESULT));
    }
    Ok(ExitCode::SUCCESS)
}

pub fn info_rgbd_classifier(args: InfoArgs) -> Result<ExitCode, Failure> {
    let InfoArgs {
        model: _,
        config,
        classes,
    } = args;
    let c: RgbdClassifierRun = settings_or_default(config.as_deref())?;
    if classes == 0 {
        return fail("--classes: must be at least 1");
    }
    let device = burn::tensor::Device::flex();
    let net = c.model.model_config(classes, &c.crop).init(&device);
    print_summary(&net, "rgbd-classifier");
    Ok(ExitCode::SUCCESS)
}

pub fn info_multitask_vgg(args: InfoArgs) -> Result<ExitCode, Failure> {
    let InfoArgs {
        model: _,
        config,
        classes: _,
    } = args;
    // One network for every object: no per-class outputs.
    let c: MultiTaskVggRun = settings_or_default(config.as_deref())?;
    c.model.validate().map_err(|e| Message(e.to_string()))?;
    let net = c.model.init(&burn::tensor::Device::flex());
    print_summary(&net, "multitask-vgg");
    Ok(ExitCode::SUCCESS)
}

pub fn info_keypoint_voting(args: InfoArgs) -> Result<ExitCode, Failure> {
    let InfoArgs {
        model: _,
        config,
        classes,
    } = args;
    let c: KeypointVotingRun = settings_or_default(config.as_deref())?;
    if classes == 0 {
        return fail("--classes: must be at least 1");
    }
    let mut m = c.model.clone();
    m.num_objects = classes;
    m.num_keypoints = c.keypoints.num_keypoints;
    m.validate().map_err(|e| Message(e.to_string()))?;
    print_summary(&m.init(&burn::tensor::Device::flex()), "keypoint-voting");
    Ok(ExitCode::SUCCESS)
}

pub fn info_center_voting(args: InfoArgs) -> Result<ExitCode, Failure> {
    let InfoArgs {
        model: _,
        config,
        classes,
    } = args;
    let c: CenterVotingRun = settings_or_default(config.as_deref())?;
    if classes == 0 {
        return fail("--classes: must be at least 1");
    }
    let mut m = c.model.clone();
    m.num_objects = classes;
    m.validate().map_err(|e| Message(e.to_string()))?;
    print_summary(&m.init(&burn::tensor::Device::flex()), "center-voting");
    Ok(ExitCode::SUCCESS)
}

pub fn info_ssd300(args: InfoArgs) -> Result<ExitCode, Failure> {
    let InfoArgs {
        model: _,
        config,
        classes,
    } = args;
    let c: SsdRun = settings_or_default(config.as_deref())?;
    if classes == 0 {
        return fail("--classes: must be at least 1");
    }
    // --classes counts objects; the network adds the background.
    let net = c
        .model
        .model_config(classes + 1)?
        .init(&burn::tensor::Device::flex());
    print_summary(&net, "ssd300");
    Ok(ExitCode::SUCCESS)
}
