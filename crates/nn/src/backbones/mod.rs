//! Headless backbones with named feature outputs and torchvision/timm
//! checkpoint layouts ([`crate::weights`]).

pub mod efficientnet;
pub mod resnet;
pub mod resnet_v2;
pub mod vgg;

pub use efficientnet::{EfficientNet, EfficientNetConfig, EfficientNetVariant};
pub use resnet::{DilationRule, ResNet, ResNetConfig, ResNetDepth};
pub use resnet_v2::{ResNetV2, ResNetV2Config};
pub use vgg::{
    SsdVggBase, SsdVggBaseConfig, SsdVggFeatures, Vgg, VggConfig, VggDepth, VggFeatures,
};

use burn::tensor::Tensor;

use crate::weights::{TorchLayout, TorchWeights};

/// The five feature taps of a ResNet, ResNet v2 or EfficientNet, finest
/// first: `c1` at stride 2 through `c5` at stride 32 (less where stages are
/// dilated). Each backbone's `forward` says which stage each tap is and its
/// channels.
#[derive(Debug, Clone)]
pub struct BackboneFeatures {
    /// Stride 2.
    pub c1: Tensor<4>,
    /// Stride 4.
    pub c2: Tensor<4>,
    /// Stride 8.
    pub c3: Tensor<4>,
    /// Stride 16 (8 when dilated).
    pub c4: Tensor<4>,
    /// Stride 32 (16 or 8 when dilated).
    pub c5: Tensor<4>,
}

impl TorchWeights for ResNet {
    fn torch_layout() -> TorchLayout {
        TorchLayout {
            remap: ResNet::torch_remap(),
            contiguous_indices: false,
        }
    }
}

impl TorchWeights for ResNetV2 {
    /// timm's keys are the module's paths.
    fn torch_layout() -> TorchLayout {
        TorchLayout::default()
    }
}

impl TorchWeights for EfficientNet {
    fn torch_layout() -> TorchLayout {
        TorchLayout {
            remap: EfficientNet::torch_remap(),
            contiguous_indices: false,
        }
    }
}

impl TorchWeights for Vgg {
    fn torch_layout() -> TorchLayout {
        TorchLayout {
            remap: Vec::new(),
            contiguous_indices: true,
        }
    }
}

impl TorchWeights for SsdVggBase {
    /// `features.*` of a torchvision VGG16; `fc6`/`fc7` keep their
    /// initialisation unless the file carries them under those names.
    fn torch_layout() -> TorchLayout {
        TorchLayout {
            remap: Vec::new(),
            contiguous_indices: true,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{fill_conv, test_device};
    use crate::weights::parameter_count;
    use burn::tensor::Tensor;

    // ---------------------------------------------------------------------
    // Published parameter counts (torchvision / timm, with classifiers)
    // ---------------------------------------------------------------------

    #[test]
    fn parameter_counts_match_the_published_ones() {
        let d = test_device();
        let resnet = |depth| {
            parameter_count(
                &ResNetConfig::new(depth)
                    .with_num_classes(Some(1000))
                    .init(&d),
            )
        };
        assert_eq!(resnet(ResNetDepth::R18), 11_689_512);
        assert_eq!(resnet(ResNetDepth::R34), 21_797_672);
        assert_eq!(resnet(ResNetDepth::R50), 25_557_032);
        assert_eq!(
            parameter_count(&VggConfig::new().with_num_classes(Some(1000)).init(&d)),
            138_357_544
        );
        let effnet = |v| {
            parameter_count(
                &EfficientNetConfig::new(v)
                    .with_num_classes(Some(1000))
                    .init(&d),
            )
        };
        assert_eq!(effnet(EfficientNetVariant::B0), 5_288_548);
        assert_eq!(effnet(EfficientNetVariant::B4), 19_341_616);
        // timm resnetv2_50
        assert_eq!(
            parameter_count(&ResNetV2Config::new().with_num_classes(Some(1000)).init(&d)),
            25_549_352
        );
    }

    #[test]
    fn efficientnet_variant_table_scales_like_torchvision() {
        // torchvision efficientnet_b4: stem 48, stage widths 24 32 56 112 160
        // 272 448, blocks 2 4 4 6 6 8 2, head 1792.
        let c = EfficientNetConfig::new(EfficientNetVariant::B4);
        let s = c.stages();
        assert_eq!(c.stem_channels(), 48);
        assert_eq!(
            s.iter().map(|s| s.out_channels).collect::<Vec<_>>(),
            [24, 32, 56, 112, 160, 272, 448]
        );
        assert_eq!(
            s.iter().map(|s| s.blocks).collect::<Vec<_>>(),
            [2, 4, 4, 6, 6, 8, 2]
        );
        assert_eq!(c.head_channels(), 1792);
        assert_eq!(c.feature_channels(), [24, 32, 56, 160, 448]);
    }

    // ---------------------------------------------------------------------
    // Shapes
    // ---------------------------------------------------------------------

    #[test]
    fn resnet_feature_strides_with_and_without_dilation() {
        let d = test_device();
        let x = Tensor::<4>::zeros([1, 3, 64, 48], &d);
        let f = ResNetConfig::new(ResNetDepth::R18)
            .init(&d)
            .forward(x.clone());
        assert_eq!(f.c1.dims(), [1, 64, 32, 24]);
        assert_eq!(f.c2.dims(), [1, 64, 16, 12]);
        assert_eq!(f.c5.dims(), [1, 512, 2, 2]);
        let os8 = ResNetConfig::new(ResNetDepth::R18)
            .with_replace_stride_with_dilation([false, true, true]);
        assert_eq!(os8.init(&d).forward(x.clone()).c5.dims(), [1, 512, 8, 6]);
        let os16 = ResNetConfig::new(ResNetDepth::R50)
            .with_replace_stride_with_dilation([false, false, true]);
        assert_eq!(os16.output_stride(), 16);
        assert_eq!(os16.stage_channels(), [256, 512, 1024, 2048]);
        assert_eq!(os16.init(&d).forward(x).c5.dims(), [1, 2048, 4, 3]);
    }

    #[test]
    fn dilation_schedule_follows_torchvision() {
        use super::resnet::stage_schedule;
        // (stride, first-block dilation, dilation) per stage.
        assert_eq!(
            stage_schedule([false; 3]),
            [(1, 1, 1), (2, 1, 1), (2, 1, 1), (2, 1, 1)]
        );
        assert_eq!(
            stage_schedule([false, true, true]),
            [(1, 1, 1), (2, 1, 1), (1, 1, 2), (1, 2, 4)]
        );
    }

    #[test]
    fn other_backbones_feature_shapes() {
        let d = test_device();
        let x = Tensor::<4>::zeros([1, 3, 64, 64], &d);
        let v = VggConfig::new()
            .with_depth(VggDepth::Vgg11)
            .init(&d)
            .forward(x.clone());
        assert_eq!(v.conv1.dims(), [1, 64, 64, 64]);
        assert_eq!(v.conv5.dims(), [1, 512, 4, 4]);
        let e = EfficientNetConfig::new(EfficientNetVariant::B0)
            .init(&d)
            .forward(x.clone());
        assert_eq!(e.c1.dims(), [1, 16, 32, 32]);
        assert_eq!(e.c2.dims(), [1, 24, 16, 16]);
        assert_eq!(e.c4.dims(), [1, 112, 4, 4]);
        assert_eq!(e.c5.dims(), [1, 320, 2, 2]);
        let r = ResNetV2Config::new()
            .with_layers([1, 1, 1, 1])
            .init(&d)
            .forward(x);
        assert_eq!(r.c2.dims(), [1, 256, 16, 16]);
        assert_eq!(r.c5.dims(), [1, 2048, 2, 2]);
    }

    #[test]
    fn ssd_base_gives_38_and_19_for_300() {
        let d = test_device();
        let f = SsdVggBaseConfig::new()
            .init(&d)
            .forward(Tensor::zeros([1, 3, 300, 300], &d));
        assert_eq!(f.conv4_3.dims(), [1, 512, 38, 38]);
        assert_eq!(f.fc7.dims(), [1, 1024, 19, 19]);
    }

    #[test]
    fn headless_backbones_have_no_classifier() {
        let d = test_device();
        let x = Tensor::<4>::zeros([1, 3, 32, 32], &d);
        assert!(
            ResNetConfig::new(ResNetDepth::R18)
                .init(&d)
                .classify(x.clone())
                .is_none()
        );
        assert!(VggConfig::new().init(&d).classify(x.clone()).is_none());
        assert!(
            EfficientNetConfig::new(EfficientNetVariant::B0)
                .init(&d)
                .classify(x.clone())
                .is_none()
        );
        let logits = ResNetConfig::new(ResNetDepth::R18)
            .with_num_classes(Some(10))
            .init(&d)
            .classify(x);
        assert_eq!(logits.unwrap().dims(), [1, 10]);
    }

    // ---------------------------------------------------------------------
    // Exact values on constant weights
    // ---------------------------------------------------------------------

    #[test]
    fn a_residual_block_with_zero_last_conv_passes_its_input() {
        // Zero conv2 → bn2 (inference, β = 0) outputs 0 → relu(0 + x) = relu(x).
        let d = test_device();
        let net = ResNetConfig::new(ResNetDepth::R18).init(&d);
        let mut block = net.layer1.into_iter().next().unwrap();
        fill_conv(&mut block.conv2, 0.0, 0.0);
        let x = Tensor::<1>::from_floats([1.5, -2.0, 0.25, -0.5], &d)
            .reshape([1, 1, 2, 2])
            .repeat_dim(1, 64);
        let y = block.forward(x.clone());
        assert_eq!(y.into_data(), burn::tensor::activation::relu(x).into_data());
        // Pre-activation: zero conv3 → the output is the input itself, negative
        // values included (no ReLU after the addition).
        let v2 = ResNetV2Config::new().with_layers([2, 1, 1, 1]).init(&d);
        let mut block = v2.stages.into_iter().next().unwrap().blocks.remove(1);
        fill_conv(&mut block.conv3, 0.0, 0.0);
        let x = Tensor::<1>::from_floats([1.5, -2.0, 0.25, -0.5], &d)
            .reshape([1, 1, 2, 2])
            .repeat_dim(1, 256);
        assert_eq!(block.forward(x.clone()).into_data(), x.into_data());
    }

    #[test]
    fn vgg_averaging_kernels_keep_a_constant_image_in_the_interior() {
        // Every kernel 1/(9·C_in), bias 0: a 3×3 window of a constant image
        // sums to the constant. conv1 has two convolutions, so pixels at
        // least 2 from the border stay exactly 1.
        let d = test_device();
        let mut vgg = VggConfig::new().init(&d);
        for conv in vgg.features.iter_mut() {
            let cin = conv.weight.val().dims()[1];
            fill_conv(conv, 1.0 / (9.0 * cin as f32), 0.0);
        }
        let f = vgg.forward(Tensor::ones([1, 3, 16, 16], &d));
        let centre: Vec<f32> = f
            .conv1
            .clone()
            .narrow(2, 2, 12)
            .narrow(3, 2, 12)
            .into_data()
            .try_into_vec()
            .unwrap();
        assert!(
            centre.iter().all(|v| (v - 1.0).abs() < 1e-5),
            "{:?}",
            &centre[..4]
        );
        // A border pixel sees zero padding: corner of conv1_1 = 4/9, then
        // conv1_2's corner averages 4/9, 6/9, 6/9, 1 over its 4 in-image taps:
        // (4 + 6 + 6 + 9)/81 = 25/81.
        let corner: f32 = f
            .conv1
            .narrow(2, 0, 1)
            .narrow(3, 0, 1)
            .narrow(1, 0, 1)
            .into_scalar();
        assert!((corner - 25.0 / 81.0).abs() < 1e-6, "{corner}");
    }

    // ---------------------------------------------------------------------
    // Config validation
    // ---------------------------------------------------------------------

    #[test]
    #[should_panic(expected = "ResNet: num_classes must be positive")]
    fn resnet_zero_classes_panics() {
        ResNetConfig::new(ResNetDepth::R18)
            .with_num_classes(Some(0))
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "ResNetV2: every stage needs at least one block")]
    fn resnet_v2_empty_stage_panics() {
        ResNetV2Config::new()
            .with_layers([3, 0, 6, 3])
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "EfficientNet: stochastic_depth must be in [0, 1)")]
    fn efficientnet_bad_drop_panics() {
        EfficientNetConfig::new(EfficientNetVariant::B0)
            .with_stochastic_depth(1.0)
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "Vgg: in_channels must be positive")]
    fn vgg_zero_channels_panics() {
        VggConfig::new().with_in_channels(0).init(&test_device());
    }
}
