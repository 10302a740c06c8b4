//! The hybrid three-stream network (the three-stream paper) on `flex`, per frame, beside
//! the paper's 80 ms segmentation + 12 ms pose and refinement (RTX 3090 Ti,
//! Table 6):
//!
//! - segmentation of one frame (batch 1) at the CPU configuration's input
//!   (`ThreeStreamSegRun::cpu_tiny`, 160×128), at the default run's
//!   (320×256) and with the full SegNet streams at the paper's 640×480;
//!   one training step of each run's batch;
//! - pose of one frame's objects: four objects (YCB-Video averages 4.47
//!   per frame) through the CBAM estimator, the most confident hypothesis
//!   and two refiner iterations, for the CPU configuration
//!   (`ThreeStreamPoseRun::cpu_tiny`: 48-pixel crops, 256/512 points) and
//!   the paper's (80-pixel crops, 1000 points, full widths); one training
//!   step of batch 8.
//!
//! Figures and context: `docs/benchmarks.md`. Run: `cargo bench -p
//! posekit-train --bench three_stream` (`--profile dev --workspace` reuses
//! the test build's dependencies).

use burn::module::Module;
use burn::optim::AdamConfig;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, Criterion, criterion_group};
use posekit_models::densefusion::{DensePoseModel, PoseBatch, best_hypotheses, object_indices};
use posekit_train::Stage;
use posekit_train::tasks::dense_pose::{DenseFusionBatch, densefusion_loss};
use posekit_train::tasks::segmentation::{SegBatch, SegmenterConfig, segmentation_loss};
use posekit_train::tasks::three_stream::{ThreeStreamPoseRun, ThreeStreamSegRun};

#[path = "common/select.rs"]
mod select;
#[path = "common/train_step.rs"]
mod train_step;
use select::selected;
use train_step::bench_train_step;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

const OBJECTS: usize = 7;

fn seg_batch(b: usize, [w, h]: [usize; 2], device: &Device) -> SegBatch {
    let labels: Vec<i64> = (0..b * h * w)
        .map(|i| ((i / 97) % (OBJECTS + 1)) as i64)
        .collect();
    SegBatch {
        rgb: Tensor::random([b, 3, h, w], Distribution::Normal(0.0, 1.0), device),
        depth: Tensor::random([b, 1, h, w], Distribution::Normal(0.0, 1.0), device),
        labels: Tensor::<3, Int>::from_data(TensorData::new(labels, [b, h, w]), device),
    }
}

fn segmentation(c: &mut Criterion) {
    let paper_full = {
        let mut r = ThreeStreamSegRun::default();
        r.input.width = 640;
        r.input.height = 480;
        r
    };
    for (name, run, train) in [
        ("cpu_tiny", ThreeStreamSegRun::cpu_tiny(), true),
        ("default", ThreeStreamSegRun::default(), true),
        ("paper", paper_full, false),
    ] {
        let size = [run.input.width, run.input.height];
        let group_name = format!("three_stream_seg_{name}_{}x{}_flex", size[0], size[1]);
        let mut group = c.benchmark_group(&group_name);
        select::configure(&mut group);
        let device = Device::flex();
        let config = run.model_config(OBJECTS).unwrap();
        if selected(&group_name, "segment_frame") {
            let model = config.build(&device).valid();
            let one = seg_batch(1, size, &device);
            group.bench_function("segment_frame", |bench| {
                bench.iter(|| {
                    model
                        .forward(one.rgb.clone(), one.depth.clone())
                        .argmax(1)
                        .into_data()
                })
            });
        }
        let step = format!("train_step_b{}", run.train.batch_size);
        if train && selected(&group_name, &step) {
            let ad = device.autodiff();
            let mut net = config.build(&ad).train();
            let mut optim = AdamConfig::new().init();
            let b = seg_batch(run.train.batch_size, size, &ad);
            let weights = vec![1.0f32; OBJECTS + 1];
            bench_train_step(&mut group, step, &mut net, &mut optim, 1e-4, |net| {
                segmentation_loss(net, b.clone(), &weights, 0.0)
            });
        }
        group.finish();
    }
}

fn pose_batch(run: &ThreeStreamPoseRun, b: usize, device: &Device) -> DenseFusionBatch {
    let s = run.crop.crop_size;
    // The paper's rule at its larger count (small boxes), so every sample
    // of the batch has it.
    let n = run.crop.adaptive_points.map_or(run.crop.num_points, |a| {
        a.small_box_points.max(a.large_box_points)
    });
    let m = run.crop.num_model_points;
    let cube =
        |n: usize| Tensor::<3>::random([b, n, 3], Distribution::Uniform(-0.05, 0.05), device);
    let centre = Tensor::<1>::from_floats([0.0, 0.0, 0.7], device).reshape([1, 1, 3]);
    let model_points = cube(m);
    let choose: Vec<i64> = (0..b * n).map(|i| ((i * 7919) % (s * s)) as i64).collect();
    let mask: Vec<f32> = (0..b * s * s)
        .map(|i| f32::from(u8::from((i % s) > s / 4 && (i % s) < 3 * s / 4)))
        .collect();
    DenseFusionBatch {
        image: Tensor::random([b, 3, s, s], Distribution::Normal(0.0, 1.0), device),
        mask: Some(Tensor::from_data(
            TensorData::new(mask, [b, 1, s, s]),
            device,
        )),
        points: cube(n) + centre.clone(),
        choose: Tensor::<2, Int>::from_data(TensorData::new(choose, [b, n]), device),
        obj: object_indices(&(0..b).map(|i| i % OBJECTS).collect::<Vec<_>>(), device),
        target: model_points.clone() + centre,
        model_points,
        symmetric: (0..b).map(|i| i % 2 == 0).collect(),
    }
}

fn pose(c: &mut Criterion) {
    let paper = {
        let mut r = ThreeStreamPoseRun::default();
        r.crop.crop_size = 80;
        r
    };
    for (name, run) in [
        ("cpu_tiny", ThreeStreamPoseRun::cpu_tiny()),
        ("paper", paper),
    ] {
        let group_name = format!("three_stream_pose_{name}_flex");
        let mut group = c.benchmark_group(&group_name);
        select::configure(&mut group);
        let device = Device::flex();
        let iterations = run.schedule.refine_iterations;
        let inference = format!("pose_4_objects_refined_x{iterations}");
        if selected(&group_name, &inference) {
            pose_inference(&mut group, inference, &run, &device);
        }
        if !selected(&group_name, "train_step_b8") {
            continue;
        }
        let ad = device.autodiff();
        let mut net = run.model.init(OBJECTS, &ad).unwrap().train();
        let mut optim = AdamConfig::new().init();
        let b = pose_batch(&run, 8, &ad);
        bench_train_step(
            &mut group,
            "train_step_b8",
            &mut net,
            &mut optim,
            1e-4,
            |net| densefusion_loss(net, b.clone(), &run.schedule, &Stage::default()),
        );
        group.finish();
    }
}

/// Four objects' poses from one frame with `run`'s network: the
/// estimator, the best hypothesis of each, and the refiner's iterations,
/// timed as `name` in `group`.
fn pose_inference(
    group: &mut BenchmarkGroup<'_, WallTime>,
    name: String,
    run: &ThreeStreamPoseRun,
    device: &Device,
) {
    let model = run.model.init(OBJECTS, device).unwrap().valid();
    let frame = pose_batch(run, 4, device);
    let iterations = run.schedule.refine_iterations;
    group.bench_function(name, |bench| {
        bench.iter(|| {
            let out = model.hypotheses(frame.input());
            let best = best_hypotheses(&out, frame.points.clone());
            model
                .refiner()
                .refine(
                    frame.points.clone(),
                    out.color_embedding,
                    frame.obj.clone(),
                    PoseBatch {
                        rotation: best.rotation,
                        translation: best.translation,
                    },
                    iterations,
                )
                .translation
                .into_data()
        })
    });
}

criterion_group! {
    name = benches;
    config = {
        posekit_nn::alloc::keep_freed_memory();
        Criterion::default()
    };
    targets = segmentation, pose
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
