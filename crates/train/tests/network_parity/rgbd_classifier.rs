//! The two-branch RGB-D classifier against `bench_torch_rgbd_classifier.py`.

use burn::nn::loss::CrossEntropyLossConfig;
use burn::tensor::Device;
use posekit_models::rgbd_classifier::{RgbdClassifier, RgbdClassifierConfig};
use posekit_nn::weights::TorchLayout;

use crate::fixture::Fixture;

fn network(fx: &Fixture, device: &Device) -> RgbdClassifier {
    let widths: [usize; 4] = fx.sizes("widths").try_into().unwrap();
    RgbdClassifierConfig::new(fx.number("classes") as usize)
        .with_widths(widths)
        .init(device)
}

#[test]
fn outputs_loss_and_gradients_match_the_twin() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("rgbd_classifier");
        let device = Device::flex();
        let net = fx.load_into(network(&fx, &device), &TorchLayout::default());
        let logits = net
            .forward(
                fx.float("input.color", &device),
                fx.float("input.depth", &device),
            )
            .logits;
        fx.check("eval.logits", logits);

        let ad = device.clone().autodiff();
        let net = fx.for_gradients(net, &device);
        let logits = net
            .forward(fx.float("input.color", &ad), fx.float("input.depth", &ad))
            .logits;
        let loss = CrossEntropyLossConfig::new()
            .init(&ad)
            .forward(logits, fx.int("input.labels", &ad));
        fx.check("loss.total", loss.clone());
        fx.check_gradients(&net, &loss.backward(), &TorchLayout::default());
        fx.assert_all_checked();
    })
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("rgbd_classifier");
        let device = Device::flex();
        let (net, _) = fx.load_perturbed(
            network(&fx, &device),
            &TorchLayout::default(),
            Some("depth.1.conv.weight"),
        );
        let logits = net
            .forward(
                fx.float("input.color", &device),
                fx.float("input.depth", &device),
            )
            .logits;
        let err = fx.relative_error("eval.logits", logits);
        assert!(err > crate::fixture::TOLERANCE, "{err:e}");
    })
}
