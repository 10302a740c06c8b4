//! posekit's flex SiLU (`posekit_nn::ops::silu`) against burn's `silu`:
//! values in inference, values and input gradients in training (including
//! saturated inputs and a non-contiguous view), central finite differences,
//! an input without gradient, and the fallback on another backend.

use burn::tensor::activation::silu as burn_silu;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use posekit_nn::ops::{silu, uses_posekit_kernels};
use posekit_nn::testing::check_gradient;

#[path = "common/rel_diff.rs"]
mod rel_diff;
use rel_diff::rel_diff;

/// Values of order 1 plus saturated ones at both ends.
fn input(dims: [usize; 4]) -> TensorData {
    let n: usize = dims.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|i| match i % 11 {
            0 => -95.0,
            1 => 88.0,
            _ => ((i * 7919) % 601) as f32 / 60.0 - 5.0,
        })
        .collect();
    TensorData::new(v, dims)
}

#[test]
fn inference_matches_burn() {
    let device = Device::flex();
    assert!(uses_posekit_kernels(&device));
    let x = Tensor::<4>::from_data(input([2, 3, 17, 19]), &device);
    let d = rel_diff(silu(x.clone()).into_data(), burn_silu(x).into_data());
    assert!(d < 1e-6, "{d}");
}

#[test]
fn training_values_and_gradients_match_burn() {
    let device = Device::flex().autodiff();
    // A large tensor (the parallel path) and a transposed view.
    for (dims, transpose) in [([2, 8, 64, 72], false), ([1, 3, 5, 7], true)] {
        let weights = Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &device);
        let run = |fast: bool| {
            let x = Tensor::<4>::from_data(input(dims), &device).require_grad();
            let v = if transpose {
                x.clone().swap_dims(2, 3)
            } else {
                x.clone()
            };
            let y = if fast { silu(v) } else { burn_silu(v) };
            let w = if transpose {
                weights.clone().swap_dims(2, 3)
            } else {
                weights.clone()
            };
            let grads = (y.clone() * w).sum().backward();
            let gx = x.grad(&grads).expect("x takes part in the loss");
            (y.into_data(), gx.into_data())
        };
        let ((y1, g1), (y2, g2)) = (run(true), run(false));
        assert!(rel_diff(y1, y2) < 1e-6, "{dims:?}");
        let d = rel_diff(g1, g2);
        assert!(d < 1e-5, "{dims:?}: {d}");
    }
}

#[test]
fn gradient_matches_finite_differences() {
    // d/dx of tanh(silu(x)) summed, against central differences at eps 1e-2
    // (the analytic side on flex with autodiff, posekit's step).
    let x = input([1, 2, 3, 4]);
    check_gradient(
        |x: Tensor<4>, _: &Device| silu(x).tanh().sum(),
        x,
        1e-2,
        1e-2,
    );
}

#[test]
fn an_input_without_gradient_leaves_the_graph_alone() {
    let device = Device::flex().autodiff();
    let w = Tensor::<4>::ones([1, 1, 2, 2], &device).require_grad();
    let x = Tensor::<4>::from_data(
        TensorData::new(vec![-1.0f32, 0.0, 1.0, 2.0], [1, 1, 2, 2]),
        &device,
    );
    let grads = (silu(x) * w.clone()).sum().backward();
    let gw: Vec<f32> = w.grad(&grads).unwrap().into_data().try_to_vec().unwrap();
    let want = [-0.268_941_4f32, 0.0, 0.731_058_6, 1.761_594_2];
    for (g, e) in gw.iter().zip(want) {
        assert!((g - e).abs() < 1e-6, "{gw:?}");
    }
}

#[test]
fn other_backends_run_burns_silu() {
    #[allow(deprecated)]
    let device = Device::ndarray();
    assert!(!uses_posekit_kernels(&device));
    let x = Tensor::<4>::from_data(input([1, 2, 3, 5]), &device);
    assert_eq!(silu(x.clone()).into_data(), burn_silu(x).into_data());
}
