//! The multi-task VGG16 pose network (the example's `cpu_tiny` network)
//! against `bench_torch_multitask_vgg.py`, with the task's loss: per-axis
//! weighted squared errors and the soft dice.

use burn::tensor::Device;
use posekit_models::multitask_vgg::MultiTaskVgg;
use posekit_nn::weights::TorchLayout;
use posekit_train::tasks::multitask_vgg::{
    LabelWeights, MultiTaskBatch, MultiTaskLoss, MultiTaskVggRun, multitask_loss,
};

use crate::fixture::{Fixture, TOLERANCE};

fn network(device: &Device) -> MultiTaskVgg {
    MultiTaskVggRun::cpu_tiny().model.init(device)
}

fn batch(fx: &Fixture, device: &Device) -> MultiTaskBatch {
    MultiTaskBatch {
        rgb: fx.float("input.rgb", device),
        mask: fx.float("input.mask", device),
        target_mask: fx.float("input.target_mask", device),
        translation: fx.float("input.translation", device),
        quaternion: fx.float("input.quaternion", device),
    }
}

fn weights(fx: &Fixture) -> LabelWeights {
    let list = |key: &str| {
        fx.meta[key]
            .as_array()
            .unwrap()
            .iter()
            .map(|w| w.as_f64().unwrap())
            .collect()
    };
    LabelWeights {
        translation: list("translation_weights"),
        rotation: list("rotation_weights"),
    }
}

/// One term of the loss alone: the others' weights at zero.
fn only(term: &str) -> MultiTaskLoss {
    let on = |t: &str| if t == term { 1.0 } else { 0.0 };
    MultiTaskLoss {
        lambda_translation: on("translation"),
        lambda_rotation: on("rotation"),
        lambda_mask: on("dice"),
        ..MultiTaskLoss::default()
    }
}

#[test]
fn outputs_loss_terms_and_gradients_match_the_twin() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("multitask_vgg");
        let device = Device::flex();
        let net = fx.load_into(network(&device), &TorchLayout::default());
        let out = net.forward(
            fx.float("input.rgb", &device),
            fx.float("input.mask", &device),
        );
        fx.check("eval.translation", out.translation);
        fx.check("eval.quaternion", out.quaternion);
        fx.check("eval.mask_logits", out.mask_logits.unwrap());

        let ad = device.clone().autodiff();
        let w = weights(&fx);
        let train = fx.for_loss(net.clone(), &device);
        for term in ["translation", "rotation", "dice"] {
            let loss = multitask_loss(&train, batch(&fx, &ad), &only(term), &w);
            fx.check(&format!("loss.{term}"), loss);
        }
        let total = multitask_loss(&train, batch(&fx, &ad), &MultiTaskLoss::default(), &w);
        fx.check("loss.total", total);

        let net = fx.for_gradients(net, &device);
        let total = multitask_loss(&net, batch(&fx, &ad), &MultiTaskLoss::default(), &w);
        fx.check_gradients(&net, &total.backward(), &TorchLayout::default());
        fx.assert_all_checked();
    })
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("multitask_vgg");
        let device = Device::flex();
        let (net, _) = fx.load_perturbed(
            network(&device),
            &TorchLayout::default(),
            Some("vgg.features.9.weight"),
        );
        let out = net.forward(
            fx.float("input.rgb", &device),
            fx.float("input.mask", &device),
        );
        let err = fx
            .relative_error("eval.quaternion", out.quaternion)
            .max(fx.relative_error("eval.mask_logits", out.mask_logits.unwrap()));
        assert!(err > TOLERANCE, "{err:e}");
    })
}
