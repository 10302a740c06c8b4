//! The keypoint-voting network in both designs (the paper's ResNet-50 v2
//! pyramid and PVNet's ResNet-18) against `bench_torch_keypoint_voting.py`,
//! with the task's loss (Eq. 7: cross-entropy, vector field, voting).

use burn::tensor::Device;
use posekit_models::keypoint_voting::{
    KeypointBackbone, KeypointDesign, KeypointVoting, KeypointVotingConfig,
};
use posekit_nn::weights::{LoadOptions, TorchWeights};
use posekit_train::tasks::keypoint_voting::{KeypointBatch, KeypointLossConfig, keypoint_loss};

use crate::fixture::{Fixture, TOLERANCE, twin_layout};

fn network(fx: &Fixture, device: &Device) -> KeypointVoting {
    let config = KeypointVotingConfig::new(fx.number("objects") as usize)
        .with_num_keypoints(fx.number("keypoints") as usize);
    let config = if fx.meta.get("pvnet_widths").is_some() {
        let widths: [usize; 5] = fx.sizes("pvnet_widths").try_into().unwrap();
        config
            .with_backbone(KeypointBackbone::PvnetResNet18)
            .with_pvnet_widths(widths)
    } else {
        config
            .with_pyramid_width(fx.number("pyramid_width") as usize)
            .with_decoder_width(fx.number("decoder_width") as usize)
    };
    config.init(device)
}

fn batch(fx: &Fixture, device: &Device) -> KeypointBatch {
    KeypointBatch {
        rgb: fx.float("input.rgb", device),
        labels: fx.int("input.labels", device),
        channels: fx.int("input.channels", device),
        mask: fx.float("input.mask", device),
        directions: fx.float("input.directions", device),
        keypoints: fx.float("input.keypoints", device),
    }
}

fn matches_the_twin(name: &str) {
    let fx = Fixture::load(name);
    let device = Device::flex();
    let net = fx.load_into(network(&fx, &device), &twin_layout());
    let out = net.forward(fx.float("input.rgb", &device));
    fx.check("eval.seg", out.seg);
    fx.check("eval.vectors", out.vectors);

    let ad = device.clone().autodiff();
    let config = KeypointLossConfig::default();
    let lambda = fx.number("lambda_pv");
    let train = fx.for_loss(net.clone(), &device);
    let loss = keypoint_loss(&train, batch(&fx, &ad), &config, lambda, &[]);
    fx.check("loss.seg", loss.seg);
    fx.check("loss.vector", loss.vector);
    fx.check("loss.voting", loss.voting);
    fx.check("loss.total", loss.total);

    let net = fx.for_gradients(net, &device);
    let total = keypoint_loss(&net, batch(&fx, &ad), &config, lambda, &[]).total;
    let grads = total.backward();
    fx.check_gradients(&net, &grads, &twin_layout());
    fx.check_adam_step(net, grads, &twin_layout());
    fx.assert_all_checked();
}

#[test]
fn the_pyramid_design_matches_the_twin() {
    crate::fixture::on_both_kernels(|| {
        matches_the_twin("keypoint_voting_pyramid");
    })
}

#[test]
fn the_pvnet_design_matches_the_twin() {
    crate::fixture::on_both_kernels(|| {
        matches_the_twin("keypoint_voting_pvnet");
    })
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    crate::fixture::on_both_kernels(|| {
        let device = Device::flex();
        for (name, key) in [
            ("keypoint_voting_pyramid", "design.levels.2.conv.weight"),
            (
                "keypoint_voting_pvnet",
                "design.backbone.layer3.1.conv1.weight",
            ),
        ] {
            let fx = Fixture::load(name);
            let (net, _) = fx.load_perturbed(network(&fx, &device), &twin_layout(), Some(key));
            let out = net.forward(fx.float("input.rgb", &device));
            let err = fx.relative_error("eval.vectors", out.vectors);
            assert!(err > TOLERANCE, "{name} {key}: {err:e}");
        }
    })
}

/// clean-pvnet's LINEMOD network: one object, 9 keypoints, its widths.
fn released_pvnet(device: &Device) -> KeypointVoting {
    KeypointVotingConfig::new(1)
        .with_num_keypoints(9)
        .with_backbone(KeypointBackbone::PvnetResNet18)
        .init(device)
}

#[test]
fn pvnet_released_checkpoints_load_as_they_are() {
    crate::fixture::on_both_kernels(|| {
        // Weights under clean-pvnet's own keys (`resnet18_8s.layer3.0.conv1`,
        // `conv8s.0`, `convraw.3`, …), through the network's own layout.
        let fx = Fixture::load("pvnet_released");
        let device = Device::flex();
        let mut net = released_pvnet(&device);
        let report = net
            .load_torch(&fx.weights(), &LoadOptions::default())
            .unwrap();
        assert!(
            report.missing.is_empty() && report.unused.is_empty(),
            "{report}"
        );
        let out = net.forward(fx.float("input.rgb", &device));
        fx.check("eval.seg", out.seg);
        fx.check("eval.vectors", out.vectors);
        fx.assert_all_checked();
    })
}

#[test]
fn a_pvnet_checkpoint_file_as_its_trainer_saves_it_loads_from_net() {
    // clean-pvnet's trainer saves `{net, optim, scheduler, recorder,
    // epoch}`; this one's `net` holds the stem alone.
    let fx = Fixture::load("pvnet_released");
    let device = Device::flex();
    let mut net = released_pvnet(&device);
    let options = LoadOptions {
        allow_missing: true,
        top_level_key: Some("net".into()),
    };
    let report = net
        .load_torch(&Fixture::file("pvnet_checkpoint.pth"), &options)
        .unwrap();
    let mut applied = report.applied.clone();
    applied.sort();
    assert_eq!(
        applied,
        [
            "design.backbone.bn1.beta",
            "design.backbone.bn1.gamma",
            "design.backbone.bn1.running_mean",
            "design.backbone.bn1.running_var",
            "design.backbone.conv1.weight",
        ],
        "{report}"
    );
    assert!(report.unused.is_empty(), "{report}");
    let KeypointDesign::Pvnet(p) = &net.design else {
        panic!("the PVNet design");
    };
    let loaded: Vec<f32> = p
        .backbone
        .conv1
        .weight
        .val()
        .into_data()
        .try_to_vec()
        .unwrap();
    let gamma: Vec<f32> = p.backbone.bn1.gamma.val().into_data().try_to_vec().unwrap();
    for (ours, key) in [
        (loaded, "resnet18_8s.conv1.weight"),
        (gamma, "resnet18_8s.bn1.weight"),
    ] {
        let want = fx.weight(key);
        assert_eq!(ours.len(), want.len(), "{key}");
        let equal = ours.iter().zip(want).filter(|(a, b)| a == b).count();
        assert_eq!(
            equal,
            want.len(),
            "{key}: {equal} of {} values as saved",
            want.len()
        );
    }
}
