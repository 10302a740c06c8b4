//! The two RGB-D segmenters, the U-Net (`bench_torch_rgbd_unet.py`) and the
//! three-stream segmentation (`bench_torch_three_stream.py`), with the
//! segmentation task's loss (class-weighted cross-entropy plus soft dice).

use burn::tensor::Device;
use posekit_models::rgbd_unet::{RgbdUnet, RgbdUnetConfig};
use posekit_models::three_stream_seg::{ThreeStreamSeg, ThreeStreamSegConfig};
use posekit_nn::weights::TorchLayout;
use posekit_train::tasks::segmentation::{RgbdSegmenter, SegBatch, segmentation_loss};

use crate::fixture::{Fixture, TOLERANCE};

fn unet(fx: &Fixture, device: &Device) -> RgbdUnet {
    RgbdUnetConfig::new(fx.number("classes") as usize)
        .with_widths(fx.sizes("widths"))
        .with_bottleneck_width(fx.number("bottleneck") as usize)
        .init(device)
}

fn three_stream(fx: &Fixture, device: &Device) -> ThreeStreamSeg {
    ThreeStreamSegConfig::new(fx.number("classes") as usize)
        .with_widths(fx.sizes("widths"))
        .with_convs(fx.sizes("convs"))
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

fn matches_the_twin<M: RgbdSegmenter + Clone>(fx: &Fixture, net: M) {
    let device = Device::flex();
    let net = fx.load_into(net, &TorchLayout::default());
    let b = batch(fx, &device);
    fx.check("eval.logits", net.logits(b.rgb, b.depth));

    // The task's loss: weighted cross-entropy plus the soft dice (weight 1).
    let weights = class_weights(fx);
    let train = fx.for_loss(net.clone(), &device);
    let ad = device.clone().autodiff();
    let ce = segmentation_loss(&train, batch(fx, &ad), &weights, 0.0);
    let total = segmentation_loss(&train, batch(fx, &ad), &weights, 1.0);
    fx.check("loss.ce", ce.clone());
    fx.check("loss.dice", total.clone() - ce);
    fx.check("loss.total", total);

    let net = fx.for_gradients(net, &device);
    let total = segmentation_loss(&net, batch(fx, &ad), &weights, 1.0);
    fx.check_gradients(&net, &total.backward(), &TorchLayout::default());
    fx.assert_all_checked();
}

fn perturbation_is_caught<M: RgbdSegmenter + Clone>(fx: &Fixture, net: M, key: &str) {
    let device = Device::flex();
    let (net, _) = fx.load_perturbed(net, &TorchLayout::default(), Some(key));
    let b = batch(fx, &device);
    let err = fx.relative_error("eval.logits", net.logits(b.rgb, b.depth));
    assert!(err > TOLERANCE, "{key}: {err:e}");
}

#[test]
fn the_unet_matches_the_twin() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("rgbd_unet");
        matches_the_twin(&fx, unet(&fx, &Device::flex()));
    })
}

#[test]
fn the_three_stream_segmentation_matches_the_twin() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("three_stream_seg");
        matches_the_twin(&fx, three_stream(&fx, &Device::flex()));
    })
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("rgbd_unet");
        let key = "rrbs.2.conv_bn_relu.conv.weight";
        perturbation_is_caught(&fx, unet(&fx, &Device::flex()), key);
        let fx = Fixture::load("three_stream_seg");
        let key = "fused_encoder.1.layers.0.conv.weight";
        perturbation_is_caught(&fx, three_stream(&fx, &Device::flex()), key);
    })
}
