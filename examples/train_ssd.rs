//! Trains SSD300 (the UAV-system paper) from nothing on the built-in synthetic
//! data, reports AP@0.5 on held-out scenes, and checks tiled detection of
//! 960×1280 frames against detecting each object in a crop of its own.
//!
//! ```text
//! cargo run --release --example train_ssd
//! ```
//!
//! Data: `train` is 640×480 frames (training takes a random 300×300 window
//! of each per batch, at the frame's scale, as the UAV system's tiles);
//! `val` (best epoch) and `test` (held out) are 300×300 frames, one tile
//! each. Objects stand 0.4–1.6 m from the camera, 25–150 px across; AP
//! counts the objects covering at least 2 % of a tile (smaller ones are
//! "difficult"). The mug and the cup (one texture) are one detection class:
//! the system's RGB-D classifier tells them apart. The run is
//! [`SsdRun::cpu_tiny`]: SSD300 at width/8 with batch norm.
//!
//! Then four 1280×960 frames with 8–12 objects each (0.5–1.2 m) are
//! detected tile by tile (20 tiles), and each object also alone in a
//! 300×300 crop centred on it ([`check_tiled`]). The report gives the share
//! of the objects found alone that the tiled pass finds, and the objects
//! that the tiled pass reports more often than the crop alone (seam
//! duplicates). Everything goes
//! under `target/posekit-examples/ssd/` (`report.md`).
//!
//! The same training from the command line:
//!
//! ```text
//! posekit train ssd300 --data DATA --out RUN
//! posekit predict ssd300 --run RUN --data DATA --split test --out detections.json
//! ```

mod common;

use std::fmt::Write as _;
use std::time::Instant;

use posekit_data::synth::{SplitSpec, SynthConfig, SyntheticGenerator, write_splits};
use posekit_geometry::Intrinsics;
use posekit_metrics::HeadlineReport;
use posekit_models::ssd::tiling::{TiledCheck, TilingConfig, check_tiled};
use posekit_train::Output;
use posekit_train::tasks::ssd::{SsdRun, TrainedSsd};

const TRAIN: [SplitSpec<'static>; 1] = [SplitSpec {
    name: "train",
    scenes: 100,
    seed: 1,
}];
const HELD_OUT: [SplitSpec<'static>; 2] = [
    SplitSpec {
        name: "val",
        scenes: 6,
        seed: 2,
    },
    SplitSpec {
        name: "test",
        scenes: 20,
        seed: 3,
    },
];

fn main() {
    common::main(run);
}

fn camera(width: usize, height: usize) -> Intrinsics {
    Intrinsics {
        fx: 572.4114,
        fy: 573.57043,
        cx: width as f64 / 2.0,
        cy: height as f64 / 2.0,
        skew: 0.0,
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let root = common::output_dir("ssd");
    let data = root.join("data");
    let run_dir = root.join("run");
    let t0 = Instant::now();
    let base = SynthConfig {
        frames_per_scene: 10,
        min_objects_per_frame: 3,
        max_objects_per_frame: 6,
        distance_m: (0.4, 1.6),
        ..SynthConfig::default()
    };
    write_splits(&data, &base, &TRAIN)?;
    let tiles = SynthConfig {
        width: 300,
        height: 300,
        intrinsics: camera(300, 300),
        min_objects_per_frame: 1,
        max_objects_per_frame: 4,
        ..base.clone()
    };
    write_splits(&data, &tiles, &HELD_OUT)?;
    common::fresh_dir(&run_dir)?;
    let t1 = Instant::now();
    let run = SsdRun::cpu_tiny();
    let result = run.train(&data, &run_dir, false, Output::Auto)?;
    let train_s = t1.elapsed().as_secs_f64();

    let device = burn::tensor::Device::flex();
    let trained = TrainedSsd::load(&run_dir, &device)?;
    let test = trained.samples(&data, "test")?;
    let report = trained.evaluate_split(&data, "test")?;
    let mut md = String::new();
    writeln!(
        md,
        "# SSD300 on synthetic data\n\n{} training frames (640×480), {} validation and {} test frames (300×300); {} test objects of at least 2 % of a tile. Data {:.0} s, training {:.0} s.\n",
        result.train_samples,
        result.valid_samples,
        test.samples.len(),
        test.objects(&trained.data),
        t1.duration_since(t0).as_secs_f64(),
        train_s,
    )?;
    writeln!(md, "| class | AP@0.5 |\n|---|---:|")?;
    for (name, ap) in trained.detector.classes.names.iter().zip(&report.per_class) {
        let ap = ap.map_or("—".to_string(), |v| format!("{:.3}", v));
        writeln!(md, "| {name} | {ap} |")?;
    }
    writeln!(
        md,
        "| **mean** | **{:.3}** |\n",
        report.mean_ap.unwrap_or(0.0)
    )?;

    // Tiled detection of large frames against each object alone.
    let t2 = Instant::now();
    let big = SyntheticGenerator::new(SynthConfig {
        width: 1280,
        height: 960,
        intrinsics: camera(1280, 960),
        min_objects_per_frame: 8,
        max_objects_per_frame: 12,
        distance_m: (0.5, 1.2),
        seed: 4,
        ..base
    })?;
    let tiling = TilingConfig::default();
    let min_area = trained.data.difficult_below * 300.0 * 300.0;
    let mut check = TiledCheck::default();
    for im in 0..4 {
        let frame = big.render_frame(0, im);
        let objects = trained.detector.classes.frame_objects(&frame, min_area);
        check.add(&check_tiled(
            &trained.detector,
            &frame.rgb,
            &objects,
            &tiling,
            0.3,
        )?);
    }
    let tiled_s = t2.elapsed().as_secs_f64();
    writeln!(
        md,
        "Tiled detection of 4 frames of 1280×960 ({} tiles each, score ≥ 0.3): {} objects of at least 2 % of a tile; {} found in a crop of their own, of which the tiled pass finds {} ({:.1} %); {} seam duplicates (objects the tiled pass reports more often than the crop alone); {} objects reported more than once in their own crop. {:.1} s.\n",
        check.tiles,
        check.objects,
        check.found_alone,
        check.found_tiled,
        100.0 * check.recall(),
        check.duplicates,
        check.repeated_alone,
        tiled_s
    )?;
    writeln!(
        md,
        "Total {:.0} s. Run directory: {}.",
        t0.elapsed().as_secs_f64(),
        run_dir.display()
    )?;
    std::fs::write(root.join("report.md"), &md)?;
    let mut headline = HeadlineReport::new("train_ssd");
    headline.seconds = t0.elapsed().as_secs_f64();
    headline
        .set("map_50", report.mean_ap.unwrap_or(f64::NAN))
        .set("tiled.objects", check.found_alone as f64)
        .set("tiled.found", check.found_tiled as f64)
        .set("tiled.recall", 100.0 * check.recall())
        .set("tiled.seam_duplicates", check.duplicates as f64);
    for (name, ap) in trained.detector.classes.names.iter().zip(&report.per_class) {
        headline.set(format!("{name}.ap_50"), ap.unwrap_or(f64::NAN));
    }
    headline.write(&root.join("report.json"))?;
    println!("\n{md}");
    Ok(())
}
