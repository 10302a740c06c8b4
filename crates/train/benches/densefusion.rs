//! DenseFusion on `flex`: the estimator's forward pass, one refiner
//! iteration, and one training step (forward, backward, Adam) of the
//! estimator, for the CPU configuration (`DenseFusionRun::cpu_tiny`:
//! crops of 48 px, 256 points, 100 model points) and the paper's
//! (`DenseFusionRun::default`: output stride 8, crops of 80 px, 1000
//! points, 500 model points), batches of 8, half the samples symmetric
//! (ADD-S). The PyTorch figures for the same networks and shapes come from
//! `scripts/bench_torch_densefusion.py`; both are in `docs/benchmarks.md`.
//!
//! The measured figures, with the host and date, are in
//! `docs/benchmarks.md`.
//!
//! Run: `cargo bench -p posekit-train --bench densefusion` (`--profile dev
//! --workspace` reuses the test build's dependencies)

use burn::module::Module;
use burn::optim::AdamConfig;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use criterion::measurement::WallTime;
use criterion::{BenchmarkGroup, Criterion, criterion_group};
use posekit_models::densefusion::{PoseBatch, best_hypotheses, object_indices};
use posekit_train::Stage;
use posekit_train::tasks::dense_pose::{DenseFusionBatch, densefusion_loss};
use posekit_train::tasks::densefusion::DenseFusionRun;

#[path = "common/select.rs"]
mod select;
#[path = "common/train_step.rs"]
mod train_step;
use select::selected;
use train_step::bench_train_step;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

const BATCH: usize = 8;
const OBJECTS: usize = 7;

fn batch(run: &DenseFusionRun, device: &Device) -> DenseFusionBatch {
    let (s, n, m) = (
        run.crop.crop_size,
        run.crop.num_points,
        run.crop.num_model_points,
    );
    let image = Tensor::<4>::random([BATCH, 3, s, s], Distribution::Normal(0.0, 1.0), device);
    // Points in a 10 cm cube 0.7 m in front of the camera, model points in
    // a 10 cm cube about the origin, the target shifted by the cube's centre.
    let cube =
        |n: usize| Tensor::<3>::random([BATCH, n, 3], Distribution::Uniform(-0.05, 0.05), device);
    let centre = Tensor::<1>::from_floats([0.0, 0.0, 0.7], device).reshape([1, 1, 3]);
    let model_points = cube(m);
    let choose: Vec<i64> = (0..BATCH * n)
        .map(|i| ((i * 7919) % (s * s)) as i64)
        .collect();
    DenseFusionBatch {
        image,
        mask: None,
        points: cube(n) + centre.clone(),
        choose: Tensor::<2, Int>::from_data(TensorData::new(choose, [BATCH, n]), device),
        obj: object_indices(&(0..BATCH).map(|i| i % OBJECTS).collect::<Vec<_>>(), device),
        target: model_points.clone() + centre,
        model_points,
        symmetric: (0..BATCH).map(|i| i % 2 == 0).collect(),
    }
}

fn densefusion(c: &mut Criterion) {
    for (name, run) in [
        ("cpu_tiny", DenseFusionRun::cpu_tiny()),
        ("paper", DenseFusionRun::default()),
    ] {
        let name = format!("densefusion_{name}_b{BATCH}_flex");
        let mut group = c.benchmark_group(&name);
        select::configure(&mut group);
        let device = Device::flex();
        if selected(&name, "estimator_forward") || selected(&name, "refiner_iteration") {
            inference(&mut group, &run, &device);
        }
        if selected(&name, "train_step") {
            let ad = device.autodiff();
            let mut trained = run.model.init(OBJECTS, &ad).train();
            let mut optim = AdamConfig::new().init();
            let b_ad = batch(&run, &ad);
            bench_train_step(
                &mut group,
                "train_step",
                &mut trained,
                &mut optim,
                1e-4,
                |m| densefusion_loss(m, b_ad.clone(), &run.schedule, &Stage::default()),
            );
        }
        group.finish();
    }
}

/// The estimator's forward pass and one refiner iteration of `run`'s
/// network, as `estimator_forward` and `refiner_iteration` in `group`.
fn inference(group: &mut BenchmarkGroup<'_, WallTime>, run: &DenseFusionRun, device: &Device) {
    let model = run.model.init(OBJECTS, device);
    let b = batch(run, device);
    group.bench_function("estimator_forward", |bench| {
        bench.iter(|| {
            let out = model.estimator.forward(
                b.image.clone(),
                b.points.clone(),
                b.choose.clone(),
                b.obj.clone(),
            );
            best_hypotheses(&out, b.points.clone())
                .translation
                .into_data()
        })
    });
    let out = model.estimator.forward(
        b.image.clone(),
        b.points.clone(),
        b.choose.clone(),
        b.obj.clone(),
    );
    let start = best_hypotheses(&out, b.points.clone());
    let start = PoseBatch {
        rotation: start.rotation,
        translation: start.translation,
    };
    group.bench_function("refiner_iteration", |bench| {
        bench.iter(|| {
            model
                .refiner
                .refine(
                    b.points.clone(),
                    out.color_embedding.clone(),
                    b.obj.clone(),
                    start.clone(),
                    1,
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
    targets = densefusion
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
