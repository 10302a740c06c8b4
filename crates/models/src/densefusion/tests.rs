//! DenseFusion's parts (its colour stream, estimator and refiner, which
//! the three-stream pose network shares) and the pair as one module.

use burn::module::Param;
use burn::nn::Linear;
use burn::tensor::Tolerance;
use posekit_nn::testing::test_device;
use posekit_nn::weights::parameter_count;

use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_nn::blocks::DenseFusionFeatConfig;
use posekit_nn::conv::Conv1d;

use super::*;

fn floats<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec().unwrap()
}

fn ints(t: Tensor<1, Int>) -> Vec<i64> {
    t.into_data().convert::<i64>().try_into_vec().unwrap()
}

fn zero_conv1d(conv: &mut Conv1d, bias: &[f32]) {
    let d = conv.weight.val().device();
    conv.weight = Param::from_tensor(Tensor::zeros(conv.weight.val().dims(), &d));
    conv.bias = Some(Param::from_tensor(Tensor::from_data(
        TensorData::new(bias.to_vec(), [bias.len()]),
        &d,
    )));
}

fn zero_linear(l: &mut Linear, bias: &[f32]) {
    let d = l.weight.val().device();
    l.weight = Param::from_tensor(Tensor::zeros(l.weight.val().dims(), &d));
    l.bias = Some(Param::from_tensor(Tensor::from_data(
        TensorData::new(bias.to_vec(), [bias.len()]),
        &d,
    )));
}

/// A random-ish input batch: `b` crops of `h × w`, `n` points each.
fn inputs(
    b: usize,
    h: usize,
    w: usize,
    n: usize,
    d: &Device,
) -> (Tensor<4>, Tensor<3>, Tensor<2, Int>) {
    let image = Tensor::<1>::from_floats(
        (0..b * 3 * h * w)
            .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
            .collect::<Vec<_>>()
            .as_slice(),
        d,
    )
    .reshape([b, 3, h, w]);
    let points = Tensor::<1>::from_floats(
        (0..b * n * 3)
            .map(|i| (i % 7) as f32 * 0.01 + if i % 3 == 2 { 0.5 } else { 0.0 })
            .collect::<Vec<_>>()
            .as_slice(),
        d,
    )
    .reshape([b, n, 3]);
    let choose: Vec<i64> = (0..b * n).map(|i| ((i * 13) % (h * w)) as i64).collect();
    let choose = Tensor::<2, Int>::from_data(TensorData::new(choose, [b, n]), d);
    (image, points, choose)
}

#[test]
fn both_variants_give_named_outputs_for_any_size_and_point_count() {
    let d = test_device();
    for variant in [
        ColorStreamVariant::RrbFusion,
        ColorStreamVariant::PlainDenseFusion,
    ] {
        let cfg = DenseFusionPoseNetConfig::new(3)
            .with_color(ColorStreamConfig::new().with_variant(variant));
        let net = cfg.init(&d);
        // The RRB variant has four RRBs, the plain one none; both decoders
        // take 1024 channels (4 × 256 or the PPM's 1024).
        let rrbs = if variant == ColorStreamVariant::RrbFusion {
            4
        } else {
            0
        };
        assert_eq!(net.cnn.rrbs.len(), rrbs);
        assert_eq!(net.cnn.up_1.conv.weight.val().dims(), [256, 1024, 3, 3]);
        // 36 × 28 is not a multiple of 8: the embedding still has the
        // crop's size, and any N works.
        for n in [1, 9] {
            let (image, points, choose) = inputs(2, 36, 28, n, &d);
            let emb = net.cnn.forward(image.clone());
            assert_eq!(emb.dims(), [2, 32, 36, 28]);
            // Log-softmax over the channels: exp sums to 1 per pixel.
            let sums = floats(emb.exp().sum_dim(1));
            assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-4), "{sums:?}");
            let out = net.forward(image, points, choose, object_indices(&[2, 0], &d));
            assert_eq!(out.rotation_quat.dims(), [2, n, 4]);
            assert_eq!(out.translation_offset.dims(), [2, n, 3]);
            assert_eq!(out.confidence.dims(), [2, n]);
            assert_eq!(out.color_embedding.dims(), [2, 32, n]);
            assert!(floats(out.confidence).iter().all(|c| *c > 0.0 && *c < 1.0));
        }
    }
}

#[test]
fn head_parameters_match_densefusions_widths() {
    // Each head: 1408·640 + 640 + 640·256 + 256 + 256·128 + 128 = 1_098_752;
    // three heads 3_296_256; outputs (128 + 1)·(4 + 3 + 1)·K = 3_096 for K = 3.
    let d = test_device();
    let net = DenseFusionPoseNetConfig::new(3).init(&d);
    let heads = parameter_count(&net) - parameter_count(&net.cnn) - parameter_count(&net.feat);
    assert_eq!(heads, 3 * 1_098_752 + 3_096);
    // Refiner: feat 3·64+64 (256) + 64·128+128 (8_320) + 32·64+64 (2_112)
    // + 64·128+128 (8_320) + 384·512+512 (197_120) + 512·1024+1024
    // (525_312) = 741_440; heads 2·(1024·512+512 + 512·128+128) +
    // (128+1)·(4+3)·K.
    let refiner = PoseRefineNetConfig::new(3).init(&d);
    assert_eq!(parameter_count(&refiner.feat), 741_440);
    assert_eq!(
        parameter_count(&refiner),
        741_440 + 2 * (524_800 + 65_664) + 129 * 7 * 3
    );
}

#[test]
fn each_sample_gets_its_own_class_slice() {
    // Zero output weights: every point predicts its class's bias.
    // Classes 0, 1, 2: quaternion biases (1,2,3,4), (5,6,7,8), (9,10,11,12);
    // translation (0.1c, 0.2c, 0.3c); confidence logits (−1, 0, 1).
    let d = test_device();
    let mut net = DenseFusionPoseNetConfig::new(3).init(&d);
    let q: Vec<f32> = (1..=12).map(|v| v as f32).collect();
    let t: Vec<f32> = (0..3)
        .flat_map(|c| [0.1 * c as f32, 0.2 * c as f32, 0.3 * c as f32])
        .collect();
    zero_conv1d(&mut net.conv4_r, &q);
    zero_conv1d(&mut net.conv4_t, &t);
    zero_conv1d(&mut net.conv4_c, &[-1.0, 0.0, 1.0]);
    let (image, points, choose) = inputs(2, 16, 16, 5, &d);
    let out = net.forward(image, points, choose, object_indices(&[2, 0], &d));
    let r = floats(out.rotation_quat);
    assert_eq!(&r[..4], &[9.0, 10.0, 11.0, 12.0]); // sample 0, class 2
    assert_eq!(&r[5 * 4..5 * 4 + 4], &[1.0, 2.0, 3.0, 4.0]); // sample 1, class 0
    let t = floats(out.translation_offset);
    assert!((t[0] - 0.2).abs() < 1e-6 && (t[2] - 0.6).abs() < 1e-6);
    assert_eq!(&t[5 * 3..5 * 3 + 3], &[0.0, 0.0, 0.0]);
    let c = floats(out.confidence);
    let sig = |x: f32| 1.0 / (1.0 + (-x).exp());
    assert!(c[..5].iter().all(|v| (v - sig(1.0)).abs() < 1e-6));
    assert!(c[5..].iter().all(|v| (v - sig(-1.0)).abs() < 1e-6));
}

#[test]
fn the_chosen_pixels_embeddings_are_gathered() {
    let d = test_device();
    let net = DenseFusionPoseNetConfig::new(2).init(&d);
    let (image, points, choose) = inputs(2, 16, 12, 6, &d);
    let full = floats(net.cnn.forward(image.clone())); // [2, 32, 16·12]
    let picked: Vec<i64> = choose
        .clone()
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .unwrap();
    let out = net.forward(image, points, choose, object_indices(&[1, 1], &d));
    let emb = floats(out.color_embedding); // [2, 32, 6]
    let hw = 16 * 12;
    for b in 0..2 {
        for c in 0..32 {
            for n in 0..6 {
                let pixel = picked[b * 6 + n] as usize;
                let want = full[(b * 32 + c) * hw + pixel];
                let got = emb[(b * 32 + c) * 6 + n];
                assert!((want - got).abs() < 1e-5, "b{b} c{c} n{n}: {got} vs {want}");
            }
        }
    }
}

#[test]
fn the_best_hypothesis_is_the_most_confident_point() {
    // Sample 0: confidences (0.1, 0.9, 0.3) → point 1, quaternion (0, 0, 0, 2)
    // → unit (0, 0, 0, 1) = 180° about z; translation = point 1 (0, 1, 2) +
    // offset (0.5, 0.5, 0.5) = (0.5, 1.5, 2.5).
    let d = test_device();
    let t3 = |v: Vec<f32>, s: [usize; 3]| Tensor::<3>::from_data(TensorData::new(v, s), &d);
    let out = PoseNetOutput {
        rotation_quat: t3(
            vec![1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 2.0, 1.0, 0.0, 0.0, 0.0],
            [1, 3, 4],
        ),
        translation_offset: t3(vec![0.0, 0.0, 0.0, 0.5, 0.5, 0.5, 0.0, 0.0, 0.0], [1, 3, 3]),
        confidence: Tensor::from_data(TensorData::new(vec![0.1f32, 0.9, 0.3], [1, 3]), &d),
        color_embedding: Tensor::zeros([1, 32, 3], &d),
    };
    let points = t3(vec![9.0, 9.0, 9.0, 0.0, 1.0, 2.0, 9.0, 9.0, 9.0], [1, 3, 3]);
    let best = best_hypotheses(&out, points);
    assert_eq!(ints(best.index), vec![1]);
    assert_eq!(floats(best.quaternion), vec![0.0, 0.0, 0.0, 1.0]);
    assert_eq!(floats(best.translation), vec![0.5, 1.5, 2.5]);
    assert!((floats(best.confidence)[0] - 0.9).abs() < 1e-6);
    best.rotation.into_data().assert_approx_eq::<f32>(
        &TensorData::new(
            vec![-1.0f32, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0],
            [1, 3, 3],
        ),
        Tolerance::rel_abs(1e-6, 1e-6),
    );
}

#[test]
fn refinement_composes_each_correction_onto_the_estimate() {
    // Zero output weights: the correction is the class's bias. Identity
    // rotation for every class; translation (0.1, 0, 0) for class 1, zero
    // for class 0. Start: 90° about z, t0 = (0, 0, 1). Two iterations of
    // T ← T·T_Δ: t = t0 + 2·R0·(0.1, 0, 0) = (0, 0.2, 1) for class 1; class 0
    // stays at the start.
    let d = test_device();
    let mut refiner = PoseRefineNetConfig::new(2).init(&d);
    zero_linear(
        &mut refiner.conv3_r,
        &[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
    );
    zero_linear(&mut refiner.conv3_t, &[0.0, 0.0, 0.0, 0.1, 0.0, 0.0]);
    let r0 = Tensor::<1>::from_floats([0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0], &d)
        .reshape([1, 3, 3])
        .repeat_dim(0, 2);
    let t0 = Tensor::<1>::from_floats([0.0, 0.0, 1.0], &d)
        .reshape([1, 3])
        .repeat_dim(0, 2);
    let (_, points, _) = inputs(2, 8, 8, 4, &d);
    let pose = refiner.refine(
        points,
        Tensor::zeros([2, 32, 4], &d),
        object_indices(&[1, 0], &d),
        PoseBatch {
            rotation: r0.clone(),
            translation: t0,
        },
        2,
    );
    pose.translation.into_data().assert_approx_eq::<f32>(
        &TensorData::new(vec![0.0f32, 0.2, 1.0, 0.0, 0.0, 1.0], [2, 3]),
        Tolerance::rel_abs(1e-6, 1e-6),
    );
    pose.rotation
        .into_data()
        .assert_approx_eq::<f32>(&r0.into_data(), Tolerance::rel_abs(1e-6, 1e-6));
}

#[test]
fn refinement_sends_no_gradient_into_the_embeddings() {
    let d = test_device().autodiff();
    let refiner = PoseRefineNetConfig::new(1).init(&d);
    let emb = Tensor::<3>::ones([1, 32, 5], &d).require_grad();
    let points = Tensor::<3>::ones([1, 5, 3], &d).require_grad();
    let start = PoseBatch {
        rotation: Tensor::<2>::eye(3, &d).reshape([1, 3, 3]),
        translation: Tensor::zeros([1, 3], &d),
    };
    let pose = refiner.refine(
        points.clone(),
        emb.clone(),
        object_indices(&[0], &d),
        start,
        2,
    );
    let grads = (pose.translation.sum() + pose.rotation.sum()).backward();
    assert!(emb.grad(&grads).is_none());
    // The refiner itself and the cloud do get gradients.
    assert!(points.grad(&grads).is_some());
    assert!(refiner.conv3_t.weight.grad(&grads).is_some());
}

#[test]
#[should_panic(expected = "DenseFusionPoseNet: fusion.emb_channels must equal color.embedding_dim")]
fn mismatched_embedding_widths_panic() {
    DenseFusionPoseNetConfig::new(2)
        .with_color(ColorStreamConfig::new().with_embedding_dim(16))
        .init(&test_device());
}

#[test]
fn centred_points_make_the_hypotheses_follow_a_shift_of_the_cloud() {
    // With the cloud centred on its mean, moving every point by v changes
    // nothing the network computes: the offsets, rotations and confidences
    // are the same, so each translation hypothesis (point + offset) moves
    // by v. With DenseFusion's raw points the offsets change.
    let d = test_device();
    let tiny = |scale: Option<f64>| {
        DenseFusionPoseNetConfig::new(2)
            .with_color(
                ColorStreamConfig::new()
                    .with_psp_channels(32)
                    .with_rrb_channels(8)
                    .with_decoder_widths([16, 8, 8])
                    .with_embedding_dim(4),
            )
            .with_fusion(
                DenseFusionFeatConfig::new()
                    .with_emb_channels(4)
                    .with_width1(8)
                    .with_width2(8)
                    .with_global_hidden(8)
                    .with_global_width(8),
            )
            .with_head_widths([8, 8, 8])
            .with_centred_point_scale_m(scale)
            .init(&d)
    };
    let (image, points, choose) = inputs(2, 16, 16, 5, &d);
    let shift = Tensor::<1>::from_floats([0.2, -0.1, 0.4], &d).reshape([1, 1, 3]);
    let obj = object_indices(&[1, 0], &d);
    // The largest change of the offsets when the cloud moves, over `nets`
    // randomly initialised networks.
    let moved = |scale: Option<f64>, nets: usize| {
        let mut largest = 0f32;
        for _ in 0..nets {
            let net = tiny(scale);
            let a = net.forward(image.clone(), points.clone(), choose.clone(), obj.clone());
            let b = net.forward(
                image.clone(),
                points.clone() + shift.clone(),
                choose.clone(),
                obj.clone(),
            );
            let diff = floats((a.translation_offset - b.translation_offset).abs().max());
            if scale.is_some() {
                a.rotation_quat.into_data().assert_approx_eq::<f32>(
                    &b.rotation_quat.into_data(),
                    Tolerance::rel_abs(1e-5, 1e-6),
                );
                a.confidence.into_data().assert_approx_eq::<f32>(
                    &b.confidence.into_data(),
                    Tolerance::rel_abs(1e-5, 1e-6),
                );
            }
            largest = largest.max(diff[0]);
        }
        largest
    };
    let diff = moved(Some(0.05), 1);
    assert!(diff < 1e-5, "offsets moved by {diff:?}");
    // A tiny random network can leave every point feature in a dead ReLU
    // (a few per cent of initialisations), and then raw points change
    // nothing either: one of five networks shows the change.
    let diff = moved(None, 5);
    assert!(
        diff > 1e-4,
        "raw points: the offsets should change, {diff:?}"
    );
}

#[test]
#[should_panic(expected = "centred_point_scale_m")]
fn a_zero_point_scale_is_refused() {
    let _ = DenseFusionPoseNetConfig::new(1)
        .with_centred_point_scale_m(Some(0.0))
        .init(&test_device());
}

#[test]
fn a_refiner_point_scale_is_a_change_of_unit() {
    // With point_scale_m = s the refiner sees the cloud in units of s and
    // answers its translation in them: the same weights on p / s in metres
    // give the same rotation and a translation s times smaller.
    let d = test_device();
    let metres = PoseRefineNetConfig::new(2).init(&d);
    let mut scaled = metres.clone();
    scaled.point_scale_m = Some(0.05);
    let (_, points, _) = inputs(2, 8, 8, 6, &d);
    let emb = Tensor::<1>::from_floats(
        (0..2 * 32 * 6)
            .map(|i| (i % 5) as f32 * 0.1)
            .collect::<Vec<_>>()
            .as_slice(),
        &d,
    )
    .reshape([2, 32, 6]);
    let obj = object_indices(&[0, 1], &d);
    let a = scaled.forward(points.clone(), emb.clone(), obj.clone());
    let b = metres.forward(points.div_scalar(0.05), emb, obj);
    a.rotation_quat
        .into_data()
        .assert_approx_eq::<f32>(&b.rotation_quat.into_data(), Tolerance::rel_abs(1e-5, 1e-6));
    a.translation.into_data().assert_approx_eq::<f32>(
        &b.translation.mul_scalar(0.05).into_data(),
        Tolerance::rel_abs(1e-5, 1e-7),
    );
    let bad = std::panic::catch_unwind(|| {
        PoseRefineNetConfig::new(1)
            .with_point_scale_m(Some(-1.0))
            .init(&test_device())
    });
    assert!(bad.is_err());
}
