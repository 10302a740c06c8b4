//! Trains the hybrid three-stream network (the three-stream paper) from nothing on the
//! built-in synthetic data, both stages separately as the paper does, and
//! evaluates them on held-out scenes.
//!
//! ```text
//! cargo run --release --example train_three_stream \
//!     [-- [--ablation] [--seeds K] [--seg-epochs N] [--pose-epochs N] [--classic] [--out DIR]]
//! ```
//!
//! By default it works in YCB-Video's regime, as the paper does: the
//! generator's `ycbv` preset (three to six distinct objects upright on a
//! table, the camera looking down on it from 0.7–1.1 m with YCB-Video's
//! intrinsics), over the built-in objects less the cup, the mug's look-alike
//! (telling the pair apart is the UAV system's crop classifier's job, and
//! stays in its data). It writes a BOP dataset with three splits rendered
//! from different seeds (`train`, `val` for the best epoch and
//! DenseFusion's schedule, `test` held out) and trains on flex:
//!
//! 1. the CM/CL three-stream segmentation (`ThreeStreamSegRun::cpu_tiny`),
//!    scored on the test frames with the paper's label-image measures
//!    (aHash, dHash, pHash Hamming distances; one- and three-channel
//!    histogram similarity), mIoU and the IoU of each class, at the
//!    frames' 640×480;
//! 2. the CBAM pose stage (`ThreeStreamPoseRun::cpu_tiny`), then its
//!    refiner, scored with `posekit eval`'s ADD-S AUC and ADD-S < 2 cm (all
//!    instances pooled, a missed one counts as a failure) as the paper runs
//!    it, on the segmentation's own regions (`ThreeStreamSystem`: the
//!    headline), and on the annotated masks beside it, before ("per") and
//!    after ("iter") refinement. The gap between the two is the
//!    segmentation's share of the pose error.
//!
//! `--ablation` also trains, on the same data with the same budget, the
//! segmentation with each of CM and CL alone and with neither (the paper's
//! Table 3), and the pose stage without CBAM, each pose run scored on the
//! main segmentation's regions. `--seeds K` trains every run K times
//! (training seeds 0…K−1) and reports mean ± half the range.
//! `--seg-epochs` and `--pose-epochs` set the budgets (the presets': 22 and
//! 10). `--classic` trains on the generator's classic data instead (the
//! seven objects, mug and cup among them, any rotation, 0.45–0.9 m).
//!
//! Everything goes under `target/posekit-examples/three-stream/` (or `--out`):
//! `report.md`, `report.json`, the run directories (`seg-*`, `pose-*`)
//! with their label PNGs, BOP result CSVs, loss and validation plots.

mod common;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::Parser;
use posekit_data::bop::{BopResult, write_results_csv};
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::{SplitSpec, SynthConfig};
use posekit_metrics::report::PoseRow;
use posekit_metrics::{HeadlineReport, PoseMetricsConfig, SegmentationReport};
use posekit_train::Output;
use posekit_train::evaluate::evaluate_results;
use posekit_train::tasks::three_stream::{
    SystemConfig, ThreeStreamPoseRun, ThreeStreamSegRun, ThreeStreamSystem, TrainedThreeStreamPose,
    TrainedThreeStreamSeg,
};

/// Frames per scene of every split.
const FRAMES_PER_SCENE: usize = 10;

/// The example's data: scenes and seed per split.
const SPLITS: [SplitSpec<'static>; 3] = common::splits([30, 3, 6], 41);

#[derive(Parser)]
struct Cli {
    /// Also train the segmentation with CM alone, CL alone and neither,
    /// and the pose stage without CBAM, on the same data and budget.
    #[arg(long)]
    ablation: bool,
    /// Trainings of each run (training seeds 0…K−1).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    seeds: u64,
    /// Segmentation epochs (default: the preset's 22).
    #[arg(long)]
    seg_epochs: Option<usize>,
    /// Pose-stage epochs (default: the preset's 10).
    #[arg(long)]
    pose_epochs: Option<usize>,
    /// The generator's classic data (seven objects with the mug–cup pair,
    /// any rotation) instead of YCB-Video's regime.
    #[arg(long)]
    classic: bool,
    /// Output folder (default `target/posekit-examples/three-stream`), so
    /// that an ablation can run beside the default run.
    #[arg(long)]
    out: Option<PathBuf>,
}

fn main() {
    common::main(run);
}

/// The segmentation runs: key, name, CM, CL.
const SEG_VARIANTS: [(&str, &str, bool, bool); 4] = [
    ("cm_cl", "CM + CL", true, true),
    ("cl", "CL only", false, true),
    ("cm", "CM only", true, false),
    ("none", "neither", false, false),
];

/// The pose runs: key, name, CBAM.
const POSE_VARIANTS: [(&str, &str, bool); 2] =
    [("cbam", "CBAM", true), ("no_cbam", "no CBAM", false)];

/// One trained and scored segmentation run.
struct SegScore {
    miou: f64,
    report: SegmentationReport,
    row: String,
    state: posekit_train::TrainState,
}

/// One trained and scored pose run: its four rows (annotated per / iter,
/// segmented per / iter).
struct PoseScore {
    rows: [PoseRow; 4],
    state: posekit_train::TrainState,
    train_s: f64,
}

/// The four settings a pose run is scored in, with their keys.
const POSE_SETTINGS: [(&str, &str); 4] = [
    ("gt_masks.per", "annotated masks, per"),
    ("gt_masks.iter", "annotated masks, iter"),
    ("segmented.per", "own segmentation, per"),
    ("segmented.iter", "own segmentation, iter"),
];

/// Trains one segmentation run into `dir` and scores it on the test split.
fn segmentation(run: &ThreeStreamSegRun, data: &Path, dir: &Path) -> common::Result<SegScore> {
    common::fresh_dir(dir)?;
    let device = burn::tensor::Device::flex();
    let t = Instant::now();
    let result = run.train(data, dir, false, Output::Auto)?;
    let train_s = t.elapsed().as_secs_f64();
    let trained = TrainedThreeStreamSeg::load(dir, &device)?;
    let t = Instant::now();
    let out = trained.predict_split(data, "test", &dir.join("labels"), &device)?;
    let ms = 1e3 * t.elapsed().as_secs_f64() / out.files.len().max(1) as f64;
    let s = out.similarity.ok_or("no test frame")?;
    let miou = 100.0 * out.report.mean_iou.unwrap_or(f64::NAN);
    Ok(SegScore {
        miou,
        row: format!(
            "{:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {miou:.1} | {train_s:.0} | {ms:.0}",
            s.a_hash, s.d_hash, s.p_hash, s.hist_gray_pct, s.hist_rgb_pct
        ),
        report: out.report,
        state: result.state,
    })
}

/// Writes `rows` to `dir/test-TAG.csv` and scores them with `posekit eval`.
fn score(data: &Path, dir: &Path, tag: &str, rows: &[BopResult]) -> common::Result<PoseRow> {
    let csv = dir.join(format!("test-{tag}.csv"));
    write_results_csv(rows, &csv)?;
    let eval = evaluate_results(data, "test", &csv, PoseMetricsConfig::default())?;
    eval.plot(&dir.join(format!("accuracy-{tag}.png")))?;
    Ok(eval.report.all)
}

/// Trains one pose run into `dir` and scores it on the annotated masks and
/// on the regions of the segmentation run at `segmenter`; the per-frame
/// times of the segmented system go to `timing`.
fn pose(
    run: &ThreeStreamPoseRun,
    data: &Path,
    dir: &Path,
    segmenter: &Path,
    timing: &mut String,
) -> common::Result<PoseScore> {
    common::fresh_dir(dir)?;
    let device = burn::tensor::Device::flex();
    let t = Instant::now();
    let result = run.train(data, dir, false, Output::Auto)?;
    let train_s = t.elapsed().as_secs_f64();
    eprintln!(
        "pose: {} training samples, {} epochs in {train_s:.0}s",
        result.train_samples, result.state.epochs_done
    );
    let trained = TrainedThreeStreamPose::load(dir, &device)?;
    let (per, iter) = trained.predict_split(data, "test", &device)?;
    let gt_per = score(data, dir, "gt-masks-per", &per)?;
    let gt_iter = score(data, dir, "gt-masks-iter", &iter)?;
    let system = ThreeStreamSystem {
        segmenter: TrainedThreeStreamSeg::load(segmenter, &device)?,
        pose: trained,
        config: SystemConfig::default(),
    };
    let split = system.predict_split(data, "test", &device)?;
    let seg_per = score(data, dir, "segmented-per", &split.per)?;
    let seg_iter = score(data, dir, "segmented-iter", &split.iter)?;
    let f = split.frames.max(1) as f64;
    *timing = format!(
        "Per test frame ({} frames, flex, this machine's 2 cores): segmentation {:.0} ms \
         (logits resized to 640×480), pose of all the frame's regions with {} refiner \
         iterations {:.0} ms; the paper: 80 ms + 12 ms on an RTX 3090 Ti.",
        split.frames,
        1e3 * split.segmentation_s / f,
        run.schedule.refine_iterations,
        1e3 * split.pose_s / f
    );
    Ok(PoseScore {
        rows: [gt_per, gt_iter, seg_per, seg_iter],
        state: result.state,
        train_s,
    })
}

/// `mean ± spread` of `v` (just the value for one).
fn spread_cell(v: &[f64], digits: usize) -> String {
    let (mean, spread) = common::mean_spread(v);
    if v.len() == 1 {
        format!("{mean:.digits$}")
    } else {
        format!("{mean:.digits$} ± {spread:.digits$}")
    }
}

/// Writes the generated dataset; returns its root and the seconds it took.
fn write_data(root: &Path, classic: bool) -> common::Result<(PathBuf, f64)> {
    let data = root.join(if classic { "data-classic" } else { "data" });
    let base = if classic {
        SynthConfig::default()
    } else {
        SynthConfig {
            objects: BuiltinObject::ALL
                .into_iter()
                .filter(|&o| o != BuiltinObject::Cup)
                .collect(),
            ..SynthConfig::ycbv()
        }
    };
    let base = SynthConfig {
        frames_per_scene: FRAMES_PER_SCENE,
        ..base
    };
    let s = common::write_data(&data, &base, &SPLITS)?;
    Ok((data, s))
}

fn run() -> common::Result {
    let cli = Cli::parse();
    let root = cli
        .out
        .clone()
        .unwrap_or_else(|| common::output_dir("three-stream"));
    let t0 = Instant::now();
    let (data, data_s) = write_data(&root, cli.classic)?;
    let seeds: Vec<u64> = (0..cli.seeds).collect();
    let mut headline = HeadlineReport::new("train_three_stream");
    let mut md = String::new();

    // Stage 1: segmentation (and its ablations).
    let mut seg_base = ThreeStreamSegRun::cpu_tiny();
    if let Some(e) = cli.seg_epochs {
        seg_base.train.epochs = e;
    }
    let seg_variants = if cli.ablation {
        &SEG_VARIANTS[..]
    } else {
        &SEG_VARIANTS[..1]
    };
    let mut seg_scores: Vec<Vec<SegScore>> = Vec::new();
    for (v, &(key, name, cm, cl)) in seg_variants.iter().enumerate() {
        let mut scores = Vec::new();
        for &seed in &seeds {
            let mut r = seg_base.clone();
            r.model.cross_modal = cm;
            r.model.cross_layer = cl;
            r.train.seed = seed;
            let s = segmentation(&r, &data, &root.join(format!("seg-{v}-{seed}")))?;
            eprintln!("segmentation {name}, seed {seed}: mIoU {:.1} %", s.miou);
            scores.push(s);
        }
        let mious: Vec<f64> = scores.iter().map(|s| s.miou).collect();
        let (mean, spread) = common::mean_spread(&mious);
        headline.set(format!("seg.{key}.miou"), mean);
        if seeds.len() > 1 {
            headline.set(format!("seg.{key}.miou_spread"), spread);
        }
        seg_scores.push(scores);
    }
    let main_seg = root.join("seg-0-0");

    // Stage 2: pose (and without CBAM), on the main segmentation.
    let mut pose_base = ThreeStreamPoseRun::cpu_tiny();
    if let Some(e) = cli.pose_epochs {
        pose_base.train.epochs = e;
    }
    let pose_variants = if cli.ablation {
        &POSE_VARIANTS[..]
    } else {
        &POSE_VARIANTS[..1]
    };
    let mut pose_scores: Vec<Vec<PoseScore>> = Vec::new();
    let mut timing = String::new();
    for (v, &(key, name, cbam)) in pose_variants.iter().enumerate() {
        let mut scores = Vec::new();
        for &seed in &seeds {
            let mut r = pose_base.clone();
            r.model.cbam = cbam;
            r.train.seed = seed;
            let mut t = String::new();
            let dir = root.join(format!("pose-{v}-{seed}"));
            let s = pose(&r, &data, &dir, &main_seg, &mut t)?;
            if v == 0 && seed == 0 {
                timing = t;
            }
            eprintln!(
                "pose {name}, seed {seed}: ADD-S AUC on its own segmentation {:.1} (per), {:.1} (iter); on the annotated masks {:.1} (per), {:.1} (iter)",
                s.rows[2].auc_add_s, s.rows[3].auc_add_s, s.rows[0].auc_add_s, s.rows[1].auc_add_s
            );
            scores.push(s);
        }
        for (i, (setting, _)) in POSE_SETTINGS.iter().enumerate() {
            let rows: Vec<&PoseRow> = scores.iter().map(|s| &s.rows[i]).collect();
            let auc: Vec<f64> = rows.iter().map(|r| r.auc_add_s).collect();
            let below: Vec<f64> = rows.iter().map(|r| r.add_s_below_threshold).collect();
            if seeds.len() == 1 {
                headline.pose_row(&format!("pose.{key}.{setting}"), rows[0]);
            } else {
                headline.set(
                    format!("pose.{key}.{setting}.add_s_auc"),
                    common::mean_spread(&auc).0,
                );
                headline.set(
                    format!("pose.{key}.{setting}.add_s_below_2cm"),
                    common::mean_spread(&below).0,
                );
            }
        }
        pose_scores.push(scores);
    }

    // The report.
    let regime = if cli.classic {
        "the generator's classic data: seven objects (mug and cup alike but for the handle), \
         2–4 instances a frame, any rotation, 0.45–0.9 m"
    } else {
        "YCB-Video's regime (the generator's `ycbv` preset): box, cylinder, cone, torus, \
         L-bracket and mug, three to six upright on a table, 0.7–1.1 m, YCB-Video's camera; \
         the cup, the mug's look-alike, is left out"
    };
    let mut flags = Vec::new();
    if cli.ablation {
        flags.push("--ablation".to_string());
    }
    if cli.classic {
        flags.push("--classic".into());
    }
    if cli.seeds > 1 {
        flags.push(format!("--seeds {}", cli.seeds));
    }
    if let Some(e) = cli.seg_epochs {
        flags.push(format!("--seg-epochs {e}"));
    }
    if let Some(e) = cli.pose_epochs {
        flags.push(format!("--pose-epochs {e}"));
    }
    let flags = common::flags_suffix(&flags);
    writeln!(
        md,
        "# Hybrid three-stream network on held-out synthetic scenes\n\n\
         `cargo run --release --example train_three_stream{flags}`: {regime}. {} test frames; \
         both stages trained separately (segmentation {} epochs, then pose and refiner {} \
         epochs), {} seed(s) each (mean ± half the range). Data {data_s:.0} s.\n",
        SPLITS[2].scenes * FRAMES_PER_SCENE,
        seg_base.train.epochs,
        pose_base.train.epochs,
        seeds.len()
    )?;
    md.push_str(
        "## Pose on its own segmentation (the paper's two-stage inference)\n\n\
         All instances pooled; an instance without a region or a pose counts as a failure.\n\n\
         | pose stage | masks, stage | ADD-S AUC | ADD-S < 2 cm (%) | median ADD-S (cm) | training (s) |\n\
         |---|---|---:|---:|---:|---:|\n",
    );
    for (&(_, name, _), scores) in pose_variants.iter().zip(&pose_scores) {
        for (i, (_, setting)) in POSE_SETTINGS.iter().enumerate() {
            let col = |f: fn(&PoseRow) -> f64| -> Vec<f64> {
                scores.iter().map(|s| f(&s.rows[i])).collect()
            };
            let train: Vec<f64> = scores.iter().map(|s| s.train_s).collect();
            writeln!(
                md,
                "| {name} | {setting} | {} | {} | {} | {:.0} |",
                spread_cell(&col(|r| r.auc_add_s), 1),
                spread_cell(&col(|r| r.add_s_below_threshold), 1),
                spread_cell(&col(|r| r.median_add_s_m * 100.0), 2),
                common::mean_spread(&train).0
            )?;
        }
    }
    md.push_str(
        "\n## Segmentation (label images at 640×480; the paper's Table 2–3 measures of the \
         first seed, mIoU over every seed)\n\n\
         | segmentation | mIoU (%) | aHash ↓ | dHash ↓ | pHash ↓ | 1-ch hist (%) ↑ | 3-ch hist (%) ↑ | mIoU, first seed (%) | training (s) | predict + score (ms / frame) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    for (&(_, name, _, _), scores) in seg_variants.iter().zip(&seg_scores) {
        let mious: Vec<f64> = scores.iter().map(|s| s.miou).collect();
        writeln!(
            md,
            "| {name} | {} | {} |",
            spread_cell(&mious, 1),
            scores[0].row
        )?;
    }
    writeln!(
        md,
        "\nEach class of the main run (CM + CL, seed 0):\n\n{}",
        seg_scores[0][0].report.to_markdown()
    )?;
    md.push_str(
        "\n## Learning curves (seed 0)\n\n\
         | run | epoch | train loss | validation | seconds |\n|---|---:|---:|---:|---:|\n",
    );
    for (&(_, name, _, _), scores) in seg_variants.iter().zip(&seg_scores) {
        for e in &scores[0].state.epochs {
            writeln!(
                md,
                "| segmentation, {name} | {} | {} | mIoU {} % | {:.0} |",
                e.epoch,
                e.train_loss.map_or("–".into(), |l| format!("{l:.4}")),
                e.valid
                    .get("miou")
                    .map_or("–".into(), |v| format!("{:.1}", 100.0 * v)),
                e.seconds
            )?;
        }
    }
    for (&(_, name, _), scores) in pose_variants.iter().zip(&pose_scores) {
        for e in &scores[0].state.epochs {
            let cm = |k: &str| {
                e.valid
                    .get(k)
                    .map_or("–".into(), |v| format!("{:.2}", 100.0 * v))
            };
            writeln!(
                md,
                "| pose, {name} | {} | {} | mean distance {} cm (estimator {}, refined {}) | {:.0} |",
                e.epoch,
                e.train_loss.map_or("–".into(), |l| format!("{l:.4}")),
                cm("distance_m"),
                cm("estimator_distance_m"),
                cm("refined_distance_m"),
                e.seconds
            )?;
        }
    }
    writeln!(md, "\n{timing}")?;
    common::write_reports(&root, md, headline, t0)
}
