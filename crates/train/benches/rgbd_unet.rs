//! The two-branch RGB-D segmentation U-Net on `flex`: one training step
//! (forward, the median-frequency-weighted pixel cross-entropy, backward,
//! Adam) and inference on one frame, for the CPU configuration
//! (`RgbdUnetRun::cpu_tiny`: widths 8/16/32/64, 160×120, batch 8) and posekit's
//!  full configuration (widths 64/128/256/512, bottleneck 1024,
//! 320×240, batch 8; `POSEKIT_BENCH_FULL=1`). Eight classes (seven objects
//! and the background). `scripts/bench_torch_rgbd_unet.py` times the same
//! network in PyTorch.
//!
//! Figures in `docs/benchmarks.md`. Run:
//! `cargo bench -p posekit-train --bench rgbd_unet`.

use burn::optim::AdamConfig;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use criterion::{Criterion, criterion_group};
use posekit_models::RgbdUnetConfig;
use posekit_train::tasks::rgbd_unet::RgbdUnetRun;
use posekit_train::tasks::segmentation::{SegBatch, segmentation_loss};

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
const BATCH: usize = 8;

fn batch(h: usize, w: usize, device: &Device) -> SegBatch {
    // A square of each object class on a background, per sample.
    let labels: Vec<i64> = (0..BATCH * h * w)
        .map(|i| {
            let (y, x) = ((i / w) % h, i % w);
            if (h / 4..h / 2).contains(&y) {
                ((x * CLASSES / w) % CLASSES) as i64
            } else {
                0
            }
        })
        .collect();
    SegBatch {
        rgb: Tensor::random([BATCH, 3, h, w], Distribution::Normal(0.0, 1.0), device),
        depth: Tensor::random([BATCH, 1, h, w], Distribution::Normal(0.0, 1.0), device),
        labels: Tensor::<3, Int>::from_data(TensorData::new(labels, [BATCH, h, w]), device),
    }
}

fn bench_config(c: &mut Criterion, name: &str, config: &RgbdUnetConfig, [h, w]: [usize; 2]) {
    let device = Device::flex();
    let group = format!("rgbd_unet_{name}");
    let mut g = c.benchmark_group(&group);
    select::configure(&mut g);
    let inference = format!("inference_1x{w}x{h}");
    if selected(&group, &inference) {
        let net = config.init(&device);
        let one = batch(h, w, &device);
        let rgb = one.rgb.clone().narrow(0, 0, 1);
        let depth = one.depth.clone().narrow(0, 0, 1);
        g.bench_function(inference, |b| {
            b.iter(|| {
                net.forward(rgb.clone(), depth.clone())
                    .argmax(1)
                    .into_data()
            })
        });
    }
    let train = format!("train_step_{BATCH}x{w}x{h}");
    if !selected(&group, &train) {
        return;
    }
    let ad = device.autodiff();
    let mut model = config.init(&ad);
    let mut optim = AdamConfig::new().init();
    let data = batch(h, w, &ad);
    // Median-frequency-like weights: background light, objects heavy.
    let weights: Vec<f32> = (0..CLASSES)
        .map(|k| if k == 0 { 0.05 } else { 1.0 })
        .collect();
    bench_train_step(&mut g, train, &mut model, &mut optim, 1e-3, |model| {
        segmentation_loss(model, data.clone(), &weights, 0.0)
    });
    g.finish();
}

fn rgbd_unet(c: &mut Criterion) {
    let tiny = RgbdUnetRun::cpu_tiny();
    let config = tiny.model_config(CLASSES - 1).unwrap();
    bench_config(
        c,
        "cpu_tiny",
        &config,
        [tiny.input.height, tiny.input.width],
    );
    if std::env::var_os("POSEKIT_BENCH_FULL").is_some() {
        let full = RgbdUnetRun::default();
        let config = full.model_config(CLASSES - 1).unwrap();
        bench_config(c, "full", &config, [full.input.height, full.input.width]);
    }
}

criterion_group! {
    name = benches;
    config = {
        posekit_nn::alloc::keep_freed_memory();
        Criterion::default()
    };
    targets = rgbd_unet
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
