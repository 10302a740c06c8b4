//! The centre-voting network (the centre-voting paper) on `flex`: the forward pass at
//! 480×640 (padded to 512×640 inside) for the CPU configuration (B0,
//! BiFPN 64 × 3) and the paper's (B4, BiFPN 224 × 7), eight object
//! classes; and the voting layer after the network for one 640×480 image
//! with 8 objects (60×60 px each, 30 % random directions and
//! quaternions): per class, centre RANSAC with sequential instance
//! separation, the mean inlier depth, and weighted quaternion RANSAC; and
//! one training step (forward, loss, backward, SGD with momentum) of
//! `CenterVotingRun::cpu_tiny` (160×128, batch 8, seven classes) and of
//! the paper's sizes (B4, 640×480, batch 1) on generated frames, with the
//! default shape-match loss and with QLoss.
//! `scripts/bench_torch_center_voting.py` times the forward passes and
//! the QLoss step in PyTorch; the figures are in docs/benchmarks.md.
//!
//! Run: `cargo bench -p posekit-train --bench center_voting`
//! (`--profile dev --workspace` reuses the test build's dependencies).

use burn::module::Module;
use burn::tensor::{Device, Distribution, Tensor};
use criterion::{Criterion, criterion_group};
use nalgebra::{Point2, Point3, Vector2, Vector3};
use posekit_data::bop::BopDataset;
use posekit_data::synth::{SplitSpec, SynthConfig, write_splits};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::{Intrinsics, Pose};
use posekit_models::{CenterHeadLayout, CenterVotingConfig};
use posekit_nn::backbones::EfficientNetVariant;
use posekit_train::tasks::center_voting::{
    CenterDataset, CenterHostOutput, CenterInference, CenterLossConfig, CenterVotingRun,
    RotationLoss, center_loss, estimate_instances, make_batch,
};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use std::hint::black_box;

#[path = "common/select.rs"]
mod select;
#[path = "common/train_step.rs"]
mod train_step;
use select::{group_selected, selected};
use train_step::bench_train_step;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

const OBJECTS: usize = 8;

fn forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("center_voting_forward_480x640_flex");
    select::configure(&mut group);
    let device = Device::flex();
    let x = Tensor::<4>::random([1, 3, 480, 640], Distribution::Normal(0.0, 1.0), &device);
    for (name, variant) in [
        ("b0", EfficientNetVariant::B0),
        ("b4", EfficientNetVariant::B4),
    ] {
        if !selected("center_voting_forward_480x640_flex", name) {
            continue;
        }
        let model = CenterVotingConfig::new(OBJECTS)
            .with_variant(variant)
            .init(&device);
        group.bench_function(name, |b| {
            b.iter(|| model.forward(x.clone()).quaternions.into_data())
        });
    }
    group.finish();
}

/// Eight objects of eight classes on a 4 × 2 grid of 60×60 squares.
fn eight_objects(rng: &mut StdRng) -> (CenterHostOutput, Intrinsics) {
    let (w, h) = (640usize, 480usize);
    let plane = w * h;
    let k = Intrinsics::new(572.4114, 573.57043, 325.2611, 242.04899).expect("valid intrinsics");
    let mut seg = vec![0f32; (OBJECTS + 1) * plane];
    seg[..plane].fill(5.0);
    let mut directions = vec![0f32; 2 * OBJECTS * plane];
    let mut depth = vec![0f32; OBJECTS * plane];
    let mut quaternions = vec![0f32; 4 * OBJECTS * plane];
    for c in 0..OBJECTS {
        let (x0, y0) = (60 + 140 * (c % 4), 90 + 200 * (c / 4));
        let (cx, cy) = (x0 as f64 + 30.0, y0 as f64 + 30.0);
        let z = 0.7;
        let t = k.back_project(&Point2::new(cx, cy), z).coords;
        let quat = Pose::new(random_rotation(rng), t).quat();
        let centre = k
            .project(&Point3::from(Vector3::from(t)))
            .expect("in front of the camera");
        for y in y0..y0 + 60 {
            for x in x0..x0 + 60 {
                let q = y * w + x;
                seg[q] = 0.0;
                seg[(c + 1) * plane + q] = 5.0;
                let outlier = rng.random::<f64>() < 0.3;
                let d = if outlier {
                    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    Vector2::new(a.cos(), a.sin())
                } else {
                    (centre - Point2::new(x as f64, y as f64)).normalize()
                };
                directions[2 * c * plane + q] = d.x as f32;
                directions[(2 * c + 1) * plane + q] = d.y as f32;
                depth[c * plane + q] = z as f32;
                let qq = if outlier {
                    Pose::new(random_rotation(rng), Vector3::zeros()).quat()
                } else {
                    quat
                };
                for j in 0..4 {
                    quaternions[(4 * c + j) * plane + q] = qq[j] as f32;
                }
            }
        }
    }
    (
        CenterHostOutput {
            size: [w, h],
            seg,
            directions,
            depth,
            quaternions,
            layout: CenterHeadLayout::ClassSpecific,
        },
        k,
    )
}

fn voting(c: &mut Criterion) {
    if !group_selected("center_voting_layer") {
        return;
    }
    let mut rng = StdRng::seed_from_u64(1);
    let (out, k) = eight_objects(&mut rng);
    let config = CenterInference::default();
    let mut group = c.benchmark_group("center_voting_layer");
    group.bench_function("8_objects_640x480", |b| {
        let mut r = StdRng::seed_from_u64(2);
        b.iter(|| {
            let found = estimate_instances(black_box(&out), &k, &config, &mut r)
                .expect("the outputs' planes fit");
            assert_eq!(found.len(), OBJECTS, "every object is found once");
            found
        })
    });
    group.finish();
}

/// One training step of `run` (forward, loss, backward, its optimiser) on
/// the first `run.train.batch_size` generated frames of `data`, timed as
/// `group/name_*` for the shape-match loss and QLoss.
fn bench_steps(c: &mut Criterion, group: &str, run: &CenterVotingRun, data: &CenterDataset) {
    let group_name = group;
    let ad = Device::flex().autodiff();
    let config = posekit_models::CenterVotingConfig {
        num_objects: data.class_ids.len(),
        ..run.model.clone()
    };
    let indices: Vec<usize> = (0..run.train.batch_size).collect();
    let mut rng = StdRng::seed_from_u64(4);
    let batch = make_batch(data, &indices, config.head_layout, None, &mut rng, &ad);
    let weights = vec![1.0f32; data.class_ids.len() + 1];
    let mut group = c.benchmark_group(group);
    select::configure(&mut group);
    for (name, rotation) in [
        ("train_step_shape_match", RotationLoss::ShapeMatch),
        ("train_step_qloss", RotationLoss::QLoss),
    ] {
        if !selected(group_name, name) {
            continue;
        }
        let loss_config = CenterLossConfig {
            rotation,
            ..run.loss
        };
        let mut model = config.init(&ad).train();
        let mut optim = run.train.optimizer.init(0.0, None);
        let lr = run.train.learning_rate;
        bench_train_step(&mut group, name, &mut model, &mut optim, lr, |m| {
            center_loss(
                m.forward(batch.rgb.clone()),
                batch.targets.clone(),
                &loss_config,
                &weights,
            )
            .expect("the batch fits the network")
            .total
        });
    }
    group.finish();
}

fn train_step(c: &mut Criterion) {
    let (tiny_group, paper_group) = (
        "center_voting_cpu_tiny_b8_flex",
        "center_voting_paper_640x480_b1_flex",
    );
    if !group_selected(tiny_group) && !group_selected(paper_group) {
        return;
    }
    let tiny = CenterVotingRun::cpu_tiny();
    let dir = tempfile::tempdir().expect("a temporary directory");
    let base = SynthConfig {
        frames_per_scene: 4,
        ..SynthConfig::default()
    };
    let split = SplitSpec {
        name: "train",
        scenes: 2,
        seed: 41,
    };
    write_splits(dir.path(), &base, &[split]).expect("the generator writes its frames");
    let class_ids = BopDataset::open(dir.path())
        .expect("the generated dataset opens")
        .object_ids();
    let load = |run: &CenterVotingRun| {
        CenterDataset::from_bop(dir.path(), "train", &class_ids, &run.input, run.loss_points)
            .expect("the generated frames load")
    };
    if group_selected(tiny_group) {
        bench_steps(c, tiny_group, &tiny, &load(&tiny));
    }
    // The paper's sizes: B4, BiFPN 224 × 7, decoder 256 → 128, 640×480
    // (padded to 640×512), 500 loss points; batch 1 (the paper's batch is
    // not stated; a step of batch B costs about B times this one).
    let mut paper = CenterVotingRun::default();
    paper.train.batch_size = 1;
    if group_selected(paper_group) {
        bench_steps(c, paper_group, &paper, &load(&paper));
    }
}

criterion_group! {
    name = benches;
    config = {
        posekit_nn::alloc::keep_freed_memory();
        Criterion::default()
    };
    targets = voting, forward, train_step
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
