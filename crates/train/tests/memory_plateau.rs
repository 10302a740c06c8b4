//! A training loop's memory plateaus: 200 training steps of the main job's
//! DenseFusion (`cpu_tiny`, batch 2) and of the RGB-D U-Net (`cpu_tiny`'s
//! widths at 64×48, batch 2) on flex, with the allocator posekit's programs
//! use (mimalloc keeping freed memory for reuse, so the resident size is
//! the heap's high-water mark and anything kept from step to step shows as
//! growth). The resident size after step 200 may exceed the one after
//! step 40 by at most 4 MB: one step's activations alone are tens of MB,
//! so a leak of a step's tensor, a gradient or an optimiser state per step
//! would add far more over 160 steps.
//!
//! Its own test binary (one process, one test): the resident size is the
//! process's. The steps run on one thread: with two, each rayon worker's
//! mimalloc heap takes a different share of the buffers from step to step,
//! and the resident size creeps up in 2 MB segments for a hundred steps
//! before it settles.

use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams};
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use posekit_models::densefusion::object_indices;
use posekit_train::Stage;
use posekit_train::tasks::dense_pose::{DenseFusionBatch, densefusion_loss};
use posekit_train::tasks::densefusion::DenseFusionRun;
use posekit_train::tasks::rgbd_unet::RgbdUnetRun;
use posekit_train::tasks::segmentation::{SegBatch, segmentation_loss};

#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

const STEPS: usize = 200;
const SETTLED: usize = 40;
const ALLOWED_GROWTH_KB: u64 = 4 * 1024;

/// The process's resident size (`VmRSS`), in KiB.
fn rss_kb() -> u64 {
    let status = std::fs::read_to_string("/proc/self/status").expect("/proc/self/status");
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("a VmRSS line")
}

/// Runs `STEPS` steps of `step`, returning the resident size after step
/// `SETTLED` and after the last.
fn plateau(mut step: impl FnMut()) -> (u64, u64) {
    let mut settled = 0;
    for i in 1..=STEPS {
        step();
        if i == SETTLED {
            settled = rss_kb();
        }
    }
    (settled, rss_kb())
}

fn densefusion_batch(run: &DenseFusionRun, b: usize, device: &Device) -> DenseFusionBatch {
    let (s, n, m) = (
        run.crop.crop_size,
        run.crop.num_points,
        run.crop.num_model_points,
    );
    let cube =
        |n: usize| Tensor::<3>::random([b, n, 3], Distribution::Uniform(-0.05, 0.05), device);
    let centre = Tensor::<1>::from_floats([0.0, 0.0, 0.7], device).reshape([1, 1, 3]);
    let model_points = cube(m);
    let choose: Vec<i64> = (0..b * n).map(|i| ((i * 7919) % (s * s)) as i64).collect();
    DenseFusionBatch {
        image: Tensor::random([b, 3, s, s], Distribution::Normal(0.0, 1.0), device),
        mask: None,
        points: cube(n) + centre.clone(),
        choose: Tensor::<2, Int>::from_data(TensorData::new(choose, [b, n]), device),
        obj: object_indices(&(0..b).collect::<Vec<_>>(), device),
        target: model_points.clone() + centre,
        model_points,
        symmetric: (0..b).map(|i| i % 2 == 0).collect(),
    }
}

#[test]
fn training_memory_plateaus_over_200_steps() {
    posekit_nn::alloc::keep_freed_memory();
    // One thread: each rayon worker has its own mimalloc heap, and which
    // worker takes which buffer changes from step to step.
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("a one-thread pool")
        .install(run_both);
}

fn run_both() {
    let ad = Device::flex().autodiff();
    let mut report = Vec::new();

    let run = DenseFusionRun::cpu_tiny();
    let mut model = run.model.init(2, &ad).train();
    let mut optim = AdamConfig::new().init();
    let batch = densefusion_batch(&run, 2, &ad);
    let (settled, last) = plateau(|| {
        let loss = densefusion_loss(&model, batch.clone(), &run.schedule, &Stage::default());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(1e-4, model.clone(), grads);
    });
    report.push(("DenseFusion cpu_tiny b2", settled, last));

    let unet = RgbdUnetRun::cpu_tiny();
    let config = unet.model_config(3).expect("cpu_tiny's U-Net config");
    let mut net = config.init(&ad);
    let mut optim = AdamConfig::new().init();
    let (b, h, w) = (2, 48, 64);
    let labels: Vec<i64> = (0..b * h * w).map(|i| ((i / 97) % 4) as i64).collect();
    let seg = SegBatch {
        rgb: Tensor::random([b, 3, h, w], Distribution::Normal(0.0, 1.0), &ad),
        depth: Tensor::random([b, 1, h, w], Distribution::Normal(0.0, 1.0), &ad),
        labels: Tensor::<3, Int>::from_data(TensorData::new(labels, [b, h, w]), &ad),
    };
    let weights = vec![1.0f32; 4];
    let (settled, last) = plateau(|| {
        let loss = segmentation_loss(&net, seg.clone(), &weights, 0.0);
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        net = optim.step(1e-3, net.clone(), grads);
    });
    report.push(("RGB-D U-Net cpu_tiny 64x48 b2", settled, last));

    for (name, settled, last) in &report {
        println!(
            "{name}: resident {settled} kB after step {SETTLED}, {last} kB after step {STEPS}"
        );
    }
    for (name, settled, last) in report {
        assert!(
            last <= settled + ALLOWED_GROWTH_KB,
            "{name}: the resident size grew from {settled} kB after step {SETTLED} to {last} kB after step {STEPS}"
        );
    }
    // The trained model is read after the loop, so its last step's value is used.
    let _ = model.num_params();
}
