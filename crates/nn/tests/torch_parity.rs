//! Numerical parity with PyTorch: torchvision's / timm's own modules against
//! posekit's, on weights and inputs that both sides compute from one formula
//! (`scripts/gen_torch_fixtures.py`, which also writes the committed
//! outputs). Each test writes the weights under *torch's* keys to a
//! temporary `.safetensors`, loads it through `posekit_nn::weights` (so the
//! key layouts, remap tables and the PyTorch adapter are exercised too), and
//! requires `max |ours − torch| ≤ 1e-4 · max |torch|` per output.

use posekit_nn::backbones::{
    EfficientNetConfig, EfficientNetVariant, ResNetConfig, ResNetDepth, ResNetV2Config, VggConfig,
};
use posekit_nn::blocks::{CbamConfig, PpmConfig};
use posekit_nn::weights::{LoadOptions, TorchLayout, load_torch};

#[path = "common/torch_fixture.rs"]
mod torch_fixture;
use torch_fixture::*;

#[test]
fn resnet18_matches_torchvision() {
    let fx = load_fixture("resnet18");
    let d = device();
    let (net, report) = loaded(
        ResNetConfig::new(ResNetDepth::R18)
            .with_num_classes(Some(1000))
            .init(&d),
        &fx,
    );
    assert!(
        report.missing.is_empty() && report.unused.is_empty(),
        "{report}"
    );
    assert_eq!(report.applied.len(), 102);
    let f = net.forward(fx.input(&d));
    fx.check("c3", f.c3);
    fx.check("c5", f.c5);
    fx.check("logits", net.classify(fx.input(&d)).unwrap());
}

#[test]
fn dilated_resnet18_matches_patched_torchvision() {
    let fx = load_fixture("resnet18_os8");
    let d = device();
    let cfg =
        ResNetConfig::new(ResNetDepth::R18).with_replace_stride_with_dilation([false, true, true]);
    assert_eq!(cfg.output_stride(), 8);
    let (net, report) = loaded(cfg.init(&d), &fx);
    // A headless backbone leaves the classifier unused.
    assert_eq!(
        report.unused,
        vec!["fc.bias".to_string(), "fc.weight".to_string()]
    );
    let f = net.forward(fx.input(&d));
    fx.check("c4", f.c4);
    fx.check("c5", f.c5);
}

#[test]
fn resnet50_with_dilated_layer4_matches_torchvision() {
    let fx = load_fixture("resnet50_os16");
    let d = device();
    let cfg =
        ResNetConfig::new(ResNetDepth::R50).with_replace_stride_with_dilation([false, false, true]);
    let (net, _) = loaded(cfg.init(&d), &fx);
    let f = net.forward(fx.input(&d));
    fx.check("c3", f.c3);
    fx.check("c5", f.c5);
}

#[test]
fn vgg16_features_match_torchvision() {
    let fx = load_fixture("vgg16_features");
    let d = device();
    let (net, report) = loaded(VggConfig::new().init(&d), &fx);
    assert_eq!(report.applied.len(), 26);
    let f = net.forward(fx.input(&d));
    fx.check("conv3", f.conv3);
    fx.check("conv5", f.conv5);
}

#[test]
fn efficientnet_b0_stages_match_torchvision() {
    let fx = load_fixture("efficientnet_b0");
    let d = device();
    let (net, report) = loaded(
        EfficientNetConfig::new(EfficientNetVariant::B0).init(&d),
        &fx,
    );
    assert!(report.missing.is_empty(), "{report}");
    // Headless: the 1×1 head (torch features.8, remapped to head.*) and the
    // classifier stay unused.
    assert!(
        report
            .unused
            .iter()
            .all(|k| k.starts_with("head.") || k.starts_with("classifier.")),
        "{report}"
    );
    assert_eq!(report.unused.len(), 7);
    let f = net.forward(fx.input(&d));
    fx.check("c2", f.c2);
    fx.check("c3", f.c3);
    fx.check("c5", f.c5);
}

#[test]
fn resnetv2_50_matches_timm() {
    let fx = load_fixture("resnetv2_50");
    let d = device();
    let (net, report) = loaded(
        ResNetV2Config::new().with_num_classes(Some(1000)).init(&d),
        &fx,
    );
    assert!(
        report.missing.is_empty() && report.unused.is_empty(),
        "{report}"
    );
    fx.check("c5", net.forward(fx.input(&d)).c5);
    fx.check("logits", net.classify(fx.input(&d)).unwrap());
}

#[test]
fn cbam_and_ppm_match_their_torch_definitions() {
    let d = device();
    let fx = load_fixture("cbam");
    let mut cbam = CbamConfig::new(32).with_reduction(8).init(&d);
    load_torch(
        &mut cbam,
        &fx.weights,
        &TorchLayout::default(),
        &LoadOptions::default(),
    )
    .unwrap();
    fx.check("out", cbam.forward(fx.input(&d)));

    let fx = load_fixture("ppm");
    let mut ppm = PpmConfig::new(16, 8).init(&d);
    load_torch(
        &mut ppm,
        &fx.weights,
        &TorchLayout::default(),
        &LoadOptions::default(),
    )
    .unwrap();
    fx.check("out", ppm.forward(fx.input(&d)));
}

#[test]
fn a_nested_pth_checkpoint_loads_like_safetensors() {
    use posekit_nn::blocks::ConvNormActConfig;
    let d = device();
    let fx = load_fixture("convnormact");
    let pth = fixture_dir().join("convnormact.pth");
    let mut block = ConvNormActConfig::new(4, 6).init(&d);
    let options = LoadOptions {
        top_level_key: Some("state_dict".into()),
        ..LoadOptions::default()
    };
    let report = load_torch(&mut block, &pth, &TorchLayout::default(), &options).unwrap();
    assert_eq!(report.applied.len(), 5, "{report}");
    assert_eq!(report.ignored, vec!["bn.num_batches_tracked".to_string()]);
    fx.check("out", block.forward(fx.input(&d)));
}
