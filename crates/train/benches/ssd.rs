//! SSD300 on `flex`: tiled detection of one 960×1280 frame (20 tiles of
//! 300×300, one batch; network, decoding, NMS and the seam merge) and one
//! training step (forward, multibox loss, backward, Adam; batch 8), for the
//! CPU configuration (`SsdRun::cpu_tiny`: width/8 with batch norm) and
//! torchvision's full-width SSD300. Untrained weights: the post-processing
//! then sees many low-score candidates, about as many as a trained network
//! sees at the default score threshold of 0.01.
//!
//! Figures in `docs/benchmarks.md`. Run:
//! `cargo bench -p posekit-train --bench ssd` (set `POSEKIT_BENCH_FULL=1`
//! for the full-width network, about a minute per sample).

use burn::module::Module;
use burn::optim::AdamConfig;
use burn::tensor::{Device, Distribution, Int, Tensor, TensorData};
use criterion::{Criterion, criterion_group};
use image::RgbImage;
use posekit_models::ssd::tiling::{TilingConfig, detect_tiled};
use posekit_models::ssd::{DetectionClasses, PostprocessConfig, SsdArch, Trained};
use posekit_nn::losses::MultiboxLossConfig;
use std::collections::BTreeMap;

#[path = "common/select.rs"]
mod select;
#[path = "common/train_step.rs"]
mod train_step;
use select::selected;
use train_step::bench_train_step;

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

const CLASSES: usize = 6;

fn frame() -> RgbImage {
    RgbImage::from_fn(1280, 960, |x, y| {
        image::Rgb([
            (x * 7 % 251) as u8,
            (y * 5 % 241) as u8,
            ((x + y) * 3 % 239) as u8,
        ])
    })
}

fn classes() -> DetectionClasses {
    DetectionClasses {
        class_of: (1..=CLASSES as u32)
            .map(|i| (i, i as usize))
            .collect::<BTreeMap<_, _>>(),
        names: (1..=CLASSES).map(|i| format!("object {i}")).collect(),
    }
}

fn bench_config(c: &mut Criterion, name: &str, arch: &SsdArch) {
    let device = Device::flex();
    let config = arch.model_config(CLASSES + 1).unwrap();
    let group = format!("ssd300_{name}");
    let mut g = c.benchmark_group(&group);
    select::configure(&mut g);
    if selected(&group, "tiled_detection_960x1280") {
        let det = Trained::new(
            config.init(&device),
            classes(),
            false,
            PostprocessConfig::default(),
            &device,
        )
        .unwrap();
        let image = frame();
        let tiling = TilingConfig::default();
        let tiles = detect_tiled(&det, &image, &tiling).unwrap().tiles.len();
        println!("{name}: a 1280×960 frame is {tiles} tiles of 300×300");
        g.bench_function("tiled_detection_960x1280", |b| {
            b.iter(|| {
                detect_tiled(&det, &image, &tiling)
                    .unwrap()
                    .detections
                    .len()
            })
        });
    }
    if !selected(&group, "train_step_batch8") {
        return;
    }

    let ad = device.clone().autodiff();
    let mut model = config.init(&ad);
    let mut optim = AdamConfig::new().init();
    let loss = MultiboxLossConfig::new().init();
    let images = Tensor::<4>::random([8, 3, 300, 300], Distribution::Default, &ad);
    let offsets = Tensor::<3>::random([8, 8732, 4], Distribution::Normal(0.0, 1.0), &ad);
    // One positive prior in 50, the rest background.
    let labels: Vec<i64> = (0..8 * 8732)
        .map(|i| if i % 50 == 0 { 2 } else { 0 })
        .collect();
    let labels = Tensor::<2, Int>::from_data(TensorData::new(labels, [8, 8732]), &ad);
    bench_train_step(
        &mut g,
        "train_step_batch8",
        &mut model,
        &mut optim,
        1e-4,
        |m| {
            let out = m.forward(images.clone());
            loss.forward(
                out.bbox_regression,
                out.cls_logits,
                offsets.clone(),
                labels.clone(),
            )
            .unwrap()
            .loss
        },
    );
    g.finish();
    let _ = model.num_params();
}

fn ssd(c: &mut Criterion) {
    bench_config(
        c,
        "cpu_tiny",
        &SsdArch {
            width_divisor: 8,
            batch_norm: true,
        },
    );
    if std::env::var_os("POSEKIT_BENCH_FULL").is_some() {
        bench_config(c, "full", &SsdArch::default());
    }
}

criterion_group! {
    name = benches;
    config = {
        posekit_nn::alloc::keep_freed_memory();
        Criterion::default()
    };
    targets = ssd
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
