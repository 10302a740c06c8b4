//! The centre-voting network (EfficientNet-B0 + BiFPN) against
//! `bench_torch_center_voting.py`, with the task's loss (Eq. 6) under the
//! shape-match rotation term and QLoss.

use burn::tensor::Device;
use posekit_models::center_voting::{CenterVoting, CenterVotingConfig};
use posekit_nn::backbones::{EfficientNet, EfficientNetVariant};
use posekit_nn::weights::TorchLayout;
use posekit_train::tasks::center_voting::{
    CenterLossConfig, CenterTargets, InstanceTargets, RotationLoss, center_loss,
};

use crate::fixture::{Fixture, TOLERANCE};

fn network(fx: &Fixture, device: &Device) -> CenterVoting {
    let decoder: [usize; 2] = fx.sizes("decoder_widths").try_into().unwrap();
    CenterVotingConfig::new(fx.number("objects") as usize)
        .with_variant(EfficientNetVariant::B0)
        .with_bifpn_width(Some(fx.number("bifpn_width") as usize))
        .with_bifpn_repeats(Some(fx.number("bifpn_repeats") as usize))
        .with_decoder_widths(decoder)
        .with_pad_multiple(fx.number("pad_multiple") as usize)
        .with_stochastic_depth(0.0)
        .init(device)
}

/// torchvision's EfficientNet keys, under the twin's `backbone.`.
fn layout() -> TorchLayout {
    TorchLayout {
        remap: EfficientNet::torch_remap()
            .into_iter()
            .map(|(from, to)| {
                let from = from.strip_prefix('^').expect("anchored at the key's start");
                (format!(r"^backbone\.{from}"), format!("backbone.{to}"))
            })
            .collect(),
        contiguous_indices: false,
    }
}

fn targets(fx: &Fixture, device: &Device) -> CenterTargets {
    CenterTargets {
        labels: fx.int("input.labels", device),
        mask: fx.float("input.mask", device),
        direction_channels: fx.int("input.direction_channels", device),
        depth_channel: fx.int("input.depth_channel", device),
        quaternion_channels: fx.int("input.quaternion_channels", device),
        directions: fx.float("input.directions", device),
        depth: fx.float("input.depth", device),
        quaternions: fx.float("input.quaternions", device),
        instances: InstanceTargets {
            pixel_instance: fx.ints("input.pixel_instance"),
            quaternions: fx.float("input.instance_quaternions", device),
            translations: fx.float("input.instance_translations", device),
            rays: fx.float("input.instance_rays", device),
            points: fx.float("input.instance_points", device),
            symmetric: fx
                .ints("input.instance_symmetric")
                .iter()
                .map(|&s| s == 1)
                .collect(),
        },
    }
}

#[test]
fn outputs_loss_terms_and_gradients_match_the_twin() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("center_voting");
        let device = Device::flex();
        let net = fx.load_into(network(&fx, &device), &layout());
        let out = net.forward(fx.float("input.rgb", &device));
        fx.check("eval.seg", out.seg);
        fx.check("eval.directions", out.directions);
        fx.check("eval.depth", out.depth);
        fx.check("eval.quaternions", out.quaternions);

        let ad = device.clone().autodiff();
        let shape_match = CenterLossConfig {
            gamma: Some(fx.number("gamma")),
            ..CenterLossConfig::default()
        };
        let q_loss = CenterLossConfig {
            rotation: RotationLoss::QLoss,
            ..CenterLossConfig::default()
        };
        let train = fx.for_loss(net.clone(), &device);
        let loss = |config: &CenterLossConfig| {
            let out = train.forward(fx.float("input.rgb", &ad));
            center_loss(out, targets(&fx, &ad), config, &[]).unwrap()
        };
        let terms = loss(&shape_match);
        fx.check("loss.seg", terms.seg);
        fx.check("loss.translation", terms.translation);
        fx.check("loss.rotation", terms.rotation);
        fx.check("loss.total", terms.total);
        fx.check("loss.rotation_qloss", loss(&q_loss).rotation);

        let net = fx.for_gradients(net, &device);
        let out = net.forward(fx.float("input.rgb", &ad));
        let total = center_loss(out, targets(&fx, &ad), &shape_match, &[])
            .unwrap()
            .total;
        fx.check_gradients(&net, &total.backward(), &layout());
        fx.assert_all_checked();
    })
}

#[test]
fn one_weight_off_by_1e_3_is_caught() {
    crate::fixture::on_both_kernels(|| {
        let fx = Fixture::load("center_voting");
        let device = Device::flex();
        let (net, _) = fx.load_perturbed(
            network(&fx, &device),
            &layout(),
            Some("bifpn.0.td_convs.2.pointwise.conv.weight"),
        );
        let out = net.forward(fx.float("input.rgb", &device));
        let err = fx.relative_error("eval.quaternions", out.quaternions);
        assert!(err > TOLERANCE, "{err:e}");
    })
}
