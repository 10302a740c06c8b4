use super::*;
use posekit_nn::testing::test_device;

fn tiny() -> RgbdUnetConfig {
    RgbdUnetConfig::new(3)
        .with_widths(vec![4, 8])
        .with_bottleneck_width(8)
}

#[test]
fn logits_have_the_input_size_even_for_odd_sizes() {
    let d = test_device();
    for config in [
        tiny(),
        tiny().with_fusion(BranchFusion::Shared),
        tiny().with_depth_branch(false),
        tiny().with_rrb(false).with_ppm_bins(vec![]),
        tiny().with_upsampling(Upsampling::Transposed { kernel: 2 }),
    ] {
        let net = config.init(&d);
        for (h, w) in [(16, 24), (15, 21), (3, 5)] {
            let y = net.forward(
                Tensor::zeros([2, 3, h, w], &d),
                Tensor::zeros([2, 1, h, w], &d),
            );
            assert_eq!(y.dims(), [2, 3, h, w], "{config:?} at {h}×{w}");
        }
    }
}

#[test]
fn parameter_count_of_the_default_layout() {
    // widths [4, 8], bottleneck 8, 3 classes, batch norm (convs without
    // bias, BN γ/β = 2 per channel):
    // colour enc₀ 3·4·9 + 4·4·9 = 252, BN 16; enc₁ 4·8·9 + 8·8·9 = 864,
    //   BN 32                                                  → 1164
    // depth  enc₀ 1·4·9 + 4·4·9 = 180, BN 16; enc₁ 864, BN 32 → 1092
    // bottleneck 16·8·9 + 8·8·9 = 1728, BN 32                  → 1760
    // PPM: 4 bins × (8·2 conv + 2·2 BN) = 80; fusion (8 + 4·2)·8·9
    //   = 1152, BN 16                                          → 1248
    // RRB₀ (8 → 4): 1×1 8·4 + 4 = 36, 3×3 4·4·9 + BN 8 = 152,
    //   3×3 4·4·9 + 4 = 148                                    →  336
    // RRB₁ (16 → 8): 16·8 + 8 = 136, 8·8·9 + 16 = 592,
    //   8·8·9 + 8 = 584                                        → 1312
    // decoder at 1/2: (8 + 8)·8·9 + 8·8·9 = 1728, BN 32        → 1760
    // decoder at 1/1: (8 + 4)·4·9 + 4·4·9 = 576, BN 16         →  592
    // head 4·3 + 3                                             →   15
    let net = tiny().init(&test_device());
    assert_eq!(
        posekit_nn::weights::parameter_count(&net),
        1164 + 1092 + 1760 + 1248 + 336 + 1312 + 1760 + 592 + 15
    );
    // The ablation drops the depth branch and halves the fused widths.
    let rgb_only = tiny().with_depth_branch(false).init(&test_device());
    assert!(rgb_only.depth.is_none());
    assert_eq!(rgb_only.rrbs[0].conv1x1.weight.dims(), [4, 4, 1, 1]);
    assert_eq!(rgb_only.bottleneck[0].conv.weight.dims(), [8, 8, 3, 3]);
}

#[test]
fn the_depth_branch_changes_the_logits_only_when_present() {
    let d = test_device();
    let color = Tensor::<4>::random(
        [1, 3, 12, 12],
        burn::tensor::Distribution::Uniform(-1.0, 1.0),
        &d,
    );
    // A textured depth map, not a constant one: with a constant map a
    // tiny randomly initialised branch can leave every channel dead
    // after its ReLUs (seen in about 2 % of inits).
    let near = Tensor::<4>::random(
        [1, 1, 12, 12],
        burn::tensor::Distribution::Uniform(0.0, 2.0),
        &d,
    );
    let far = near.clone() * 1.5 + 0.5;
    let delta = |net: &RgbdUnet| {
        let a = net.forward(color.clone(), near.clone());
        let b = net.forward(color.clone(), far.clone());
        (a - b).abs().max().into_scalar::<f32>()
    };
    let with = tiny().init(&d);
    let without = tiny().with_depth_branch(false).init(&d);
    // Through a freshly initialised net the depth branch moves the logits
    // by about 1 % of their size, sometimes far less (a long tail down
    // to 1e-5 over 400 inits): any change at all shows the path is
    // wired, and a missing path gives exactly zero.
    let dw = delta(&with);
    assert!(dw > 0.0, "depth must reach the logits: {dw}");
    assert_eq!(delta(&without), 0.0);
}

#[test]
fn bad_configs_are_errors_naming_the_field() {
    let e = |c: RgbdUnetConfig| c.validate().unwrap_err().to_string();
    assert!(e(RgbdUnetConfig::new(1)).contains("num_classes"));
    assert!(e(tiny().with_widths(vec![])).contains("widths"));
    assert!(e(tiny().with_widths(vec![4, 0])).contains("widths"));
    assert!(e(tiny().with_ppm_bins(vec![1, 0])).contains("ppm_bins"));
    assert!(e(tiny().with_bottleneck_width(2)).contains("PPM bins"));
    assert!(e(tiny().with_upsampling(Upsampling::Transposed { kernel: 3 })).contains("kernel"));
    assert!(tiny().validate().is_ok());
}
