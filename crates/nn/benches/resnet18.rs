//! ResNet-18 on `flex` at 8×3×128×128: forward (inference batch norm) and
//! forward + backward (autodiff, training batch norm, gradients of every
//! parameter). The PyTorch figures for the same workload on the same
//! machine come from `scripts/bench_torch_resnet18.py`; both are in
//! `docs/benchmarks.md`.
//!
//! Measured on the project's 2-core machine (medians; noisy, see
//! `docs/benchmarks.md`):
//!
//! | workload | burn's conv (12-12) | posekit's conv (12-13) | PyTorch 2.15 (12-13) |
//! |---|---:|---:|---:|
//! | forward | 182.8 ms | 97.8 ms | 56.7 ms |
//! | forward + backward | 685.7 ms | 467.2 ms (316–467) | 233.9 ms |
//!
//! With small-plane batching and the fused batch norm (12-13, later), four
//! rounds against PyTorch run straight after: forward 74–97 ms against
//! 57–67 ms, forward + backward 252–296 ms against 164–224 ms (0.63–0.76×).
//! With the ReLU fused into the batch norm, uncleared outputs, pooled copies
//! beside threaded gemms and posekit's max pooling (12-14), seven rounds:
//! forward 63–84 ms against 55–73 ms (0.85–1.02×), forward + backward
//! 198–256 ms against 162–207 ms (0.69–0.82×, median 0.80×).
//!
//! `POSEKIT_CONV=burn` runs the same network on burn's convolution and
//! batch norm.
//!
//! Run: `cargo bench -p posekit-nn --bench resnet18`

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use criterion::{Criterion, criterion_group};
use posekit_nn::backbones::{ResNetConfig, ResNetDepth};

#[path = "../../train/benches/common/select.rs"]
mod select;
use select::selected;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

fn resnet18(c: &mut Criterion) {
    let mut group = c.benchmark_group(GROUP);
    select::configure(&mut group);
    let device = Device::flex();
    let net = ResNetConfig::new(ResNetDepth::R18)
        .with_num_classes(Some(1000))
        .init(&device);
    let x = Tensor::<4>::random([8, 3, 128, 128], Distribution::Normal(0.0, 1.0), &device);
    const GROUP: &str = "resnet18_8x3x128x128_flex";
    if selected(GROUP, "forward") {
        group.bench_function("forward", |b| {
            b.iter(|| {
                let y = net.classify(x.clone()).unwrap();
                y.into_data()
            })
        });
    }
    if !selected(GROUP, "forward_backward") {
        return;
    }
    let ad = device.autodiff();
    let net_ad = net.clone().fork(&ad).train();
    let x_ad = Tensor::<4>::from_data(x.into_data(), &ad);
    group.bench_function("forward_backward", |b| {
        b.iter(|| {
            let loss = net_ad.classify(x_ad.clone()).unwrap().mean();
            let grads = loss.backward();
            net_ad.conv1.weight.grad(&grads).unwrap().into_data()
        })
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = {
        posekit_nn::alloc::keep_freed_memory();
        Criterion::default()
    };
    targets = resnet18
}
/// `criterion_main!` with the kernels of `POSEKIT_CONV` (`burn` runs the
/// benchmarks on burn's convolution and batch norm, `posekit_nn::ops`).
fn main() {
    posekit_nn::ops::with_conv_kernels(posekit_nn::ops::ConvKernels::from_env(), || {
        benches();
        select::report_peak_memory();
        Criterion::default().configure_from_args().final_summary();
    });
}
