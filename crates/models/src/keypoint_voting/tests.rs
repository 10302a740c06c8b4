use super::*;
use posekit_nn::testing::test_device;

fn tiny(backbone: KeypointBackbone) -> KeypointVotingConfig {
    KeypointVotingConfig::new(3)
        .with_backbone(backbone)
        .with_layers([1, 1, 1, 1])
        .with_pyramid_width(16)
        .with_decoder_width(16)
        .with_pvnet_widths([16, 16, 8, 8, 8])
}

#[test]
fn both_designs_give_full_resolution_logits_and_vectors() {
    let d = test_device();
    for (backbone, pyramid) in [
        (
            KeypointBackbone::ResNet50V2Pyramid,
            PyramidSource::ExtraConvs,
        ),
        (
            KeypointBackbone::ResNet50V2Pyramid,
            PyramidSource::BackboneStages,
        ),
        (KeypointBackbone::PvnetResNet18, PyramidSource::ExtraConvs),
    ] {
        let net = tiny(backbone).with_pyramid(pyramid).init(&d);
        let out = net.forward(Tensor::zeros([2, 3, 64, 96], &d));
        assert_eq!(out.seg.dims(), [2, 4, 64, 96], "{backbone:?} {pyramid:?}");
        assert_eq!(out.vectors.dims(), [2, 3 * 8 * 2, 64, 96]);
        assert_eq!(out.vectors_of(2).dims(), [2, 16, 64, 96]);
    }
}

#[test]
fn vectors_of_takes_the_class_block() {
    let d = test_device();
    let net = tiny(KeypointBackbone::PvnetResNet18).init(&d);
    let out = net.forward(Tensor::random(
        [1, 3, 32, 32],
        burn::tensor::Distribution::Default,
        &d,
    ));
    let all: Vec<f32> = out.vectors.clone().into_data().try_to_vec().unwrap();
    let one: Vec<f32> = out.vectors_of(1).into_data().try_to_vec().unwrap();
    // Channels 16..32 of the whole field.
    assert_eq!(one, all[16 * 32 * 32..32 * 32 * 32]);
}

#[test]
fn the_literal_reading_runs_only_the_first_resnet_stage() {
    let d = test_device();
    let net = KeypointVotingConfig::new(13).init(&d);
    let KeypointDesign::Pyramid(p) = &net.design else {
        panic!("the default design is the pyramid");
    };
    assert_eq!(p.backbone.stages.len(), 1);
    assert_eq!(p.down.len(), 3);
    // The paper's LINEMOD heads: 13 objects + background and 8·2·13 = 208
    // vector channels, from one 1×1 convolution.
    assert_eq!(net.head.weight.dims()[0], 14 + 208);
    let out = net.forward(Tensor::zeros([1, 3, 64, 64], &d));
    assert_eq!(out.seg.dims(), [1, 14, 64, 64]);
    assert_eq!(out.vectors.dims(), [1, 208, 64, 64]);
}

#[test]
fn bad_configs_name_their_field() {
    let e = KeypointVotingConfig::new(0)
        .validate()
        .unwrap_err()
        .to_string();
    assert!(e.contains("num_objects"));
    let e = KeypointVotingConfig::new(2)
        .with_num_keypoints(3)
        .validate()
        .unwrap_err()
        .to_string();
    assert!(e.contains("num_keypoints"));
    let e = KeypointVotingConfig::new(2)
        .with_level_kernel(2)
        .validate()
        .unwrap_err()
        .to_string();
    assert!(e.contains("level_kernel"));
}

#[test]
fn the_largest_region_keeps_one_8_connected_blob() {
    use crate::keypoint_voting::decode::keep_largest_region;
    // 6×4: a 5-pixel diagonal blob (8-connected only) and a 4-pixel square.
    let rows = ["#...##", ".#..##", "..#...", "...##."];
    let mut mask: Vec<bool> = rows.concat().chars().map(|c| c == '#').collect();
    keep_largest_region(&mut mask, 6, 4);
    let kept: String = mask.iter().map(|&m| if m { '#' } else { '.' }).collect();
    assert_eq!(kept, ["#.....", ".#....", "..#...", "...##."].concat());
    // Two equal blobs: the first in reading order stays; nothing stays empty.
    let mut tie: Vec<bool> = "##..##".chars().map(|c| c == '#').collect();
    keep_largest_region(&mut tie, 6, 1);
    assert_eq!(tie, [true, true, false, false, false, false]);
    let mut none = vec![false; 6];
    keep_largest_region(&mut none, 3, 2);
    assert_eq!(none, vec![false; 6]);
}
