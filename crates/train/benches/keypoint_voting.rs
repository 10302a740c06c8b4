//! The keypoint-voting network (the keypoint-voting paper) on `flex`: the forward pass at
//! 480×640 for the paper's design (ResNet-50 v2 feature pyramid, widths
//! 256) and PVNet's ResNet-18 design, one object class as in the paper's
//! per-object LINEMOD models; one training step (forward, backward, Adam)
//! of `KeypointVotingRun::cpu_tiny` (160×128, batch 8, seven classes) and
//! of the paper's sizes (one class, widths 256, 640×480, batch 1); and
//! the inference after the network for one object: RANSAC voting for 8
//! keypoints over 10k mask pixels (30 % random directions) and EPnP.
//! OpenCV's EPnP on the same correspondences comes from
//! `scripts/bench_opencv_pnp.py`; the figures are in docs/benchmarks.md.
//!
//! Run: `cargo bench -p posekit-train --bench keypoint_voting`
//! (`--profile dev --workspace` reuses the test build's dependencies).

use burn::module::Module;
use burn::optim::AdamConfig;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use criterion::{Criterion, criterion_group};
use nalgebra::{Point2, Point3, Vector3};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::{Intrinsics, Pose};
use posekit_models::{KeypointBackbone, KeypointVotingConfig};
use posekit_train::tasks::keypoint_voting::{
    HostOutput, KeypointBatch, KeypointInference, KeypointVotingRun, estimate_poses, keypoint_loss,
};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use std::hint::black_box;

#[path = "common/select.rs"]
mod select;
#[path = "common/train_step.rs"]
mod train_step;
use select::selected;
use train_step::bench_train_step;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

const KEYPOINTS: usize = 8;

fn forward(c: &mut Criterion) {
    let mut group = c.benchmark_group("keypoint_voting_forward_480x640_flex");
    select::configure(&mut group);
    let device = Device::flex();
    let x = Tensor::<4>::random([1, 3, 480, 640], Distribution::Normal(0.0, 1.0), &device);
    for (name, backbone) in [
        ("resnet50v2_pyramid", KeypointBackbone::ResNet50V2Pyramid),
        ("pvnet_resnet18", KeypointBackbone::PvnetResNet18),
    ] {
        if !selected("keypoint_voting_forward_480x640_flex", name) {
            continue;
        }
        let model = KeypointVotingConfig::new(1)
            .with_backbone(backbone)
            .init(&device);
        group.bench_function(name, |b| {
            b.iter(|| model.forward(x.clone()).vectors.into_data())
        });
    }
    group.finish();
}

/// A batch of `cpu_tiny`'s shape: random images, a random class per pixel
/// (one in four an object), random unit directions and keypoints.
fn tiny_batch(classes: usize, [b, h, w]: [usize; 3], device: &Device) -> KeypointBatch {
    let mut rng = StdRng::seed_from_u64(3);
    let plane = h * w;
    let k2 = 2 * KEYPOINTS;
    let labels: Vec<i64> = (0..b * plane)
        .map(|_| {
            if rng.random::<f64>() < 0.25 {
                rng.random_range(1..=classes as i64)
            } else {
                0
            }
        })
        .collect();
    let mut channels = vec![0i64; b * k2 * plane];
    let mut directions = vec![0f32; b * k2 * plane];
    let mut keypoints = vec![0f32; b * k2 * plane];
    for n in 0..b {
        for q in 0..plane {
            let class = labels[n * plane + q];
            if class == 0 {
                continue;
            }
            for j in 0..KEYPOINTS {
                let a: f32 = rng.random_range(0.0..std::f32::consts::TAU);
                for (c, d) in [a.cos(), a.sin()].into_iter().enumerate() {
                    let at = (n * k2 + 2 * j + c) * plane + q;
                    channels[at] = (class - 1) * k2 as i64 + (2 * j + c) as i64;
                    directions[at] = d;
                    keypoints[at] = rng.random_range(0.0..w as f32);
                }
            }
        }
    }
    let mask: Vec<f32> = labels.iter().map(|&l| f32::from(l > 0)).collect();
    let t4 = |v: Vec<f32>, c| Tensor::<4>::from_data(TensorData::new(v, [b, c, h, w]), device);
    KeypointBatch {
        rgb: Tensor::random([b, 3, h, w], Distribution::Normal(0.0, 1.0), device),
        labels: Tensor::<3, Int>::from_data(TensorData::new(labels, [b, h, w]), device),
        channels: Tensor::<4, Int>::from_data(TensorData::new(channels, [b, k2, h, w]), device),
        mask: t4(mask, 1),
        directions: t4(directions, k2),
        keypoints: t4(keypoints, k2),
    }
}

/// One training step (forward, loss, backward, Adam) of `run`'s network
/// for `classes` objects on a random batch of `batch` frames at `run`'s
/// input size, timed as `group/train_step`.
fn bench_step(
    c: &mut Criterion,
    group: &str,
    run: &KeypointVotingRun,
    classes: usize,
    batch: usize,
) {
    if !selected(group, "train_step") {
        return;
    }
    let mut group = c.benchmark_group(group);
    select::configure(&mut group);
    let ad = Device::flex().autodiff();
    let config = KeypointVotingConfig {
        num_objects: classes,
        ..run.model.clone()
    };
    let mut model = config.init(&ad).train();
    let mut optim = AdamConfig::new().init();
    let data = tiny_batch(classes, [batch, run.input.height, run.input.width], &ad);
    bench_train_step(
        &mut group,
        "train_step",
        &mut model,
        &mut optim,
        1e-3,
        |m| keypoint_loss(m, data.clone(), &run.loss, 1e-3, &[]).total,
    );
    group.finish();
}

fn train_step(c: &mut Criterion) {
    let tiny = KeypointVotingRun::cpu_tiny();
    bench_step(
        c,
        "keypoint_voting_cpu_tiny_b8_flex",
        &tiny,
        7,
        tiny.train.batch_size,
    );
    // The paper's sizes: one object (a model per object, as on LINEMOD),
    // widths 256, 640×480, batch 1 (the paper's batch is not stated; a
    // step of batch B costs about B times this one).
    bench_step(
        c,
        "keypoint_voting_paper_640x480_b1_flex",
        &KeypointVotingRun::default(),
        1,
        1,
    );
}

/// One object's network output at 640×480: a 100×100 square of the class,
/// its keypoints' directions exact but for 30 % random ones.
fn one_object(rng: &mut StdRng) -> (HostOutput, Vec<Point3<f64>>, Intrinsics) {
    let (w, h) = (640usize, 480usize);
    let plane = w * h;
    let k = Intrinsics::new(572.4114, 573.57043, 325.2611, 242.04899).expect("valid intrinsics");
    let pose = Pose::new(random_rotation(rng), Vector3::new(0.02, -0.03, 0.8));
    let kps3: Vec<Point3<f64>> = (0..KEYPOINTS)
        .map(|_| {
            Point3::new(
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
                rng.random_range(-0.1..0.1),
            )
        })
        .collect();
    let kps2 = k
        .project_points(&pose.transform_points(&kps3))
        .expect("the points lie in front of the camera");
    let mut seg = vec![0f32; 2 * plane];
    let mut vectors = vec![0f32; 2 * KEYPOINTS * plane];
    let (x0, y0) = (270usize, 190usize);
    for y in y0..y0 + 100 {
        for x in x0..x0 + 100 {
            let q = y * w + x;
            seg[plane + q] = 1.0;
            for (j, kp) in kps2.iter().enumerate() {
                let d = if rng.random::<f64>() < 0.3 {
                    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    Point2::new(a.cos(), a.sin()).coords
                } else {
                    (kp - Point2::new(x as f64, y as f64)).normalize()
                };
                vectors[2 * j * plane + q] = d.x as f32;
                vectors[(2 * j + 1) * plane + q] = d.y as f32;
            }
        }
    }
    (
        HostOutput {
            size: [w, h],
            seg,
            vectors,
        },
        kps3,
        k,
    )
}

fn pose(c: &mut Criterion) {
    let mut rng = StdRng::seed_from_u64(1);
    let (out, kps3, k) = one_object(&mut rng);
    let keypoints = [kps3];
    let config = KeypointInference::default();
    let mut group = c.benchmark_group("keypoint_voting_pose");
    group.bench_function("vote_8_keypoints_10k_pixels_epnp", |b| {
        let mut r = StdRng::seed_from_u64(2);
        b.iter(|| {
            let found = estimate_poses(black_box(&out), &keypoints, &k, &config, &mut r);
            assert!(found[0].is_ok(), "the exact field gives a pose");
            found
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
    targets = pose, forward, train_step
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
