//! DenseFusion (estimator and refiner, the UAV paper's RRB colour stream)
//! against `bench_torch_densefusion.py`, with the task's loss in both
//! phases.

use burn::tensor::Device;
use posekit_models::densefusion::DenseFusion;
use posekit_nn::weights::TorchLayout;
use posekit_train::Stage;
use posekit_train::tasks::dense_pose::{
    DenseFusionBatch, DenseFusionSchedule, REFINER_PHASE, densefusion_loss,
};
use posekit_train::tasks::densefusion::DenseFusionRun;

use crate::fixture::{Fixture, TOLERANCE};

/// The main job's network (`DenseFusionRun::cpu_tiny`) without dropout.
fn network(fx: &Fixture, device: &Device) -> DenseFusion {
    let mut arch = DenseFusionRun::cpu_tiny().model;
    arch.color = arch.color.with_psp_dropout(0.0).with_decoder_dropout(0.0);
    arch.init(fx.number("objects") as usize, device)
}

/// The twin's keys: torchvision's ResNet shortcut (`downsample.0/1`) and
/// torch's PReLU `weight` (burn's `alpha`).
fn layout() -> TorchLayout {
    TorchLayout {
        remap: vec![
            (r"\.downsample\.0\.".into(), ".downsample.conv.".into()),
            (r"\.downsample\.1\.".into(), ".downsample.bn.".into()),
            (r"\.prelu\.weight$".into(), ".prelu.alpha".into()),
        ],
        contiguous_indices: false,
    }
}

fn batch(fx: &Fixture, device: &Device) -> DenseFusionBatch {
    DenseFusionBatch {
        image: fx.float("input.image", device),
        mask: None,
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

#[test]
fn outputs_loss_terms_and_gradients_match_the_twin() {
    let fx = Fixture::load("densefusion");
    let device = Device::flex();
    let net = fx.load_into(network(&fx, &device), &layout());
    let b = batch(&fx, &device);
    let out = net
        .estimator
        .forward(b.image, b.points.clone(), b.choose, b.obj.clone());
    fx.check("eval.rotation_quat", out.rotation_quat);
    fx.check("eval.translation_offset", out.translation_offset);
    fx.check("eval.confidence", out.confidence);
    fx.check("eval.color_embedding", out.color_embedding.clone());
    let centred = b.points.clone() - b.points.mean_dim(1);
    let refined = net.refiner.forward(centred, out.color_embedding, b.obj);
    fx.check("eval.refiner_rotation_quat", refined.rotation_quat);
    fx.check("eval.refiner_translation", refined.translation);

    let ad = device.clone().autodiff();
    let schedule = schedule(&fx);
    let train = fx.for_loss(net.clone(), &device);
    let estimator = densefusion_loss(&train, batch(&fx, &ad), &schedule, &Stage::default());
    let refiner = densefusion_loss(&train, batch(&fx, &ad), &schedule, &refiner_phase());
    fx.check("loss.estimator", estimator.clone());
    fx.check("loss.refiner", refiner.clone());
    fx.check("loss.total", estimator + refiner);

    let net = fx.for_gradients(net, &device);
    let total = densefusion_loss(&net, batch(&fx, &ad), &schedule, &Stage::default())
        + densefusion_loss(&net, batch(&fx, &ad), &schedule, &refiner_phase());
    fx.check_gradients(&net, &total.backward(), &layout());
    fx.assert_all_checked();
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    let fx = Fixture::load("densefusion");
    let device = Device::flex();
    for key in [
        "estimator.cnn.feats.layer3.0.conv2.weight",
        "refiner.conv1_t.weight",
    ] {
        let (net, _) = fx.load_perturbed(network(&fx, &device), &layout(), Some(key));
        let b = batch(&fx, &device);
        let out = net
            .estimator
            .forward(b.image, b.points.clone(), b.choose, b.obj.clone());
        let centred = b.points.clone() - b.points.mean_dim(1);
        let refined = net
            .refiner
            .forward(centred, out.color_embedding.clone(), b.obj);
        let err = [
            fx.relative_error("eval.rotation_quat", out.rotation_quat),
            fx.relative_error("eval.refiner_rotation_quat", refined.rotation_quat),
            fx.relative_error("eval.refiner_translation", refined.translation),
        ]
        .into_iter()
        .fold(0.0, f32::max);
        assert!(err > TOLERANCE, "{key}: {err:e}");
    }
}
