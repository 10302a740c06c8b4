//! DenseFusion's training step with posekit's flex kernels against the same
//! step with burn's (`with_conv_kernels`): the loss, the gradients of a
//! parameter in each part of the network, the running statistics that the
//! step leaves, and the evaluation-mode outputs afterwards must agree. The
//! kernels have tests of their own, one by one; this one asks whether the
//! whole network, as the example trains it, computes the same thing. In a
//! test binary of its own: the allocator below is process-wide.
//!
//! The binary's allocator fills every fresh allocation with `0xFF` bytes
//! (NaN as `f32`), as memory reused from freed buffers may hold anything:
//! a kernel that reads an element it never wrote (a buffer taken without
//! clearing) turns the result into NaN here instead of passing on zeroed
//! pages.

use std::alloc::{GlobalAlloc, Layout, System};

/// [`System`], with every allocation but the zeroed ones filled with
/// `0xFF`.
struct Poisoned;

// SAFETY: delegates to `System`; the fill writes only inside the block
// just allocated.
unsafe impl GlobalAlloc for Poisoned {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            unsafe { p.write_bytes(0xFF, layout.size()) };
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        unsafe { System.alloc_zeroed(layout) }
    }
}

#[global_allocator]
static ALLOC: Poisoned = Poisoned;

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_nn::ops::{ConvKernels, with_conv_kernels};
use posekit_train::Stage;
use posekit_train::tasks::dense_pose::{DenseFusionBatch, DenseFusionSchedule, densefusion_loss};
use posekit_train::tasks::densefusion::DenseFusionRun;
use rand::rngs::StdRng;
use rand::{RngExt, SeedableRng};

const B: usize = 2;
const N: usize = 64;
const M: usize = 40;

fn batch(device: &Device, crop: usize, rng: &mut StdRng) -> DenseFusionBatch {
    let uniform = |rng: &mut StdRng, n: usize, lo: f32, hi: f32| -> Vec<f32> {
        (0..n).map(|_| rng.random_range(lo..hi)).collect()
    };
    let image = uniform(rng, B * 3 * crop * crop, -2.0, 2.0);
    let mut points = Vec::new();
    for _ in 0..B * N {
        points.extend([
            rng.random_range(-0.05..0.05f32),
            rng.random_range(-0.05..0.05f32),
            rng.random_range(0.6..0.8f32),
        ]);
    }
    let choose: Vec<i64> = (0..B * N)
        .map(|_| rng.random_range(0..(crop * crop) as i64))
        .collect();
    let model_points = uniform(rng, B * M * 3, -0.05, 0.05);
    let target: Vec<f32> = model_points
        .chunks(3)
        .map(|p| [p[1], -p[0], p[2] + 0.7])
        .flat_map(|p| p.into_iter())
        .collect();
    let t3 = |v: Vec<f32>, n: usize| Tensor::<3>::from_data(TensorData::new(v, [B, n, 3]), device);
    DenseFusionBatch {
        image: Tensor::from_data(TensorData::new(image, [B, 3, crop, crop]), device),
        mask: None,
        points: t3(points, N),
        choose: Tensor::<2, Int>::from_data(TensorData::new(choose, [B, N]), device),
        obj: Tensor::<1, Int>::from_data(TensorData::new(vec![0i64, 2], [B]), device),
        model_points: t3(model_points, M),
        target: t3(target, M),
        symmetric: vec![false, true],
    }
}

/// What one training step of `kernels` computes: the loss, the selected
/// gradients, the running statistics after the step and the evaluation
/// outputs of the updated statistics.
fn step(kernels: ConvKernels, seed: u64) -> Vec<(String, Vec<f32>)> {
    with_conv_kernels(kernels, || step_on_current_kernels(seed))
}

fn step_on_current_kernels(seed: u64) -> Vec<(String, Vec<f32>)> {
    let run = DenseFusionRun::cpu_tiny();
    let device = Device::flex();
    // The same weights for both kernel choices: one seed.
    device.seed(seed);
    let model = run.model.init(3, &device);
    let ad = device.clone().autodiff();
    let model = model.fork(&ad).train();
    let mut rng = StdRng::seed_from_u64(5);
    let b = batch(&ad, run.crop.crop_size, &mut rng);
    // The same dropout masks for both.
    ad.seed(3);
    let loss = densefusion_loss(
        &model,
        b,
        &DenseFusionSchedule::default(),
        &Stage::default(),
    );
    let grads = loss.backward();
    let v = |t: Tensor<1>| {
        t.into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()
    };
    let est = &model.estimator;
    let feats = est
        .cnn
        .feats
        .as_ref()
        .expect("the RRB stream runs on torchvision's ResNet");
    let mut out = vec![("loss".to_string(), v(loss.clone().inner()))];
    let grad = |name: &str, g: Option<Tensor<4>>| (name.to_string(), v(g.unwrap().flatten(0, 3)));
    out.push(grad("conv1", feats.conv1.weight.grad(&grads)));
    out.push(grad(
        "layer2.0.conv2",
        feats.layer2[0].conv2.weight.grad(&grads),
    ));
    out.push(grad(
        "layer4.0.conv1",
        feats.layer4[0].conv1.weight.grad(&grads),
    ));
    let grad3 = |name: &str, g: Option<Tensor<3>>| (name.to_string(), v(g.unwrap().flatten(0, 2)));
    out.push(grad3("conv4_r", est.conv4_r.weight.grad(&grads)));
    out.push(grad3("conv4_c", est.conv4_c.weight.grad(&grads)));
    out.push(grad3("feat.conv1", est.feat.conv1.weight.grad(&grads)));
    out.push(("bn1.gamma".into(), v(feats.bn1.gamma.grad(&grads).unwrap())));
    // The running statistics the step left, and what evaluation mode then
    // computes with them.
    let valid = model.valid();
    let f = valid
        .estimator
        .cnn
        .feats
        .as_ref()
        .expect("the RRB stream runs on torchvision's ResNet");
    out.push(("bn1.running_mean".into(), v(f.bn1.running_mean.value())));
    out.push(("bn1.running_var".into(), v(f.bn1.running_var.value())));
    out.push((
        "layer3.1.bn2.running_var".into(),
        v(f.layer3[1].bn2.running_var.value()),
    ));
    let mut rng = StdRng::seed_from_u64(5);
    let b = batch(&device, run.crop.crop_size, &mut rng);
    let eval = valid.estimator.forward(b.image, b.points, b.choose, b.obj);
    out.push(("eval.rotation".into(), v(eval.rotation_quat.flatten(0, 2))));
    out.push(("eval.confidence".into(), v(eval.confidence.flatten(0, 1))));
    out.push((
        "eval.embedding".into(),
        v(eval.color_embedding.flatten(0, 2)),
    ));
    out
}

#[test]
fn a_densefusion_training_step_is_the_same_on_posekits_and_burns_kernels() {
    for seed in [11, 12, 13] {
        compare(seed);
    }
}

fn compare(seed: u64) {
    let ours = step(ConvKernels::Posekit, seed);
    let theirs = step(ConvKernels::Burn, seed);
    for ((name, a), (_, b)) in ours.iter().zip(&theirs) {
        assert_eq!(a.len(), b.len(), "{name}");
        let scale = b.iter().fold(0f32, |m, x| m.max(x.abs())).max(1e-12);
        let worst = a
            .iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0f32, f32::max);
        eprintln!(
            "seed {seed}, {name}: {} values, largest |a - b| / max |b| = {:.2e}",
            a.len(),
            worst / scale
        );
        assert!(
            a.iter().chain(b).all(|x| x.is_finite()),
            "seed {seed}, {name}: a non-finite value (an element read before it was written?)"
        );
        assert!(
            worst <= 1e-3 * scale,
            "seed {seed}, {name}: posekit's kernels differ from burn's by {worst:e} (largest value {scale:e})"
        );
    }
}
