//! The two-branch RGB-D object classifier on `flex`: one training step
//! (forward, softmax cross-entropy, backward, Adam) and inference on a
//! batch, for the run's default (`RgbdClassifierRun::default()`: widths
//! 32/64/128/256 with batch norm, 64×64 crops, batch 32; what
//! `cargo run --release --example train_rgbd_classifier` trains) and posekit's
//!  plain network (the same without batch norm: Conv → ReLU →
//! MaxPool, the UAV-system paper). Eight classes.
//! `scripts/bench_torch_rgbd_classifier.py` times the same network in
//! PyTorch.
//!
//! Figures in `docs/benchmarks.md`. Run:
//! `cargo bench -p posekit-train --bench rgbd_classifier`.

use burn::nn::loss::CrossEntropyLossConfig;
use burn::optim::AdamConfig;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use criterion::{Criterion, criterion_group};
use posekit_models::rgbd_classifier::depth_channels;
use posekit_train::tasks::rgbd_classifier::RgbdClassifierRun;

#[path = "common/select.rs"]
mod select;
#[path = "common/train_step.rs"]
mod train_step;
use select::selected;
use train_step::bench_train_step;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

const CLASSES: usize = 8;

fn bench_run(c: &mut Criterion, name: &str, run: &RgbdClassifierRun) {
    let (batch, size) = (run.train.batch_size, run.crop.crop_size);
    let config = run.model.model_config(CLASSES, &run.crop);
    let d_in = depth_channels(&run.crop);
    let group = format!("rgbd_classifier_{name}_{size}x{size}_flex");
    let mut g = c.benchmark_group(&group);
    select::configure(&mut g);
    let device = Device::flex();
    let color = Tensor::<4>::random([batch, 3, size, size], Distribution::Default, &device);
    let depth = Tensor::<4>::random([batch, d_in, size, size], Distribution::Default, &device);
    let inference = format!("inference_b{batch}");
    if selected(&group, &inference) {
        let net = config.init(&device);
        g.bench_function(inference, |b| {
            b.iter(|| net.predict(color.clone(), depth.clone()).into_data())
        });
    }
    let train = format!("train_step_b{batch}");
    if !selected(&group, &train) {
        return;
    }
    let ad = device.autodiff();
    let mut model = config.init(&ad);
    let mut optim = AdamConfig::new().init();
    let color = Tensor::<4>::from_data(color.into_data(), &ad);
    let depth = Tensor::<4>::from_data(depth.into_data(), &ad);
    let labels: Vec<i64> = (0..batch).map(|i| (i % CLASSES) as i64).collect();
    let labels = Tensor::<1, Int>::from_data(TensorData::new(labels, [batch]), &ad);
    let lr = run.train.learning_rate;
    bench_train_step(&mut g, train, &mut model, &mut optim, lr, |model| {
        let logits = model.forward(color.clone(), depth.clone()).logits;
        CrossEntropyLossConfig::new()
            .init(&ad)
            .forward(logits, labels.clone())
    });
    g.finish();
}

fn rgbd_classifier(c: &mut Criterion) {
    let run = RgbdClassifierRun::default();
    bench_run(c, "default", &run);
    let mut plain = run;
    plain.model.batch_norm = false;
    bench_run(c, "spec_plain", &plain);
}

criterion_group! {
    name = benches;
    config = {
        posekit_nn::alloc::keep_freed_memory();
        Criterion::default()
    };
    targets = rgbd_classifier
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
