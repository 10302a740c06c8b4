//! posekit's flex convolution (`posekit_nn::ops::conv2d`) against burn's:
//! the forward output and the gradients of the input, weight and bias,
//! within 1e-4 relative, on hand-picked shapes (odd sizes, stride 2,
//! dilation 2, groups = channels, asymmetric padding) and on random ones
//! (proptest), plus a finite-difference check of the gradients.

use burn::tensor::ops::ConvOptions;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use posekit_nn::ops::{conv2d, conv2d_burn, uses_posekit_kernels};
use posekit_nn::testing::check_gradient;
use proptest::prelude::*;

#[derive(Debug, Clone)]
struct Case {
    x: [usize; 4],
    w: [usize; 4],
    stride: [usize; 2],
    padding: [(usize, usize); 2],
    dilation: [usize; 2],
    groups: usize,
    bias: bool,
}

/// Input, weight, stride, padding `(begin, end)` per axis, dilation,
/// groups, whether there is a bias.
fn case(
    x: [usize; 4],
    w: [usize; 4],
    stride: [usize; 2],
    padding: [(usize, usize); 2],
    dilation: [usize; 2],
    groups: usize,
    bias: bool,
) -> Case {
    Case {
        x,
        w,
        stride,
        padding,
        dilation,
        groups,
        bias,
    }
}

impl Case {
    fn options(&self) -> ConvOptions<2> {
        ConvOptions::new_with_padding(self.stride, self.padding, self.dilation, self.groups)
    }
}

#[path = "common/rel_diff.rs"]
mod rel_diff;
use rel_diff::rel_diff;

/// Runs the convolution both ways on autodiff flex and returns the largest
/// relative difference of the output and of each gradient.
fn compare(case: &Case, seed: u64) -> [f32; 4] {
    let device = Device::flex().autodiff();
    assert!(uses_posekit_kernels(&device));
    device.seed(seed);
    let x = Tensor::<4>::random(case.x, Distribution::Normal(0.0, 1.0), &device).into_data();
    let w = Tensor::<4>::random(case.w, Distribution::Normal(0.0, 1.0), &device).into_data();
    let b = Tensor::<1>::random([case.w[0]], Distribution::Normal(0.0, 1.0), &device).into_data();
    let run = |f: fn(Tensor<4>, Tensor<4>, Option<Tensor<1>>, ConvOptions<2>) -> Tensor<4>| {
        let x = Tensor::<4>::from_data(x.clone(), &device).require_grad();
        let w = Tensor::<4>::from_data(w.clone(), &device).require_grad();
        let b = Tensor::<1>::from_data(b.clone(), &device).require_grad();
        let y = f(
            x.clone(),
            w.clone(),
            case.bias.then(|| b.clone()),
            case.options(),
        );
        // A loss whose output gradient is not constant: Σ y² / 2 + Σ y·r.
        let r = Tensor::<4>::from_data(
            TensorData::new(
                (0..y.shape().num_elements())
                    .map(|i| ((i * 37 % 11) as f32) - 5.0)
                    .collect::<Vec<_>>(),
                y.shape(),
            ),
            &device,
        );
        let loss = (y.clone().powi_scalar(2) / 2.0 + y.clone() * r).sum();
        let grads = loss.backward();
        (
            y.into_data(),
            x.grad(&grads).unwrap().into_data(),
            w.grad(&grads).unwrap().into_data(),
            case.bias.then(|| b.grad(&grads).unwrap().into_data()),
        )
    };
    let ours = run(conv2d);
    let theirs = run(conv2d_burn);
    [
        rel_diff(ours.0, theirs.0),
        rel_diff(ours.1, theirs.1),
        rel_diff(ours.2, theirs.2),
        match (ours.3, theirs.3) {
            (Some(a), Some(b)) => rel_diff(a, b),
            _ => 0.0,
        },
    ]
}

/// What each case covers, and the case.
#[rustfmt::skip]
fn hand_picked() -> Vec<(&'static str, Case)> {
    vec![
        ("3×3, padded, bias", case([2, 5, 13, 11], [6, 5, 3, 3], [1, 1], [(1, 1), (1, 1)], [1, 1], 1, true)),
        ("stride 2, odd sizes, asymmetric padding", case([3, 4, 15, 9], [7, 4, 3, 3], [2, 2], [(1, 0), (0, 1)], [1, 1], 1, true)),
        ("ResNet's stem: 7×7, stride 2, padding 3", case([2, 3, 33, 31], [8, 3, 7, 7], [2, 2], [(3, 3), (3, 3)], [1, 1], 1, false)),
        ("dilation 2", case([2, 4, 17, 14], [5, 4, 3, 3], [1, 1], [(2, 2), (2, 2)], [2, 2], 1, true)),
        ("depthwise 3×3 (groups = channels)", case([2, 8, 12, 13], [8, 1, 3, 3], [1, 1], [(1, 1), (1, 1)], [1, 1], 8, false)),
        ("depthwise 5×5, stride 2", case([3, 6, 15, 15], [6, 1, 5, 5], [2, 2], [(2, 2), (2, 2)], [1, 1], 6, true)),
        ("3 groups of 2 → 3", case([2, 6, 9, 10], [9, 2, 3, 3], [1, 1], [(1, 1), (1, 1)], [1, 1], 3, true)),
        ("pointwise", case([4, 16, 7, 5], [9, 16, 1, 1], [1, 1], [(0, 0), (0, 0)], [1, 1], 1, true)),
        ("ResNet's strided 1×1 downsample", case([2, 8, 9, 9], [12, 8, 1, 1], [2, 2], [(0, 0), (0, 0)], [1, 1], 1, false)),
        // 1×1 with padding at the end only: the output is larger than the
        // input, so it is not the pointwise (input = column matrix) case.
        // Taken for it, the kernels read and wrote past the planes (a heap
        // corruption the random shapes hit about once in 15 runs).
        ("1×1, end padding only", case([2, 6, 4, 5], [5, 6, 1, 1], [1, 1], [(0, 2), (0, 1)], [1, 1], 1, true)),
        ("1×1, begin padding only", case([2, 6, 4, 5], [5, 6, 1, 1], [1, 1], [(1, 0), (2, 0)], [1, 1], 1, false)),
    ]
}

#[test]
fn hand_picked_shapes_match_burn() {
    for (what, case) in hand_picked() {
        let d = compare(&case, 7);
        assert!(
            d.iter().all(|&d| d <= 1e-4),
            "{what} {case:?}: output/dx/dw/db differ by {d:?}"
        );
    }
}

#[test]
fn forward_without_autodiff_and_strided_views() {
    let device = Device::flex();
    assert!(uses_posekit_kernels(&device));
    let x = Tensor::<4>::random([2, 9, 6, 3], Distribution::Normal(0.0, 1.0), &device);
    // A permuted (non-contiguous) input: [2, 3, 9, 6].
    let x = x.permute([0, 3, 1, 2]);
    let w = Tensor::<4>::random([4, 3, 3, 2], Distribution::Normal(0.0, 1.0), &device);
    let b = Tensor::<1>::random([4], Distribution::Normal(0.0, 1.0), &device);
    let options = ConvOptions::new([2, 1], [1, 0], [1, 2], 1);
    let ours = conv2d(x.clone(), w.clone(), Some(b.clone()), options.clone());
    let theirs = conv2d_burn(x, w, Some(b), options);
    assert_eq!(ours.dims(), theirs.dims());
    assert!(rel_diff(ours.into_data(), theirs.into_data()) <= 1e-5);
}

#[test]
#[allow(deprecated)] // ndarray: the second CPU backend, to show the fallback.
fn other_devices_use_burn() {
    assert!(!uses_posekit_kernels(&Device::ndarray()));
    assert!(!uses_posekit_kernels(&Device::ndarray().autodiff()));
    assert!(!uses_posekit_kernels(
        &Device::flex().autodiff().gradient_checkpointing()
    ));
    // On ndarray the call is burn's, and agrees with flex.
    let x = TensorData::new(
        (0..2 * 3 * 5 * 5)
            .map(|i| (i % 7) as f32 - 3.0)
            .collect::<Vec<_>>(),
        [2, 3, 5, 5],
    );
    let w = TensorData::new(
        (0..4 * 3 * 3 * 3)
            .map(|i| (i % 5) as f32 - 2.0)
            .collect::<Vec<_>>(),
        [4, 3, 3, 3],
    );
    let options = ConvOptions::new([1, 1], [1, 1], [1, 1], 1);
    let on = |device: &Device| {
        conv2d(
            Tensor::from_data(x.clone(), device),
            Tensor::from_data(w.clone(), device),
            None,
            options.clone(),
        )
        .into_data()
    };
    assert_eq!(rel_diff(on(&Device::ndarray()), on(&Device::flex())), 0.0);
}

#[test]
fn finite_differences() {
    // d/dx and d/dw of a non-linear loss through a strided, dilated,
    // grouped convolution, against central differences (f64 sums of f32
    // values; eps 1e-2 on inputs of order 1).
    let device = Device::flex();
    device.seed(3);
    let x = Tensor::<4>::random([2, 4, 7, 6], Distribution::Normal(0.0, 1.0), &device).into_data();
    let w = Tensor::<4>::random([6, 2, 3, 3], Distribution::Normal(0.0, 0.5), &device).into_data();
    let options = ConvOptions::new_with_padding([2, 1], [(2, 1), (1, 2)], [1, 2], 2);
    let wd = w.clone();
    let o = options.clone();
    check_gradient(
        move |x: Tensor<4>, d: &Device| {
            let w = Tensor::<4>::from_data(wd.clone(), d);
            conv2d(x, w, None, o.clone()).tanh().sum()
        },
        x.clone(),
        1e-2,
        1e-2,
    );
    check_gradient(
        move |w: Tensor<4>, d: &Device| {
            let x = Tensor::<4>::from_data(x.clone(), d);
            conv2d(x, w, None, options.clone()).tanh().sum()
        },
        w,
        1e-2,
        1e-2,
    );
}

fn case_strategy() -> impl Strategy<Value = Case> {
    (
        1usize..4,              // batch
        1usize..4,              // groups
        1usize..4,              // input channels per group
        1usize..4,              // output channels per group
        (1usize..6, 1usize..6), // kernel
        (1usize..3, 1usize..3), // stride
        (1usize..3, 1usize..3), // dilation
        (0usize..3, 0usize..3, 0usize..3, 0usize..3),
        (1usize..14, 1usize..14),
        any::<bool>(),
        any::<bool>(),
    )
        .prop_filter_map(
            "the padded input holds the dilated kernel",
            |(
                n,
                g,
                cg,
                og,
                (kh, kw),
                (sh, sw),
                (dh, dw),
                (pt, pb, pl, pr),
                (h, w),
                bias,
                depthwise,
            )| {
                let (g, cg, og) = if depthwise {
                    (g + 2, 1, 1)
                } else {
                    (g, cg, og)
                };
                let fits = h + pt + pb > dh * (kh - 1) && w + pl + pr > dw * (kw - 1);
                fits.then_some(Case {
                    x: [n, g * cg, h, w],
                    w: [g * og, cg, kh, kw],
                    stride: [sh, sw],
                    padding: [(pt, pb), (pl, pr)],
                    dilation: [dh, dw],
                    groups: g,
                    bias,
                })
            },
        )
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn random_shapes_match_burn(case in case_strategy(), seed in 0u64..1000) {
        let d = compare(&case, seed);
        prop_assert!(d.iter().all(|&d| d <= 1e-4), "{:?}: output/dx/dw/db differ by {:?}", case, d);
    }
}
