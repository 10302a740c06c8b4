//! Trains the UAV system's pose network (seed 000 §3.5: DenseFusion with the
//! ResNet-18-PPM-RRB colour stream, then its iterative refiner) from nothing
//! on the built-in synthetic data and evaluates it on held-out scenes.
//!
//! ```text
//! cargo run --release --example train_densefusion [-- --variant plain|rrb|both]
//! ```
//!
//! It writes a BOP dataset with three splits rendered from different seeds
//! (`train`, `val` for DenseFusion's schedule and the best epoch, `test`
//! held out), trains the CPU configuration (`DenseFusionRun::cpu_tiny`) on
//! flex, predicts the test split with the estimator alone ("per") and after
//! refinement ("iter"), and evaluates both with every pose metric, as
//! `posekit eval` does. `--variant both` trains the paper's RRB stream and
//! plain DenseFusion one after the other and prints them side by side.
//! Everything goes under `target/posekit-examples/densefusion/`, with a
//! Markdown report (`report.md`) that points to the plots.

use std::path::Path;
use std::time::Instant;

use posekit_data::bop::write_results_csv;
use posekit_data::synth::{SplitSpec, SynthConfig, write_splits};
use posekit_metrics::pose_eval::PoseMetricsConfig;
use posekit_metrics::report::PoseRow;
use posekit_models::ColorStreamVariant;
use posekit_train::Output;
use posekit_train::evaluate::evaluate_results;
use posekit_train::tasks::densefusion::{DenseFusionRun, TrainedDenseFusion};

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

/// The example's data: scenes and seed per split, 10 frames per scene.
const SPLITS: [SplitSpec<'static>; 3] = [
    SplitSpec {
        name: "train",
        scenes: 30,
        seed: 1,
    },
    SplitSpec {
        name: "val",
        scenes: 3,
        seed: 2,
    },
    SplitSpec {
        name: "test",
        scenes: 6,
        seed: 3,
    },
];

fn main() {
    posekit_nn::alloc::keep_freed_memory();
    if let Err(e) = run() {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn variants() -> Result<Vec<(&'static str, ColorStreamVariant)>, String> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let choice = match args.as_slice() {
        [] => "rrb",
        [flag, v] if flag == "--variant" => v.as_str(),
        _ => return Err("usage: train_densefusion [--variant rrb|plain|both]".into()),
    };
    let rrb = ("rrb", ColorStreamVariant::RrbFusion);
    let plain = ("plain", ColorStreamVariant::PlainDenseFusion);
    match choice {
        "rrb" => Ok(vec![rrb]),
        "plain" => Ok(vec![plain]),
        "both" => Ok(vec![rrb, plain]),
        other => Err(format!("--variant {other}: expected rrb, plain or both")),
    }
}

fn row(name: &str, r: &PoseRow) -> String {
    format!(
        "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.1} |",
        r.instances,
        r.auc_add_s,
        r.add_s_below_threshold,
        r.auc_add_or_add_s,
        r.add_or_add_s_below_diameter_fraction,
        r.median_add_s_m * 100.0
    )
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let variants = variants()?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/posekit-examples/densefusion");
    let data = root.join("data");
    let t0 = Instant::now();
    let base = SynthConfig {
        frames_per_scene: 10,
        ..SynthConfig::default()
    };
    for (split, w) in SPLITS.iter().zip(write_splits(&data, &base, &SPLITS)?) {
        eprintln!(
            "{}: {} frames, {} instances",
            split.name, w.frames, w.instances
        );
    }
    let device = burn::tensor::Device::flex();
    let mut table = vec![
        "| run | instances | ADD-S AUC | ADD-S < 2 cm | ADD(-S) AUC | ADD(-S) < 10% d | median ADD-S (cm) |".to_string(),
        "|---|---:|---:|---:|---:|---:|---:|".to_string(),
    ];
    for (name, variant) in variants {
        let run_dir = root.join(format!("run-{name}"));
        if run_dir.exists() {
            std::fs::remove_dir_all(&run_dir)?;
        }
        let mut config = DenseFusionRun::cpu_tiny();
        config.model.color.variant = variant;
        let t1 = Instant::now();
        let result = config.train(&data, &run_dir, false, Output::Auto)?;
        let train_s = t1.elapsed().as_secs_f64();
        let trained = TrainedDenseFusion::load(&run_dir, &device)?;
        let (per, iter) = trained.predict_split(&data, "test", &device)?;
        for (stage, results) in [("per", per), ("iter", iter)] {
            let csv = run_dir.join(format!("test-{stage}.csv"));
            write_results_csv(&results, &csv)?;
            let eval = evaluate_results(&data, "test", &csv, PoseMetricsConfig::default())?;
            eval.plot(&run_dir.join(format!("accuracy-{stage}.png")))?;
            table.push(row(&format!("{name} {stage}"), &eval.report.all));
        }
        eprintln!(
            "{name}: {} training and {} validation samples, {} epochs in {train_s:.0}s ({:.1}s per epoch); run directory {}",
            result.train_samples,
            result.valid_samples,
            result.state.epochs_done,
            train_s / result.state.epochs_done.max(1) as f64,
            run_dir.display()
        );
    }
    let total_s = t0.elapsed().as_secs_f64();
    let report = format!(
        "# DenseFusion on held-out synthetic scenes\n\n\
         `cargo run --release --example train_densefusion`: {} test frames of the built-in \
         generator's seven objects, all instances pooled; \"per\" is the estimator's most \
         confident hypothesis, \"iter\" after the refiner. Total time {total_s:.0} s.\n\n{}\n\n\
         Per run directory: `loss.png` (training loss and validation distance), \
         `accuracy-per.png` and `accuracy-iter.png` (accuracy vs. threshold), `test-*.csv` \
         (BOP results), `epochs.csv`, `config.json`.\n",
        SPLITS[2].scenes * 10,
        table.join("\n")
    );
    std::fs::write(root.join("report.md"), &report)?;
    println!("\n{}", table.join("\n"));
    println!(
        "\ntotal {total_s:.0}s; report: {}",
        root.join("report.md").display()
    );
    Ok(())
}
