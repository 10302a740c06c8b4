use super::*;
use burn::tensor::{Int, TensorData};
use posekit_nn::testing::test_device;

fn tiny(num_objects: usize) -> CbamPoseNetConfig {
    let stream = ColorStreamConfig::new()
        .with_variant(ColorStreamVariant::PlainDenseFusion)
        .with_psp_channels(32)
        .with_decoder_widths([16, 8, 8])
        .with_embedding_dim(8)
        .with_dilation([false, false, true]);
    CbamPoseNetConfig::new(num_objects)
        .with_color(stream.clone())
        .with_mask(stream)
        .with_fusion(
            DenseFusionFeatConfig::new()
                .with_emb_channels(8)
                .with_width1(8)
                .with_width2(16)
                .with_global_hidden(16)
                .with_global_width(32),
        )
        .with_head_widths([16, 8, 8])
        .with_cbam_reduction(4)
}

fn input(b: usize, n: usize, d: &Device) -> DensePoseInput {
    let s = 32;
    let choose: Vec<i64> = (0..b * n).map(|k| ((k * 37) % (s * s)) as i64).collect();
    DensePoseInput {
        image: Tensor::random([b, 3, s, s], burn::tensor::Distribution::Default, d),
        mask: Some(Tensor::ones([b, 1, s, s], d)),
        points: Tensor::random([b, n, 3], burn::tensor::Distribution::Default, d),
        choose: Tensor::<2, Int>::from_data(TensorData::new(choose, [b, n]), d),
        obj: Tensor::<1, Int>::from_data(TensorData::new(vec![1i64; b], [b]), d),
    }
}

#[test]
fn outputs_per_point_for_every_attention_placement() {
    let d = test_device();
    for at in [
        PointAttentionAt::Geometry,
        PointAttentionAt::Fused,
        PointAttentionAt::None,
    ] {
        for cbam in [true, false] {
            let net = tiny(3).with_point_attention(at).with_cbam(cbam).init(&d);
            let out = net.forward(input(2, 11, &d));
            assert_eq!(out.rotation_quat.dims(), [2, 11, 4]);
            assert_eq!(out.translation_offset.dims(), [2, 11, 3]);
            assert_eq!(out.confidence.dims(), [2, 11]);
            assert_eq!(out.color_embedding.dims(), [2, 8, 11]);
            let c = out.confidence.into_data().try_to_vec::<f32>().unwrap();
            assert!(c.iter().all(|&v| v > 0.0 && v < 1.0));
            assert_eq!(
                net.cbam_points.is_some(),
                cbam && at != PointAttentionAt::None
            );
            assert_eq!(net.cbam_rgb.is_some(), cbam);
        }
    }
}

#[test]
fn repeating_every_point_repeats_every_hypothesis() {
    // The paper's small objects get twice the points by repetition; a
    // sample whose N points are each repeated twice must give each
    // hypothesis twice: the global mean, CBAM's mean and max over the
    // points and the per-point heads see the same values.
    let d = test_device();
    let net = tiny(2).init(&d);
    let net = burn::module::Module::valid(&net);
    let one = input(1, 7, &d);
    let twice = DensePoseInput {
        points: Tensor::cat(vec![one.points.clone(), one.points.clone()], 1),
        choose: Tensor::cat(vec![one.choose.clone(), one.choose.clone()], 1),
        ..one.clone()
    };
    let a = net.forward(one);
    let b = net.forward(twice);
    let tol = burn::tensor::Tolerance::rel_abs(1e-5, 1e-6);
    for half in [0..7, 7..14] {
        b.rotation_quat
            .clone()
            .slice([0..1, half.clone(), 0..4])
            .into_data()
            .assert_approx_eq::<f32>(&a.rotation_quat.clone().into_data(), tol);
        b.confidence
            .clone()
            .slice([0..1, half])
            .into_data()
            .assert_approx_eq::<f32>(&a.confidence.clone().into_data(), tol);
    }
}

#[test]
fn the_mask_changes_the_hypotheses() {
    let d = test_device();
    let full = input(1, 5, &d);
    let empty = DensePoseInput {
        mask: Some(Tensor::zeros([1, 1, 32, 32], &d)),
        ..full.clone()
    };
    let quats = |net: &CbamPoseNet, x: DensePoseInput| -> Vec<f32> {
        net.forward(x)
            .rotation_quat
            .into_data()
            .try_to_vec::<f32>()
            .unwrap()
    };
    // A freshly initialised tiny mask stream is dead after its ReLUs for
    // every input in about 1.5 % of inits (300 tried), so the change is
    // asked of one of three nets; a stream that is not wired to the
    // heads changes nothing in any of them.
    let diff = (0..3)
        .map(|_| {
            let net = burn::module::Module::valid(&tiny(2).init(&d));
            let (a, b) = (quats(&net, full.clone()), quats(&net, empty.clone()));
            a.iter().zip(&b).map(|(x, y)| (x - y).abs()).sum::<f32>()
        })
        .fold(0.0f32, f32::max);
    assert!(diff > 1e-6, "the mask stream must reach the heads ({diff})");
}

#[test]
#[should_panic(expected = "CbamPoseNet: the batch needs the mask crops")]
fn a_batch_without_masks_panics() {
    let d = test_device();
    let net = tiny(2).init(&d);
    net.forward(DensePoseInput {
        mask: None,
        ..input(1, 4, &d)
    });
}
