use super::*;
use burn::module::Param;
use burn::tensor::TensorData;
use posekit_nn::testing::{fill_conv, test_device};

#[test]
fn shapes_and_parameter_count() {
    let device = test_device();
    let net = RgbdClassifierConfig::new(5).init(&device);
    let out = net.forward(
        Tensor::zeros([2, 3, 64, 48], &device),
        Tensor::zeros([2, 1, 64, 48], &device),
    );
    assert_eq!(out.logits.dims(), [2, 5]);
    assert_eq!(out.fused.dims(), [2, 256]);
    // Convolutions (no bias with batch norm) + BN γ/β + the classifier:
    // colour 3·32·9 + 32·64·9 + 64·128·9 + 128·256·9 = 387_936,
    // depth 1·32·9 + … = 387_360, BN γ/β 2·(32+64+128+256)·2 = 1_920,
    // fc 256·5 + 5 = 1_285.
    assert_eq!(
        posekit_nn::weights::parameter_count(&net),
        387_936 + 387_360 + 1_920 + 1_285
    );
}

#[test]
fn two_convolutions_per_stage() {
    let device = test_device();
    let net = RgbdClassifierConfig::new(3)
        .with_widths([4, 8, 8, 16])
        .with_convs_per_stage(2)
        .init(&device);
    assert_eq!(net.color.len(), 8);
    assert_eq!(net.depth.len(), 8);
    let out = net.forward(
        Tensor::zeros([1, 3, 32, 32], &device),
        Tensor::zeros([1, 1, 32, 32], &device),
    );
    assert_eq!(out.logits.dims(), [1, 3]);
    assert_eq!(out.fused.dims(), [1, 16]);
    // Per branch, stage by stage (c_in·w·9 + w·w·9, BN 2·2w):
    // colour 3·4·9 + 4·4·9 + 4·8·9 + 8·8·9 + 8·8·9 + 8·8·9 + 8·16·9 + 16·16·9,
    // depth the same with a 1-channel first convolution.
    let convs = |c0: usize| 9 * (c0 * 4 + 4 * 4 + 4 * 8 + 8 * 8 + 8 * 8 + 8 * 8 + 8 * 16 + 16 * 16);
    let bn = 2 * 2 * (4 + 4 + 8 + 8 + 8 + 8 + 16 + 16);
    assert_eq!(
        posekit_nn::weights::parameter_count(&net),
        convs(3) + convs(1) + bn + 16 * 3 + 3
    );
    // The default keeps posekit's one convolution per stage.
    assert_eq!(RgbdClassifierConfig::new(3).convs_per_stage, 1);
}

#[test]
fn fusion_is_the_elementwise_product_of_the_branches() {
    // Without batch norm, constant weights make every stage's output a
    // known constant: a 3×3 "same" convolution of a constant image is
    // 9·c_in·w·x + b in the interior (the border sees zero padding, but
    // after global averaging only the mean matters, so compare with the
    // branches run on their own).
    let device = test_device();
    let mut net = RgbdClassifierConfig::new(2)
        .with_widths([2, 2, 2, 2])
        .with_batch_norm(false)
        .init(&device);
    for conv in net.color.iter_mut().chain(net.depth.iter_mut()) {
        fill_conv(&mut conv.conv, 0.1, 0.05);
    }
    net.fc.weight = Param::from_tensor(Tensor::from_data(
        TensorData::new(vec![1.0f32, 0.0, 0.0, 2.0], [2, 2]),
        &device,
    ));
    net.fc.bias = Some(Param::from_tensor(Tensor::zeros([2], &device)));
    let color = Tensor::<4>::ones([1, 3, 16, 16], &device);
    let depth = Tensor::<4>::ones([1, 1, 16, 16], &device).mul_scalar(0.5);
    let c = net.branch(&net.color, color.clone());
    let d = net.branch(&net.depth, depth.clone());
    let out = net.forward(color, depth);
    let expected: Vec<f32> = (c * d).into_data().try_into_vec().unwrap();
    let fused: Vec<f32> = out.fused.into_data().try_into_vec().unwrap();
    assert_eq!(fused, expected);
    // Both channels are equal (identical filters), and the logits are
    // [1·f, 2·f].
    let logits: Vec<f32> = out.logits.into_data().try_into_vec().unwrap();
    assert!(fused[0] > 0.0);
    assert!((logits[0] - fused[0]).abs() < 1e-6);
    assert!((logits[1] - 2.0 * fused[1]).abs() < 1e-6);
    // Interior check of the first stage: 16×16 input of ones, 3 input
    // channels → 9·3·0.1 + 0.05 = 2.75 before ReLU.
    let first = net.color[0].forward(Tensor::ones([1, 3, 16, 16], &device));
    let v: Vec<f32> = first.into_data().try_into_vec().unwrap();
    assert!((v[16 * 5 + 5] - 2.75).abs() < 1e-5);
}

#[test]
fn predict_is_the_argmax() {
    let device = test_device();
    let net = RgbdClassifierConfig::new(4).init(&device);
    let color = Tensor::<4>::ones([3, 3, 16, 16], &device);
    let depth = Tensor::<4>::ones([3, 1, 16, 16], &device);
    let logits: Vec<f32> = net
        .forward(color.clone(), depth.clone())
        .logits
        .into_data()
        .try_into_vec()
        .unwrap();
    let predicted: Vec<i64> = net
        .predict(color, depth)
        .into_data()
        .convert::<i64>()
        .try_into_vec()
        .unwrap();
    for (row, &p) in logits.chunks(4).zip(&predicted) {
        let best = row
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .unwrap()
            .0;
        assert_eq!(p as usize, best);
    }
}

#[test]
#[should_panic(expected = "RgbdClassifier: input_size must be at least 16 (four 2× poolings)")]
fn rejects_tiny_inputs() {
    RgbdClassifierConfig::new(3)
        .with_input_size(8)
        .init(&test_device());
}
