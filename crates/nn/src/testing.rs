//! Test helpers: the device every unit test runs on, and parameter setters
//! for exact-value tests.

use burn::module::Param;
use burn::nn::conv::Conv2d;
use burn::tensor::{Device, Tensor};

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
