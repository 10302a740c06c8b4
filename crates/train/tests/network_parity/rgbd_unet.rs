//! The two-branch RGB-D segmentation U-Net against `bench_torch_rgbd_unet.py`.

use burn::tensor::Device;
use posekit_models::rgbd_unet::{RgbdUnet, RgbdUnetConfig};
use posekit_nn::weights::TorchLayout;
use posekit_train::tasks::segmentation::{SegBatch, segmentation_loss};

use crate::fixture::{Fixture, TOLERANCE};

fn network(fx: &Fixture, device: &Device) -> RgbdUnet {
    RgbdUnetConfig::new(fx.number("classes") as usize)
        .with_widths(fx.sizes("widths"))
        .with_bottleneck_width(fx.number("bottleneck") as usize)
        .init(device)
}

fn batch(fx: &Fixture, device: &Device) -> SegBatch {
    SegBatch {
        rgb: fx.float("input.rgb", device),
        depth: fx.float("input.depth", device),
        labels: fx.int("input.labels", device),
    }
}

fn class_weights(fx: &Fixture) -> Vec<f32> {
    fx.meta["class_weights"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_f64().unwrap() as f32)
        .collect()
}

#[test]
fn outputs_loss_terms_and_gradients_match_the_twin() {
    let fx = Fixture::load("rgbd_unet");
    let device = Device::flex();
    let net = fx.load_into(network(&fx, &device), &TorchLayout::default());
    let b = batch(&fx, &device);
    fx.check("eval.logits", net.forward(b.rgb, b.depth));

    // The task's loss: weighted cross-entropy plus the soft dice (weight 1).
    let weights = class_weights(&fx);
    let train = fx.for_loss(net.clone(), &device);
    let ad = device.clone().autodiff();
    let ce = segmentation_loss(&train, batch(&fx, &ad), &weights, 0.0);
    let total = segmentation_loss(&train, batch(&fx, &ad), &weights, 1.0);
    fx.check("loss.ce", ce.clone());
    fx.check("loss.dice", total.clone() - ce);
    fx.check("loss.total", total);

    let net = fx.for_gradients(net, &device);
    let total = segmentation_loss(&net, batch(&fx, &ad), &weights, 1.0);
    fx.check_gradients(&net, &total.backward(), &TorchLayout::default());
    fx.assert_all_checked();
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    let fx = Fixture::load("rgbd_unet");
    let device = Device::flex();
    let (net, _) = fx.load_perturbed(
        network(&fx, &device),
        &TorchLayout::default(),
        Some("rrbs.2.conv_bn_relu.conv.weight"),
    );
    let b = batch(&fx, &device);
    let err = fx.relative_error("eval.logits", net.forward(b.rgb, b.depth));
    assert!(err > TOLERANCE, "{err:e}");
}
