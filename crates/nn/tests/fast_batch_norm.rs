//! posekit's flex batch norm (`posekit_nn::ops::batch_norm`) against
//! burn-nn's `BatchNorm::forward`: in training the output, the gradients of
//! the input, γ and β, and the running statistics after the update; in
//! inference the output; ranks 2 to 4; and the fallbacks (a frozen layer on
//! an autodiff device, ndarray). `batch_norm_relu` against burn's ReLU after
//! burn's batch norm, the same way.

use burn::module::{Module, Param};
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use posekit_nn::ops::{batch_norm, batch_norm_relu, uses_posekit_kernels};

#[path = "common/rel_diff.rs"]
mod rel_diff;
use rel_diff::rel_diff;

/// A layer with non-trivial γ, β and running statistics.
fn layer(channels: usize, device: &Device) -> BatchNorm {
    let mut bn = BatchNormConfig::new(channels)
        .with_momentum(0.3)
        .init(device);
    let ramp = |a: f32, b: f32| {
        Tensor::<1>::from_data(
            TensorData::new(
                (0..channels)
                    .map(|i| a + b * i as f32)
                    .collect::<Vec<f32>>(),
                [channels],
            ),
            device,
        )
    };
    bn.gamma = Param::from_tensor(ramp(0.5, 0.25));
    bn.beta = Param::from_tensor(ramp(-1.0, 0.5));
    bn.running_mean = burn::module::RunningState::new(ramp(0.2, 0.1));
    bn.running_var = burn::module::RunningState::new(ramp(1.5, 0.3));
    bn
}

/// Runs one training step both ways on autodiff flex, with the fused ReLU
/// or without; returns the relative differences of the output, dx, dγ, dβ,
/// running mean and running var.
fn compare_training<const D: usize>(dims: [usize; D], with_relu: bool) -> [f32; 6] {
    let device = Device::flex().autodiff();
    assert!(uses_posekit_kernels(&device));
    device.seed(7);
    // An offset and a spread, so the statistics are not those of N(0, 1).
    let x = Tensor::<D>::random(dims, Distribution::Normal(2.0, 3.0), &device).into_data();
    let w = Tensor::<D>::random(dims, Distribution::Normal(0.0, 1.0), &device).into_data();
    let run = |fast: bool| {
        let bn = layer(dims[1], &device);
        let x = Tensor::<D>::from_data(x.clone(), &device).require_grad();
        let w = Tensor::<D>::from_data(w.clone(), &device);
        let y = match (fast, with_relu) {
            (true, false) => batch_norm(&bn, x.clone()),
            (true, true) => batch_norm_relu(&bn, x.clone()),
            (false, false) => bn.forward(x.clone()),
            (false, true) => relu(bn.forward(x.clone())),
        };
        // A loss whose gradient is not uniform over the pixels.
        let grads = (y.clone() * w).sum().backward();
        [
            y.into_data(),
            x.grad(&grads).unwrap().into_data(),
            bn.gamma.grad(&grads).unwrap().into_data(),
            bn.beta.grad(&grads).unwrap().into_data(),
            bn.running_mean.value().into_data(),
            bn.running_var.value().into_data(),
        ]
    };
    let (ours, burns) = (run(true), run(false));
    let mut out = [0.0; 6];
    for (o, (a, b)) in out.iter_mut().zip(ours.into_iter().zip(burns)) {
        *o = rel_diff(a, b);
    }
    out
}

#[test]
fn training_matches_burn_for_ranks_2_to_4() {
    for with_relu in [false, true] {
        let cases = [
            compare_training([6, 5], with_relu).to_vec(),
            compare_training([3, 4, 13], with_relu).to_vec(),
            compare_training([2, 3, 7, 9], with_relu).to_vec(),
            // More than one summation block per plane.
            compare_training([2, 2, 70, 61], with_relu).to_vec(),
        ];
        for diffs in cases {
            assert!(
                diffs.iter().all(|&d| d < 1e-4),
                "ReLU {with_relu}: {diffs:?}"
            );
        }
    }
}

#[test]
fn the_fused_relu_zeroes_the_negative_half_and_its_gradient() {
    // β of -10 clamps channel 0 everywhere, of 10 channel 3 nowhere; the
    // two in between are clamped in part.
    let device = Device::flex().autodiff();
    device.seed(5);
    let mut bn = layer(4, &device);
    bn.beta = Param::from_tensor(Tensor::<1>::from_data(
        TensorData::new(vec![-10.0f32, -0.3, 0.3, 10.0], [4]),
        &device,
    ));
    let dims = [2, 4, 6, 5];
    let x = Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &device).require_grad();
    let w = Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &device);
    let y = batch_norm_relu(&bn, x.clone());
    let grads = (y.clone() * w).sum().backward();
    let ys: Vec<f32> = y.into_data().try_to_vec().unwrap();
    let g: Vec<f32> = x.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
    let per = 30;
    let channel = |v: &[f32], c: usize| -> Vec<f32> {
        (0..2)
            .flat_map(|b| v[(b * 4 + c) * per..][..per].to_vec())
            .collect()
    };
    assert!(ys.iter().all(|&v| v >= 0.0));
    assert!(channel(&ys, 0).iter().all(|&v| v == 0.0));
    assert!(channel(&g, 0).iter().all(|&v| v == 0.0));
    assert!(channel(&ys, 3).iter().all(|&v| v > 0.0));
    assert!(channel(&g, 3).iter().any(|&v| v != 0.0));
    for c in [1, 2] {
        let zeros = channel(&ys, c).iter().filter(|&&v| v == 0.0).count();
        assert!(zeros > 0 && zeros < 2 * per, "channel {c}: {zeros} zeros");
    }
}

#[test]
fn inference_matches_burn() {
    let device = Device::flex();
    assert!(uses_posekit_kernels(&device));
    device.seed(3);
    let bn = layer(4, &device);
    let x = Tensor::<4>::random([2, 4, 5, 6], Distribution::Normal(1.0, 2.0), &device);
    let d = rel_diff(
        batch_norm(&bn, x.clone()).into_data(),
        bn.forward(x.clone()).into_data(),
    );
    assert!(d < 1e-5, "{d}");
    let d = rel_diff(
        batch_norm_relu(&bn, x.clone()).into_data(),
        relu(bn.forward(x)).into_data(),
    );
    assert!(d < 1e-5, "ReLU: {d}");
}

#[test]
fn a_frozen_layer_on_an_autodiff_device_uses_the_running_statistics() {
    let device = Device::flex().autodiff();
    let bn = layer(3, &device).no_grad();
    let bn = BatchNorm {
        training: bn.training.clone().map(|f| f.with(false)),
        ..bn
    };
    let x = Tensor::<4>::random([2, 3, 4, 4], Distribution::Normal(1.0, 2.0), &device);
    let before = bn.running_mean.value().into_data();
    let d = rel_diff(
        batch_norm(&bn, x.clone()).into_data(),
        bn.forward(x).into_data(),
    );
    assert!(d < 1e-6, "{d}");
    assert_eq!(bn.running_mean.value().into_data(), before);
}

#[test]
fn other_backends_run_burns_batch_norm() {
    #[allow(deprecated)]
    let device = Device::ndarray().autodiff();
    assert!(!uses_posekit_kernels(&device));
    let bn = layer(3, &device);
    let x = Tensor::<4>::random([2, 3, 4, 4], Distribution::Normal(1.0, 2.0), &device);
    let reference = layer(3, &device).forward(x.clone()).into_data();
    assert_eq!(batch_norm(&bn, x).into_data(), reference);
}

#[test]
fn input_gradient_matches_finite_differences() {
    // Central differences on the autodiff device itself: only there does
    // the layer normalise with the batch's own statistics.
    let device = Device::flex().autodiff();
    device.seed(11);
    let bn = layer(3, &device);
    let dims = [2, 3, 5];
    let x: Vec<f32> = Tensor::<3>::random(dims, Distribution::Normal(0.5, 1.5), &device)
        .into_data()
        .try_to_vec()
        .unwrap();
    let w = Tensor::<3>::random(dims, Distribution::Normal(0.0, 1.0), &device);
    // tanh makes the loss non-linear in the normalised values.
    let loss = |x: Tensor<3>| (batch_norm(&bn, x).tanh() * w.clone()).sum();
    let xt = Tensor::<3>::from_data(TensorData::new(x.clone(), dims), &device).require_grad();
    let grads = loss(xt.clone()).backward();
    let g: Vec<f32> = xt.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
    let eps = 1e-2f32;
    let value = |v: Vec<f32>| -> f64 {
        f64::from(loss(Tensor::from_data(TensorData::new(v, dims), &device)).into_scalar::<f32>())
    };
    let scale = g.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    for i in 0..x.len() {
        let (mut up, mut down) = (x.clone(), x.clone());
        up[i] += eps;
        down[i] -= eps;
        let numeric = (value(up) - value(down)) / (2.0 * f64::from(eps));
        assert!(
            (f64::from(g[i]) - numeric).abs() <= 2e-2 * (numeric.abs() + 0.05 * f64::from(scale)),
            "element {i}: {} vs {numeric}",
            g[i]
        );
    }
}
