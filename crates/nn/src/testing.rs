//! Test helpers: the device every unit test runs on, and parameter setters
//! for exact-value tests.

use crate::conv::Conv2d;
use burn::module::Param;
use burn::tensor::{Device, Tensor, TensorData};

/// The CPU test device: burn's `flex` backend.
pub fn test_device() -> Device {
    Device::flex()
}

/// Sets every weight of a convolution to `weight` and its bias (if any) to `bias`.
pub fn fill_conv(conv: &mut Conv2d, weight: f32, bias: f32) {
    let w = conv.weight.val();
    let device = w.device();
    conv.weight = Param::from_tensor(Tensor::full(w.dims(), weight, &device));
    if let Some(b) = conv.bias.as_ref() {
        let dims = b.val().dims();
        conv.bias = Some(Param::from_tensor(Tensor::full(dims, bias, &device)));
    }
}

/// Checks the autodiff gradient of a scalar function against central finite
/// differences.
///
/// `f` gets the input and the device to build its constants on (the
/// autodiff device for the analytic gradient, the plain one for the
/// differences). Every element of `x` is perturbed by `±eps`; the check
/// requires `|g − ĝ| ≤ tol · (|ĝ| + 1e-2·max|ĝ|)` element-wise, so tiny
/// gradients are compared against the gradient's overall scale. Returns the
/// analytic gradient.
///
/// # Panics
/// When a gradient differs, naming the element; when `f` does not depend on `x`.
pub fn check_gradient<const D: usize>(
    f: impl Fn(Tensor<D>, &Device) -> Tensor<1>,
    x: TensorData,
    eps: f64,
    tol: f64,
) -> Vec<f32> {
    let plain = test_device();
    let ad = plain.clone().autodiff();
    let xa = Tensor::<D>::from_data(x.clone(), &ad).require_grad();
    let loss = f(xa.clone(), &ad);
    let grads = loss.backward();
    let g: Vec<f32> = xa
        .grad(&grads)
        .expect("the function must depend on its input")
        .into_data()
        .convert::<f32>()
        .try_into_vec()
        .expect("f32 gradient");
    let base: Vec<f64> = x
        .clone()
        .convert::<f64>()
        .try_into_vec()
        .expect("f64 input");
    let shape = x.shape().to_vec();
    let eval = |v: Vec<f64>| -> f64 {
        let t = Tensor::<D>::from_data(TensorData::new(v, shape.clone()).convert::<f32>(), &plain);
        f(t, &plain).into_scalar::<f32>() as f64
    };
    let numeric: Vec<f64> = (0..base.len())
        .map(|i| {
            let mut up = base.clone();
            up[i] += eps;
            let mut down = base.clone();
            down[i] -= eps;
            (eval(up) - eval(down)) / (2.0 * eps)
        })
        .collect();
    let scale = numeric.iter().fold(0.0f64, |m, v| m.max(v.abs()));
    for (i, (a, n)) in g.iter().zip(&numeric).enumerate() {
        let allowed = tol * (n.abs() + 1e-2 * scale);
        assert!(
            (*a as f64 - n).abs() <= allowed,
            "element {i}: autodiff {a}, finite difference {n} (allowed ±{allowed:e})"
        );
    }
    g
}
