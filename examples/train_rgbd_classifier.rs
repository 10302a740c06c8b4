//! Trains the two-branch RGB-D classifier (the UAV-system paper) from nothing on
//! the built-in synthetic data and reports its accuracy on held-out scenes.
//!
//! ```text
//! cargo run --release --example train_rgbd_classifier
//! ```
//!
//! It writes a BOP dataset with three splits rendered from different seeds
//! (`train`, `val` for picking the best epoch, `test` held out), trains on
//! flex into a run directory, and evaluates the best checkpoint on `test`:
//! overall accuracy, per class, and on the mug/cup pair (same checker
//! texture, the cup lacks the handle). A mug seen with its handle hidden
//! shows exactly what the cup shows, so such views are labelled cup, the
//! paper's view classes ("cup" and "back of cup", the UAV-system paper); the
//! example reports how many. Everything goes under
//! `target/posekit-examples/rgbd-classifier/`.
//!
//! The same run from the command line:
//!
//! ```text
//! posekit synth --out DATA --split train --scenes 120 --frames-per-scene 10 --seed 1
//! posekit synth --out DATA --split val   --scenes 4  --frames-per-scene 10 --seed 2
//! posekit synth --out DATA --split test  --scenes 12 --frames-per-scene 10 --seed 3
//! posekit train rgbd-classifier --data DATA --out RUN
//! posekit eval-classifier --run RUN --data DATA --split test
//! ```

mod common;

use std::time::Instant;

use posekit_data::synth::{SplitSpec, SynthConfig};
use posekit_metrics::HeadlineReport;
use posekit_train::Output;
use posekit_train::tasks::common::class_names;
use posekit_train::tasks::rgbd_classifier::{RgbdClassifierRun, TrainedClassifier};

/// The example's data: scenes and seed per split, 10 frames per scene.
const SPLITS: [SplitSpec<'static>; 3] = common::splits([120, 4, 12], 1);

fn main() {
    common::main(run);
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let root = common::output_dir("rgbd-classifier");
    let data = root.join("data");
    let run_dir = root.join("run");
    let t0 = Instant::now();
    let base = SynthConfig {
        frames_per_scene: 10,
        ..SynthConfig::default()
    };
    common::write_data(&data, &base, &SPLITS)?;
    common::fresh_dir(&run_dir)?;
    let t1 = Instant::now();
    let result = RgbdClassifierRun::default().train(&data, &run_dir, false, Output::Auto)?;
    let train_s = t1.elapsed().as_secs_f64();

    let device = burn::tensor::Device::flex();
    let trained = TrainedClassifier::load(&run_dir, &device)?;
    let crops = trained.crops(&data, "test")?;
    let report = trained.evaluate(&crops, &device)?;
    let names = class_names(&data, &trained.net.class_ids)?;
    println!(
        "\nRGB-D classifier: {} training crops ({} hidden-handle mug views labelled cup), {} validation crops; data {:.0}s, training {:.0}s, total {:.0}s\n",
        result.train_samples,
        result.train_relabelled,
        result.valid_samples,
        t1.duration_since(t0).as_secs_f64(),
        train_s,
        t0.elapsed().as_secs_f64()
    );
    print!("{}", report.to_markdown(&names));
    let class = |name: &str| names.iter().position(|n| n == name);
    let (Some(mug), Some(cup)) = (class("mug"), class("cup")) else {
        return Err("the synthetic data has no mug and cup classes".into());
    };
    println!(
        "\nmug + cup (same texture): {} crops ({} mug views hide the handle and count as cup), {:.1}% correct",
        report.confusion[mug].iter().sum::<usize>() + report.confusion[cup].iter().sum::<usize>(),
        crops.relabelled,
        report.accuracy_over(&[mug, cup]) * 100.0
    );
    println!(
        "mug→cup {}, cup→mug {} (test confusions); run directory {}",
        report.confusion[mug][cup],
        report.confusion[cup][mug],
        run_dir.display()
    );
    let mut headline = HeadlineReport::new("train_rgbd_classifier");
    headline.seconds = t0.elapsed().as_secs_f64();
    headline
        .set("accuracy", 100.0 * report.accuracy)
        .set("pair_accuracy", 100.0 * report.accuracy_over(&[mug, cup]))
        .set("test_crops", crops.samples.len() as f64);
    for (name, acc) in names.iter().zip(&report.per_class) {
        headline.set(format!("{name}.accuracy"), 100.0 * acc);
    }
    headline.write(&root.join("report.json"))?;
    Ok(())
}
