use super::*;
use posekit_nn::testing::test_device;
use posekit_nn::weights::parameter_count;

fn tiny() -> MultiTaskVggConfig {
    MultiTaskVggConfig::new()
        .with_vgg_width_divisor(16)
        .with_mask_widths([4, 8, 8])
        .with_fusion_widths(vec![16])
        .with_fc_width(32)
        .with_decoder_widths([16, 8, 8, 4, 4])
}

#[test]
fn shapes_at_480x640() {
    let d = test_device();
    let net = tiny().init(&d);
    let rgb = Tensor::<4>::zeros([1, 3, 480, 640], &d);
    let mask = Tensor::<4>::ones([1, 1, 480, 640], &d);
    let feats = net.vgg.forward(rgb.clone());
    let pool5 = max_pool2d(feats.conv5, MaxPoolOptions::new([2, 2]));
    assert_eq!(pool5.dims(), [1, 32, 15, 20]);
    let mut m = mask.clone();
    for conv in &net.mask_branch {
        m = conv.forward(m);
    }
    assert_eq!(m.dims(), [1, 8, 15, 20]);
    let out = net.forward(rgb, mask);
    assert_eq!(out.translation.dims(), [1, 3]);
    assert_eq!(out.quaternion.dims(), [1, 4]);
    assert_eq!(out.mask_logits.unwrap().dims(), [1, 1, 480, 640]);
}

#[test]
fn odd_sizes_give_full_size_masks() {
    let d = test_device();
    let net = tiny()
        .with_pool_grid([3, 4])
        .with_pool(FeaturePool::Max)
        .init(&d);
    let out = net.forward(
        Tensor::zeros([2, 3, 120, 160], &d),
        Tensor::ones([2, 1, 120, 160], &d),
    );
    assert_eq!(out.translation.dims(), [2, 3]);
    assert_eq!(out.mask_logits.unwrap().dims(), [2, 1, 120, 160]);
}

#[test]
fn parameter_count_of_the_full_network() {
    // Full width, posekit's defaults, without the decoder:
    // VGG16 convs 14_714_688; mask branch 1·64·121 + 64 = 7_808,
    // 64·128·49 + 128 = 401_536, 128·256·9 + 256 = 295_168;
    // fusion 768·512·9 + 512 = 3_539_456; heads (a) 512·2048 + 2048
    // twice = 2_101_248, FC(3) 6_147, FC(4) 8_196.
    let d = test_device();
    let net = MultiTaskVggConfig::new().with_decoder(false).init(&d);
    assert_eq!(
        parameter_count(&net),
        14_714_688 + 7_808 + 401_536 + 295_168 + 3_539_456 + 2_101_248 + 6_147 + 8_196
    );
}

#[test]
fn head_layouts_and_the_masked_image_variant() {
    let d = test_device();
    for layout in [
        HeadLayout::Separate,
        HeadLayout::SeparateDeep,
        HeadLayout::SharedTrunk,
    ] {
        let net = tiny()
            .with_head_layout(layout)
            .with_mask_input(MaskInput::MaskedImage)
            .with_decoder(false)
            .init(&d);
        assert!(net.mask_branch.is_empty() && net.mask_out.is_none());
        let (t, q) = match layout {
            HeadLayout::Separate => (1, 0),
            HeadLayout::SeparateDeep => (2, 0),
            HeadLayout::SharedTrunk => (0, 2),
        };
        assert_eq!((net.t_hidden.len(), net.trunk.len()), (t, q));
        let out = net.forward(
            Tensor::ones([1, 3, 64, 64], &d),
            Tensor::zeros([1, 1, 64, 64], &d),
        );
        assert_eq!(out.quaternion.dims(), [1, 4]);
        assert!(out.mask_logits.is_none());
    }
}

#[test]
fn the_masked_image_variant_sees_only_the_mask() {
    // With the mask zero everywhere the trunk sees zeros, so the output
    // does not depend on the colours.
    let d = test_device();
    let net = tiny()
        .with_mask_input(MaskInput::MaskedImage)
        .with_decoder(false)
        .init(&d);
    let zero = Tensor::<4>::zeros([1, 1, 64, 64], &d);
    let a = net.forward(Tensor::ones([1, 3, 64, 64], &d), zero.clone());
    let b = net.forward(Tensor::zeros([1, 3, 64, 64], &d), zero);
    let a: Vec<f32> = a.translation.into_data().try_into_vec().unwrap();
    let b: Vec<f32> = b.translation.into_data().try_into_vec().unwrap();
    assert_eq!(a, b);
}
