//! posekit's flex max pooling (`posekit_nn::ops::max_pool2d`) against burn's
//! `max_pool2d`: values and input gradients for the windows the networks
//! use (2×2/2, ResNet's 3×3/2 with padding 1, stride 1 "same", dilation 2,
//! odd sizes, ceil mode on an even size), with ties and a NaN; and the
//! fallbacks (ceil mode with a partial window, asymmetric padding, ndarray)
//! give burn's results.

use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use posekit_nn::ops::{max_pool2d, uses_posekit_kernels};

#[path = "common/rel_diff.rs"]
mod rel_diff;
use rel_diff::rel_diff;

fn cases() -> Vec<([usize; 4], MaxPoolOptions<2>)> {
    vec![
        ([2, 3, 8, 10], MaxPoolOptions::new([2, 2])),
        ([2, 2, 7, 9], MaxPoolOptions::new([2, 2])),
        (
            [2, 3, 11, 9],
            MaxPoolOptions::new([3, 3])
                .with_stride([2, 2])
                .with_padding([1, 1]),
        ),
        (
            [1, 2, 6, 7],
            MaxPoolOptions::new([3, 3])
                .with_stride([1, 1])
                .with_padding([1, 1]),
        ),
        (
            [1, 2, 9, 9],
            MaxPoolOptions::new([3, 3])
                .with_stride([1, 1])
                .with_padding([2, 2])
                .with_dilation([2, 2]),
        ),
        // Ceil mode on an even size: floor mode's windows, posekit's kernel.
        (
            [1, 2, 8, 6],
            MaxPoolOptions::new([2, 2]).with_ceil_mode(true),
        ),
        // Fallbacks to burn's kernel.
        (
            [1, 2, 7, 7],
            MaxPoolOptions::new([2, 2]).with_ceil_mode(true),
        ),
        (
            [1, 2, 6, 6],
            MaxPoolOptions::new([3, 3]).with_padding_pairs([(1, 0), (0, 1)]),
        ),
    ]
}

/// Inputs with repeated values (ties) and one NaN when `nan`.
fn input(dims: [usize; 4], nan: bool) -> TensorData {
    let n: usize = dims.iter().product();
    let mut v: Vec<f32> = (0..n).map(|i| ((i * 7919) % 17) as f32 - 8.0).collect();
    if nan {
        v[n / 3] = f32::NAN;
    }
    TensorData::new(v, dims)
}

fn same_values(a: TensorData, b: TensorData) -> bool {
    let (a, b): (Vec<f32>, Vec<f32>) = (a.try_to_vec().unwrap(), b.try_to_vec().unwrap());
    a.len() == b.len()
        && a.iter()
            .zip(&b)
            .all(|(x, y)| x == y || (x.is_nan() && y.is_nan()))
}

#[test]
fn inference_matches_burn_with_ties_and_nan() {
    let device = Device::flex();
    assert!(uses_posekit_kernels(&device));
    for (dims, options) in cases() {
        for nan in [false, true] {
            let x = Tensor::<4>::from_data(input(dims, nan), &device);
            let ours = max_pool2d(x.clone(), options.clone()).into_data();
            let burns = burn::tensor::module::max_pool2d(x, options.clone()).into_data();
            assert_eq!(ours.shape(), burns.shape(), "{dims:?} {options:?}");
            assert!(same_values(ours, burns), "{dims:?} {options:?} nan {nan}");
        }
    }
}

#[test]
fn training_values_and_gradients_match_burn() {
    let device = Device::flex().autodiff();
    device.seed(3);
    for (dims, options) in cases() {
        let w = Tensor::<4>::random(dims, Distribution::Normal(0.0, 1.0), &device);
        let run = |ours: bool| {
            let x = Tensor::<4>::from_data(input(dims, false), &device).require_grad();
            let y = if ours {
                max_pool2d(x.clone(), options.clone())
            } else {
                burn::tensor::module::max_pool2d(x.clone(), options.clone())
            };
            // A non-uniform output gradient: the loss weights each output.
            let [_, _, oh, ow] = y.dims();
            let wy = w.clone().slice([0..dims[0], 0..dims[1], 0..oh, 0..ow]);
            let grads = (y.clone() * wy).sum().backward();
            (y.into_data(), x.grad(&grads).unwrap().into_data())
        };
        let ((y1, g1), (y2, g2)) = (run(true), run(false));
        assert!(same_values(y1, y2), "{dims:?} {options:?}");
        // Ties go to the same (first) maximum, so the gradients agree exactly.
        assert_eq!(rel_diff(g1, g2), 0.0, "{dims:?} {options:?}");
    }
}

#[test]
fn other_backends_run_burns_max_pool() {
    #[allow(deprecated)]
    let device = Device::ndarray();
    assert!(!uses_posekit_kernels(&device));
    let x = Tensor::<4>::from_data(input([1, 2, 6, 6], false), &device);
    let options = MaxPoolOptions::new([2, 2]);
    assert_eq!(
        max_pool2d(x.clone(), options.clone()).into_data(),
        burn::tensor::module::max_pool2d(x, options).into_data()
    );
}
