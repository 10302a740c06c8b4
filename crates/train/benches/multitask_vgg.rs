//! The multi-task VGG16 pose network (the multi-task VGG paper) on `flex`: inference and
//! one training step (forward, the per-axis weighted pose loss plus the
//! mask's dice, backward, Keras' RMSprop) for `MultiTaskVggRun::cpu_tiny`
//! (160×120, trunk at 1/8 width with batch norm, batch 32) and for the
//! paper's sizes (VGG16 at full width, 640×480, mask branch 64/128/256,
//! fusion 512, FC 2048, decoder 512 … 32; batch 1 here, the paper's 32
//! costs about 32 times one). Inputs are random images and random blob
//! masks. `scripts/bench_torch_multitask_vgg.py` times the same network in
//! PyTorch; the figures are in docs/benchmarks.md.
//!
//! Run: `cargo bench -p posekit-train --bench multitask_vgg`
//! (`--profile dev --workspace` reuses the test build's dependencies).

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor, TensorData};
use criterion::{Criterion, criterion_group};
use posekit_models::MultiTaskVggConfig;
use posekit_train::OptimizerChoice;
use posekit_train::tasks::multitask_vgg::{
    LabelWeights, MultiTaskBatch, MultiTaskVggRun, multitask_loss,
};

#[path = "common/select.rs"]
mod select;
#[path = "common/train_step.rs"]
mod train_step;
use select::selected;
use train_step::bench_train_step;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

/// A batch of `b` random frames of `h`×`w` with a centred elliptical mask
/// covering about a tenth of each, random translations and unit quaternions.
fn batch(b: usize, h: usize, w: usize, device: &Device) -> MultiTaskBatch {
    let (cy, cx) = (h as f64 / 2.0, w as f64 / 2.0);
    let (ry, rx) = (h as f64 * 0.2, w as f64 * 0.2);
    let plane: Vec<f32> = (0..h * w)
        .map(|q| {
            let (y, x) = ((q / w) as f64, (q % w) as f64);
            f32::from(((y - cy) / ry).powi(2) + ((x - cx) / rx).powi(2) <= 1.0)
        })
        .collect();
    let masks: Vec<f32> = (0..b).flat_map(|_| plane.iter().copied()).collect();
    let mask = Tensor::<4>::from_data(TensorData::new(masks, [b, 1, h, w]), device);
    let q = Tensor::<2>::random([b, 4], Distribution::Normal(0.0, 1.0), device);
    let norm = q.clone().square().sum_dim(1).sqrt();
    MultiTaskBatch {
        rgb: Tensor::random([b, 3, h, w], Distribution::Normal(0.0, 1.0), device),
        mask: mask.clone(),
        target_mask: mask,
        translation: Tensor::random([b, 3], Distribution::Uniform(-0.2, 0.9), device),
        quaternion: q / norm,
    }
}

/// The two configurations: name, network, input height and width, batch.
fn configs() -> [(&'static str, MultiTaskVggConfig, usize, usize, usize); 2] {
    let tiny = MultiTaskVggRun::cpu_tiny();
    [
        (
            "cpu_tiny_b32",
            tiny.model,
            tiny.input.height,
            tiny.input.width,
            tiny.train.batch_size,
        ),
        ("paper_640x480_b1", MultiTaskVggConfig::new(), 480, 640, 1),
    ]
}

fn inference(c: &mut Criterion) {
    let mut group = c.benchmark_group("multitask_vgg_inference_flex");
    select::configure(&mut group);
    let device = Device::flex();
    for (name, config, h, w, b) in configs() {
        if !selected("multitask_vgg_inference_flex", name) {
            continue;
        }
        let model = config.init(&device);
        let x = batch(b, h, w, &device);
        group.bench_function(name, |bench| {
            bench.iter(|| {
                model
                    .forward(x.rgb.clone(), x.mask.clone())
                    .quaternion
                    .into_data()
            })
        });
    }
    group.finish();
}

fn train_step(c: &mut Criterion) {
    let run = MultiTaskVggRun::cpu_tiny();
    let mut group = c.benchmark_group("multitask_vgg_train_step_flex");
    select::configure(&mut group);
    let ad = Device::flex().autodiff();
    // Uniform per-axis weights: the loss's cost does not depend on them.
    let weights = LabelWeights {
        translation: vec![1.0 / 3.0; 3],
        rotation: vec![0.25; 4],
    };
    // The loss weights λ (cpu_tiny's 100, the paper's 1) do not change the
    // cost.
    for (name, config, h, w, b) in configs() {
        if !selected("multitask_vgg_train_step_flex", name) {
            continue;
        }
        let mut model = config.init(&ad).train();
        let mut optim = OptimizerChoice::keras_rmsprop().init(0.0, None);
        let x = batch(b, h, w, &ad);
        bench_train_step(&mut group, name, &mut model, &mut optim, 1e-3, |model| {
            multitask_loss(model, x.clone(), &run.loss, &weights)
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = {
        posekit_nn::alloc::keep_freed_memory();
        Criterion::default()
    };
    targets = inference, train_step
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
