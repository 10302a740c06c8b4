use super::*;
use burn::module::Module;
use posekit_nn::testing::test_device;

fn tiny() -> ThreeStreamSegConfig {
    ThreeStreamSegConfig::new(4)
        .with_widths(vec![4, 8, 8])
        .with_convs(vec![1, 2, 1])
}

#[test]
fn logits_have_the_input_size_for_every_variant() {
    let d = test_device();
    for (cm, cl, fusion, fused, skip) in [
        (
            true,
            true,
            InitialFusion::Concat1x1,
            FusedStreamInput::AddGuided,
            SkipMerge::Add,
        ),
        (
            false,
            true,
            InitialFusion::Sum,
            FusedStreamInput::Independent,
            SkipMerge::Concat,
        ),
        (
            true,
            false,
            InitialFusion::Concat1x1,
            FusedStreamInput::Independent,
            SkipMerge::Add,
        ),
        (
            false,
            false,
            InitialFusion::Sum,
            FusedStreamInput::AddGuided,
            SkipMerge::Add,
        ),
    ] {
        let net = tiny()
            .with_cross_modal(cm)
            .with_cross_layer(cl)
            .with_initial_fusion(fusion)
            .with_fused_input(fused)
            .with_skip(skip)
            .init(&d);
        // 24 × 20 is divisible by 8; 27 × 19 is not (odd sizes pool
        // with the last row/column dropped and unpool back to size).
        for [h, w] in [[24, 20], [27, 19]] {
            let y = net.forward(
                Tensor::ones([2, 3, h, w], &d),
                Tensor::ones([2, 1, h, w], &d),
            );
            assert_eq!(y.dims(), [2, 4, h, w]);
        }
    }
}

#[test]
fn module_counts_follow_the_ablation_switches() {
    let d = test_device();
    let full = tiny().init(&d);
    assert_eq!(
        (
            full.cross_modal.len(),
            full.cross_layer_rgb.len(),
            full.fused_encoder.len()
        ),
        (3, 2, 2)
    );
    let none = tiny()
        .with_cross_modal(false)
        .with_cross_layer(false)
        .init(&d);
    assert!(none.cross_modal.is_empty() && none.cross_layer_fused.is_empty());
    // The gates are all the ablation removes: CM has two 2→1 7×7 gates
    // per stage (2·(98 + 1) parameters), CL one per stream per stage
    // after the first (99 each).
    let gate = 2 * 7 * 7 + 1;
    assert_eq!(
        full.num_params() - none.num_params(),
        3 * 2 * gate + 3 * 2 * gate
    );
}

#[test]
fn exact_parameter_count_of_a_small_network() {
    // widths [4, 8], one conv per stage, Concat1x1 fusion, CM + CL,
    // add skips, 3×3 head to 3 classes.
    let net = ThreeStreamSegConfig::new(3)
        .with_widths(vec![4, 8])
        .with_convs(vec![1, 1])
        .init(&test_device());
    // Conv-BN (no bias): k²·i·o + 4·o (burn counts BN's γ, β and its
    // running mean and variance).
    let cna = |i: usize, o: usize, k: usize| k * k * i * o + 4 * o;
    let encoders = cna(3, 4, 3) + cna(4, 8, 3) // RGB
        + cna(1, 4, 3) + cna(4, 8, 3) // depth
        + cna(4, 8, 3); // fused stage 1
    let fusion = cna(8, 4, 1);
    let gate = 2 * 7 * 7 + 1;
    let cm = 2 * 2 * gate;
    let cl = 3 * gate;
    // Decoder stage 1: 8 → 4; stage 0: 4 → 4; per stream.
    let decoders = 3 * (cna(8, 4, 3) + cna(4, 4, 3));
    let head = 9 * 12 * 3 + 3;
    assert_eq!(
        net.num_params(),
        encoders + fusion + cm + cl + decoders + head
    );
}

#[test]
fn bad_configs_are_reported() {
    assert!(tiny().with_convs(vec![1, 1]).validate().is_err());
    assert!(tiny().with_head_kernel(2).validate().is_err());
    assert!(ThreeStreamSegConfig::new(1).validate().is_err());
    assert!(
        tiny()
            .with_widths(vec![])
            .with_convs(vec![])
            .validate()
            .is_err()
    );
    assert_eq!(tiny().size_multiple(), 8);
}

#[test]
#[should_panic(expected = "ThreeStreamSeg: RGB and depth must share batch and size")]
fn mismatched_inputs_panic() {
    let d = test_device();
    tiny().init(&d).forward(
        Tensor::zeros([1, 3, 16, 16], &d),
        Tensor::zeros([1, 1, 16, 8], &d),
    );
}
