//! The networks on DenseFusion's scheme, estimator and refiner, with the
//! task's loss in both phases: DenseFusion (the main job's `cpu_tiny`
//! network, the UAV paper's RRB colour stream) against
//! `bench_torch_densefusion.py`, and the three-stream CBAM pose network
//! against `bench_torch_three_stream.py`.

use burn::tensor::Device;
use posekit_models::dense_pose::DensePoseModel;
use posekit_models::densefusion::{DenseFusion, DenseFusionArch, DenseFusionPoseNet};
use posekit_models::three_stream_pose::{ThreeStreamPose, ThreeStreamPoseArch};
use posekit_nn::weights::{LoadOptions, TorchLayout, TorchWeights};
use posekit_train::Stage;
use posekit_train::tasks::dense_pose::{
    DenseFusionBatch, DenseFusionSchedule, REFINER_PHASE, densefusion_loss,
};
use posekit_train::tasks::densefusion::DenseFusionRun;

use crate::fixture::{Fixture, TOLERANCE, twin_layout};

/// The main job's network (`DenseFusionRun::cpu_tiny`) without dropout.
fn densefusion(fx: &Fixture, device: &Device) -> DenseFusion {
    let mut arch = DenseFusionRun::cpu_tiny().model;
    arch.color = arch.color.with_psp_dropout(0.0).with_decoder_dropout(0.0);
    arch.init(fx.number("objects") as usize, device)
}

/// The three-stream example's network (`ThreeStreamPoseArch::tiny`)
/// without dropout.
fn three_stream(fx: &Fixture, device: &Device) -> ThreeStreamPose {
    let mut arch = ThreeStreamPoseArch::tiny();
    for stream in [&mut arch.color, &mut arch.mask] {
        *stream = stream
            .clone()
            .with_psp_dropout(0.0)
            .with_decoder_dropout(0.0);
    }
    arch.init(fx.number("objects") as usize, device).unwrap()
}

fn batch(fx: &Fixture, device: &Device) -> DenseFusionBatch {
    DenseFusionBatch {
        image: fx.float("input.image", device),
        mask: fx.has("input.mask").then(|| fx.float("input.mask", device)),
        points: fx.float("input.points", device),
        choose: fx.int("input.choose", device),
        obj: fx.int("input.obj", device),
        model_points: fx.float("input.model_points", device),
        target: fx.float("input.target", device),
        symmetric: fx.ints("input.symmetric").iter().map(|&s| s == 1).collect(),
    }
}

fn schedule(fx: &Fixture) -> DenseFusionSchedule {
    DenseFusionSchedule {
        w: fx.number("w"),
        refine_iterations: fx.number("refine_iterations") as usize,
        ..DenseFusionSchedule::default()
    }
}

fn refiner_phase() -> Stage {
    Stage {
        phase: REFINER_PHASE,
        ..Stage::default()
    }
}

/// The largest error of every eval-mode output of `net` (the estimator's
/// hypotheses and embedding, the refiner's step on the centred cloud),
/// each required within the tolerance if `check`.
fn eval_errors<M: DensePoseModel>(fx: &Fixture, net: &M, check: bool) -> f32 {
    let device = Device::flex();
    let b = batch(fx, &device);
    let points = b.points.clone();
    let obj = b.obj.clone();
    let out = net.hypotheses(b.input());
    let centred = points.clone() - points.mean_dim(1);
    let refined = net
        .refiner()
        .forward(centred, out.color_embedding.clone(), obj);
    [
        fx.compare("eval.rotation_quat", out.rotation_quat, check),
        fx.compare("eval.translation_offset", out.translation_offset, check),
        fx.compare("eval.confidence", out.confidence, check),
        fx.compare("eval.color_embedding", out.color_embedding, check),
        fx.compare("eval.refiner_rotation_quat", refined.rotation_quat, check),
        fx.compare("eval.refiner_translation", refined.translation, check),
    ]
    .into_iter()
    .fold(0.0, f32::max)
}

fn matches_the_twin<M: DensePoseModel + Clone>(fx: &Fixture, net: M) {
    let net = fx.load_into(net, &twin_layout());
    loaded_matches_the_twin(fx, net, &twin_layout());
}

/// The comparisons of [`matches_the_twin`] on a network already loaded;
/// `layout` maps the fixture's keys onto its paths.
fn loaded_matches_the_twin<M: DensePoseModel + Clone>(fx: &Fixture, net: M, layout: &TorchLayout) {
    let device = Device::flex();
    eval_errors(fx, &net, true);

    // The estimator's phase, and the refiner's where the fixture has it
    // (`refine_iterations` > 0).
    let ad = device.clone().autodiff();
    let schedule = schedule(fx);
    let refines = schedule.refine_iterations > 0;
    let loss = |net: &M| {
        let estimator = densefusion_loss(net, batch(fx, &ad), &schedule, &Stage::default());
        let refiner =
            refines.then(|| densefusion_loss(net, batch(fx, &ad), &schedule, &refiner_phase()));
        (estimator, refiner)
    };
    let (estimator, refiner) = loss(&fx.for_loss(net.clone(), &device));
    fx.check("loss.estimator", estimator.clone());
    let total = match refiner {
        Some(refiner) => {
            fx.check("loss.refiner", refiner.clone());
            estimator + refiner
        }
        None => estimator,
    };
    fx.check("loss.total", total);

    let net = fx.for_gradients(net, &device);
    let total = match loss(&net) {
        (estimator, Some(refiner)) => estimator + refiner,
        (estimator, None) => estimator,
    };
    let grads = total.backward();
    fx.check_gradients(&net, &grads, layout);
    if fx.has_steps() {
        fx.check_adam_step(net, grads, layout);
    }
    fx.assert_all_checked();
}

/// DenseFusion's released network (`DenseFusionArch::released`) without
/// dropout.
fn released(fx: &Fixture, device: &Device) -> DenseFusion {
    let mut arch = DenseFusionArch::released();
    arch.color = arch.color.with_psp_dropout(0.0).with_decoder_dropout(0.0);
    arch.init(fx.number("objects") as usize, device)
}

#[test]
fn densefusion_released_checkpoints_load_as_they_are() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("densefusion_released");
        let mut net = released(&fx, &Device::flex());
        // Two files with DenseFusion's own keys, as its authors released them
        // (`pose_model_*.pth` and `pose_refine_model_*.pth`).
        let options = LoadOptions::default();
        let estimator = fx.weights_under("estimator.");
        let report = net.estimator.load_torch(&estimator, &options).unwrap();
        assert!(report.missing.is_empty(), "{report}");
        // The PSPNet's classifier, which its forward pass never runs.
        let classifier: Vec<String> = ["0.bias", "0.weight", "2.bias", "2.weight"]
            .iter()
            .map(|k| format!("cnn.model.module.classifier.{k}"))
            .collect();
        assert_eq!(report.unused, classifier, "{report}");
        let refiner = fx.weights_under("refiner.");
        let report = net.refiner.load_torch(&refiner, &options).unwrap();
        assert!(
            report.missing.is_empty() && report.unused.is_empty(),
            "{report}"
        );
        loaded_matches_the_twin(&fx, net, &released_layout());
    })
}

/// The released fixture's keys (`estimator.` + DenseFusion's, `refiner.`)
/// on the whole network's paths.
fn released_layout() -> TorchLayout {
    let remap = DenseFusionPoseNet::torch_layout()
        .remap
        .into_iter()
        .map(|(from, to)| match from.strip_prefix('^') {
            Some(rest) => (format!(r"^estimator\.{rest}"), format!("estimator.{to}")),
            None => (from, to),
        })
        .collect();
    TorchLayout {
        remap,
        contiguous_indices: false,
    }
}

#[test]
fn densefusion_matches_the_twin() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("densefusion");
        matches_the_twin(&fx, densefusion(&fx, &Device::flex()));
    })
}

#[test]
fn the_three_stream_pose_network_matches_the_twin() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("three_stream_pose");
        matches_the_twin(&fx, three_stream(&fx, &Device::flex()));
    })
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    crate::fixture::on_both_kernels(|| {
        let device = Device::flex();
        let fx = Fixture::load("densefusion");
        for key in [
            "estimator.cnn.feats.layer3.0.conv2.weight",
            "refiner.conv1_t.weight",
        ] {
            let (net, _) = fx.load_perturbed(densefusion(&fx, &device), &twin_layout(), Some(key));
            let err = eval_errors(&fx, &net, false);
            assert!(err > TOLERANCE, "densefusion {key}: {err:e}");
        }
        let fx = Fixture::load("densefusion_released");
        let mut net = released(&fx, &device);
        let file = fx.weights_perturbed("estimator.cnn.model.module.up_1.conv.1.weight");
        posekit_nn::weights::load_torch(
            &mut net,
            &file,
            &released_layout(),
            &LoadOptions::default(),
        )
        .unwrap();
        let err = eval_errors(&fx, &net, false);
        assert!(err > TOLERANCE, "released: {err:e}");
        let fx = Fixture::load("three_stream_pose");
        for key in [
            "estimator.base.cnn.feats.layer2.1.conv1.weight",
            "estimator.mask_fuse.weight",
        ] {
            let (net, _) = fx.load_perturbed(three_stream(&fx, &device), &twin_layout(), Some(key));
            let err = eval_errors(&fx, &net, false);
            assert!(err > TOLERANCE, "three-stream {key}: {err:e}");
        }
    })
}
