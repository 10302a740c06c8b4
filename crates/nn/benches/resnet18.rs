//! ResNet-18 on `flex` at 8×3×128×128: forward (inference batch norm) and
//! forward + backward (autodiff, training batch norm, gradients of every
//! parameter). The PyTorch figures for the same workload on the same
//! machine come from `scripts/bench_torch_resnet18.py`; both are in
//! `docs/performance.md`.
//!
//! Measured 2026-12-12 on the project's 2-core machine:
//!
//! | workload | flex | PyTorch 2.15 | ratio |
//! |---|---:|---:|---:|
//! | forward | 182.8 ms | 66.2 ms | 0.36× |
//! | forward + backward | 685.7 ms | 174.2 ms | 0.25× |
//!
//! Run: `cargo bench -p posekit-nn --bench resnet18`

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use criterion::{Criterion, criterion_group, criterion_main};
use posekit_nn::backbones::{ResNetConfig, ResNetDepth};

fn resnet18(c: &mut Criterion) {
    let mut group = c.benchmark_group("resnet18_8x3x128x128_flex");
    group.sample_size(10);
    let device = Device::flex();
    let net = ResNetConfig::new(ResNetDepth::R18)
        .with_num_classes(Some(1000))
        .init(&device);
    let x = Tensor::<4>::random([8, 3, 128, 128], Distribution::Normal(0.0, 1.0), &device);
    group.bench_function("forward", |b| {
        b.iter(|| {
            let y = net.classify(x.clone()).unwrap();
            y.into_data()
        })
    });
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

criterion_group!(benches, resnet18);
criterion_main!(benches);
