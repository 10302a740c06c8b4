//! The process-wide choice between posekit's and burn's convolution. In a
//! test binary of its own: the switch is global.

use burn::tensor::Device;
use posekit_nn::ops::{ConvKernels, current_conv_kernels, set_conv_kernels, uses_posekit_kernels};

#[test]
fn switch_selects_the_kernels() {
    let flex = Device::flex();
    // No POSEKIT_CONV in the test environment: posekit's by default.
    if std::env::var("POSEKIT_CONV").is_err() {
        assert_eq!(current_conv_kernels(), ConvKernels::Posekit);
        assert!(uses_posekit_kernels(&flex));
    }
    set_conv_kernels(ConvKernels::Burn);
    assert_eq!(current_conv_kernels(), ConvKernels::Burn);
    assert!(!uses_posekit_kernels(&flex));
    assert!(!uses_posekit_kernels(&flex.clone().autodiff()));
    set_conv_kernels(ConvKernels::Posekit);
    assert!(uses_posekit_kernels(&flex.autodiff()));
}
