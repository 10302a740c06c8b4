use super::*;
use posekit_nn::testing::test_device;

fn tiny(k: usize) -> CenterVotingConfig {
    CenterVotingConfig::new(k)
        .with_variant(EfficientNetVariant::B0)
        .with_bifpn_width(Some(16))
        .with_bifpn_repeats(Some(1))
        .with_decoder_widths([16, 8])
}

#[test]
fn outputs_are_cropped_to_the_input_and_quaternions_are_unit() {
    let d = test_device();
    let net = tiny(3).init(&d);
    // 100×72 pads to 128×128: P2 32×32 … P7 1×1.
    let x = Tensor::<4>::random([2, 3, 100, 72], burn::tensor::Distribution::Default, &d);
    let out = net.forward(x);
    assert_eq!(out.seg.dims(), [2, 4, 100, 72]);
    assert_eq!(out.directions.dims(), [2, 6, 100, 72]);
    assert_eq!(out.depth.dims(), [2, 3, 100, 72]);
    assert_eq!(out.quaternions.dims(), [2, 12, 100, 72]);
    assert_eq!(out.quaternions_of(2).dims(), [2, 4, 100, 72]);
    let norms: Vec<f32> = out
        .quaternions
        .reshape([2, 3, 4, 100, 72])
        .square()
        .sum_dim(2)
        .into_data()
        .try_to_vec()
        .unwrap();
    assert!(
        norms.iter().all(|n| (n - 1.0).abs() < 1e-4),
        "{:?}",
        &norms[..4]
    );
    let agnostic = tiny(3)
        .with_head_layout(CenterHeadLayout::ClassAgnostic)
        .init(&d);
    let out = agnostic.forward(Tensor::zeros([1, 3, 64, 64], &d));
    assert_eq!(out.directions_of(2).dims(), [1, 2, 64, 64]);
    assert_eq!(out.depth.dims(), [1, 1, 64, 64]);
    assert_eq!(out.quaternions.dims(), [1, 4, 64, 64]);
}

#[test]
fn class_blocks_are_the_head_channels_of_their_class() {
    let d = test_device();
    let net = tiny(2).init(&d);
    let out = net.forward(Tensor::random(
        [1, 3, 32, 32],
        burn::tensor::Distribution::Default,
        &d,
    ));
    let all: Vec<f32> = out.directions.clone().into_data().try_to_vec().unwrap();
    let second: Vec<f32> = out.directions_of(1).into_data().try_to_vec().unwrap();
    assert_eq!(&all[2 * 32 * 32..], &second[..]);
    let q: Vec<f32> = out.quaternions.clone().into_data().try_to_vec().unwrap();
    let q1: Vec<f32> = out.quaternions_of(1).into_data().try_to_vec().unwrap();
    assert_eq!(&q[4 * 32 * 32..], &q1[..]);
}

#[test]
fn the_b4_configuration_counts_its_parameters_part_by_part() {
    // Spec §2.8 asks for the count against the paper's "about 17 M"
    // (docs/training.md reports it). Built at K = 13 (LINEMOD), never
    // run: the backbone must be torchvision's EfficientNet-B4 feature
    // extractor without its 1×1 head (16 742 216 parameters, counted
    // with torchvision 0.30), and the decoder's first transposed
    // convolution 6·224 → 256 at 4×4 the largest single layer.
    use posekit_nn::weights::parameter_count as count;
    let d = test_device();
    let net = CenterVotingConfig::new(13).init(&d);
    assert_eq!(count(&net.backbone), 16_742_216);
    assert_eq!(count(&net.up[0].up), 1344 * 256 * 16 + 256);
    let bifpn: usize = net.bifpn.iter().map(count).sum();
    // Per layer: 10 separable convs (3×3 depthwise with bias, 1×1
    // pointwise without, BN γ β) and 5·2 + 4·3 + 2 fusion weights.
    let separable = 224 * 9 + 224 + 224 * 224 + 2 * 224;
    assert_eq!(bifpn, 7 * (10 * separable + 24));
    assert_eq!(count(&net.pose_head), 128 * 91 + 91);
    assert_eq!(count(&net.seg_head), 128 * 14 + 14);
}

#[test]
fn variant_table_and_bad_configs() {
    let b0 = CenterVotingConfig::new(1).with_variant(EfficientNetVariant::B0);
    assert_eq!(b0.bifpn(), (64, 3));
    assert_eq!(CenterVotingConfig::new(1).bifpn(), (224, 7));
    assert_eq!(b0.clone().with_bifpn_width(Some(32)).bifpn(), (32, 3));
    assert!(
        CenterVotingConfig::new(0)
            .validate()
            .unwrap_err()
            .to_string()
            .contains("num_objects")
    );
    assert!(
        b0.clone()
            .with_pad_multiple(6)
            .validate()
            .unwrap_err()
            .to_string()
            .contains("pad_multiple")
    );
    assert!(
        b0.with_bifpn_repeats(Some(0))
            .validate()
            .unwrap_err()
            .to_string()
            .contains("bifpn_repeats")
    );
}
