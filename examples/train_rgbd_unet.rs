//! Trains the UAV system's two-branch RGB-D segmentation U-Net (the UAV-system paper:
//!  colour and depth encoders fused at every pooling stage, a pyramid
//! pooling module at the bottleneck, refinement residual blocks on the skips)
//! from nothing on the built-in synthetic data and evaluates it on held-out
//! scenes.
//!
//! ```text
//! cargo run --release --example train_rgbd_unet [-- [--ablation] [--split-look-alikes]]
//! ```
//!
//! It writes a BOP dataset with three splits rendered from different seeds
//! (`train`, `val` for the best epoch, `test` held out), trains the CPU
//! configuration (`RgbdUnetRun::cpu_tiny`) on flex, segments every test
//! frame and reports the paper's metrics, mIoU and mPA over the classes
//! (the seven objects, the mug and the cup counting as one) and the
//! background, at the frames' own 640×480 resolution.
//! `--ablation` also trains the same network without its depth branch on
//! the same data and budget, and reports both. The mug and the cup (same
//! texture, one has a handle) are one class, as in the UAV system, whose
//! RGB-D classifier splits them (`RgbdUnetRun::cpu_tiny`);
//! `--split-look-alikes` segments them as two classes instead. Everything goes under
//! `target/posekit-examples/rgbd-unet/`: a Markdown report (`report.md`),
//! each run's label PNGs (`run-K/labels/`) and a few side-by-side pictures
//! (`run-K/frame-*.png`: colour, ground truth, prediction).

mod common;

use std::time::Instant;

use image::{Rgb, RgbImage};
use posekit_data::bop::BopDataset;
use posekit_data::image_io::read_labels;
use posekit_data::synth::{SplitSpec, SynthConfig};
use posekit_metrics::HeadlineReport;
use posekit_train::Output;
use posekit_train::tasks::rgbd_unet::{RgbdUnetRun, TrainedRgbdUnet};
use posekit_train::tasks::segmentation::SegDataset;

/// Frames per scene of every split.
const FRAMES_PER_SCENE: usize = 10;

/// The example's data: scenes and seed per split.
const SPLITS: [SplitSpec<'static>; 3] = common::splits([60, 2, 10], 31);

/// Side-by-side pictures written per run.
const PICTURES: usize = 3;

/// Trains the RGB-D segmentation U-Net on generated data and scores it on held-out scenes.
#[derive(clap::Parser)]
struct Args {
    /// Also train the ablation runs (colour only, plain cross-entropy),
    /// on the same data and budget.
    #[arg(long)]
    ablation: bool,
    /// Keep the mug and the cup as two classes (by default they are one,
    /// which the UAV system's RGB-D classifier splits).
    #[arg(long)]
    split_look_alikes: bool,
}

fn main() {
    common::main(run);
}

/// The ablation run's name.
const COLOUR_ONLY: &str = "colour only (depth branch removed)";

/// The named runs and the command-line flags that chose them.
type Runs = (Vec<(&'static str, RgbdUnetRun)>, String);

/// The runs to train: the two-branch network, then with `--ablation` the
/// colour-only one; `--split-look-alikes` segments the mug and the cup as
/// two classes in both.
fn runs() -> Result<Runs, String> {
    let Args {
        ablation,
        split_look_alikes: split,
    } = clap::Parser::parse();
    let flags = [(ablation, " --ablation"), (split, " --split-look-alikes")]
        .iter()
        .filter(|f| f.0)
        .map(|f| f.1)
        .collect::<String>();
    let mut full = RgbdUnetRun::cpu_tiny();
    if split {
        full.merge_look_alikes = false;
    }
    let mut runs = vec![("colour + depth (two branches)", full.clone())];
    if ablation {
        let mut rgb = full;
        rgb.model.depth_branch = false;
        runs.push((COLOUR_ONLY, rgb));
    }
    Ok((runs, flags))
}

/// A distinct colour per class (0, the background, is black).
fn palette(class: u8) -> Rgb<u8> {
    const P: [[u8; 3]; 8] = [
        [0, 0, 0],
        [230, 25, 75],
        [60, 180, 75],
        [255, 225, 25],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
    ];
    Rgb(P[usize::from(class) % P.len()])
}

/// Colour | ground truth | prediction, side by side.
fn picture(rgb: &RgbImage, gt: &[u8], pred: &[u8]) -> RgbImage {
    let (w, h) = rgb.dimensions();
    let mut out = RgbImage::new(3 * w, h);
    for (x, y, p) in rgb.enumerate_pixels() {
        let k = (y * w + x) as usize;
        out.put_pixel(x, y, *p);
        out.put_pixel(w + x, y, palette(gt[k]));
        out.put_pixel(2 * w + x, y, palette(pred[k]));
    }
    out
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let (runs, flags) = runs()?;
    let root = common::output_dir("rgbd-unet");
    let data = root.join("data");
    let t0 = Instant::now();
    let base = SynthConfig {
        frames_per_scene: FRAMES_PER_SCENE,
        ..SynthConfig::default()
    };
    common::write_data(&data, &base, &SPLITS)?;
    let data_s = t0.elapsed().as_secs_f64();
    let device = burn::tensor::Device::flex();
    let ds = BopDataset::open(&data)?;
    let mut summary = vec![
        "| run | mIoU (%) | mPA (%) | pixel accuracy (%) | epochs | training (s) |".to_string(),
        "|---|---:|---:|---:|---:|---:|".to_string(),
    ];
    let mut details = String::new();
    let mut headline = HeadlineReport::new("train_rgbd_unet");
    for (k, (name, config)) in runs.iter().enumerate() {
        let run_dir = root.join(format!("run-{k}"));
        common::fresh_dir(&run_dir)?;
        let t1 = Instant::now();
        let result = config.train(&data, &run_dir, false, Output::Auto)?;
        let train_s = t1.elapsed().as_secs_f64();
        let trained = TrainedRgbdUnet::load(&run_dir, &device)?;
        let t2 = Instant::now();
        let out = trained.predict_split(&data, "test", &run_dir.join("labels"), &device)?;
        let (files, report) = (out.files, out.report);
        let per_frame_ms = 1e3 * t2.elapsed().as_secs_f64() / files.len().max(1) as f64;
        let scene = ds.scene("test", 0)?;
        // Object ids → the run's classes, for the palette.
        let classes = SegDataset::new(trained.net.class_ids.clone())?
            .with_aliases(trained.net.aliases.clone())?;
        for (im, file) in scene.image_ids().into_iter().zip(&files).take(PICTURES) {
            let frame = scene.load_frame(im)?;
            let (_, _, pred_ids) = read_labels(file)?;
            let pred: Vec<u8> = pred_ids
                .iter()
                .map(|&id| classes.class_of(u32::from(id)))
                .collect();
            let gt = posekit_data::targets::label_map(&frame, |id| classes.class_of(id));
            picture(&frame.rgb, &gt, &pred).save(run_dir.join(format!("frame-{im}.png")))?;
        }
        let pct = |v: Option<f64>| v.map_or("—".into(), |x| format!("{:.1}", 100.0 * x));
        let key = if *name == COLOUR_ONLY {
            "rgb_only"
        } else {
            "rgbd"
        };
        let percent = |v: Option<f64>| v.map_or(f64::NAN, |x| 100.0 * x);
        headline
            .set(format!("{key}.miou"), percent(report.mean_iou))
            .set(format!("{key}.mpa"), percent(report.mean_accuracy))
            .set(
                format!("{key}.pixel_accuracy"),
                percent(report.overall_accuracy),
            );
        for class in &report.classes {
            headline.set(format!("{key}.{}.iou", class.name), percent(class.iou));
        }
        summary.push(format!(
            "| {name} | {} | {} | {} | {} | {train_s:.0} |",
            pct(report.mean_iou),
            pct(report.mean_accuracy),
            pct(report.overall_accuracy),
            result.state.epochs_done,
        ));
        details.push_str(&format!(
            "\n## {name}\n\n{} training and {} validation frames, {} epochs in {train_s:.0} s, \
             best validation mIoU {}; segmentation {per_frame_ms:.0} ms per test frame \
             (network at {}×{}, logits resized to 640×480); run directory `run-{k}`.\n\n{}",
            result.train_samples,
            result.valid_samples,
            result.state.epochs_done,
            result.state.best.map_or("—".into(), |(v, e)| format!(
                "{:.1}% (epoch {e})",
                100.0 * v
            )),
            config.input.width,
            config.input.height,
            report.to_markdown()
        ));
        eprintln!(
            "{name}: {} epochs in {train_s:.0}s, test mIoU {}, mPA {}",
            result.state.epochs_done,
            pct(report.mean_iou),
            pct(report.mean_accuracy)
        );
    }
    let total_s = t0.elapsed().as_secs_f64();
    let report = format!(
        "# Two-branch RGB-D segmentation U-Net on held-out synthetic scenes\n\n\
         `cargo run --release --example train_rgbd_unet{}`: {} test frames of the built-in \
         generator's seven objects; mIoU and mPA over the classes ({}) and the background \
         (the paper's metrics), at 640×480. Data {data_s:.0} s, total {total_s:.0} s.\n\n{}\n{details}",
        if flags.is_empty() {
            String::new()
        } else {
            format!(" --{flags}")
        },
        SPLITS[2].scenes * FRAMES_PER_SCENE,
        if runs[0].1.merge_look_alikes {
            "the mug and the cup one class"
        } else {
            "one per object"
        },
        summary.join("\n")
    );
    std::fs::write(root.join("report.md"), &report)?;
    headline.seconds = total_s;
    headline.write(&root.join("report.json"))?;
    println!("\n{}", summary.join("\n"));
    println!(
        "\ntotal {total_s:.0}s; report: {}",
        root.join("report.md").display()
    );
    Ok(())
}
