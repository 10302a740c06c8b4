//! Trains the centre-voting network (the centre-voting paper: EfficientNet with a BiFPN
//! over P2–P7 predicting per-pixel classes, centre directions, centre depth
//! and quaternions; one RANSAC voting layer finds the centres, separates
//! the instances and aggregates the rotations) from nothing on the built-in
//! synthetic data, RGB only, and evaluates it on held-out scenes with
//! `posekit eval`'s metrics.
//!
//! ```text
//! cargo run --release --example train_center_voting \
//!     [-- [--ablation [--only KEY,…]] [--seeds K] [--epochs N] [--loss-terms]
//!         [--depth metres|standardised|log] [--classic]]
//! ```
//!
//! By default it works in Occlusion-LINEMOD's regime, as the paper's
//! multi-object results do: the generator's `occlusion` preset crowds three
//! to six different objects around one point of a 640×480 frame, 0.6–1 m
//! away, so that they hide one another. The four asymmetric built-in
//! objects (drill, camera, duck, kettle) are the network's classes; the
//! box and the torus are clutter it must call background. One network
//! for all four, on whole frames resampled to 160×128
//! (`CenterVotingRun::occlusion`); every visible test instance is scored
//! by `posekit eval`'s multi-instance matching, and beside it the dense
//! outputs the voting builds on: pixel class accuracy, direction cosine,
//! and the median depth error next to that of always saying the mean depth.
//!
//! `--ablation` also trains, on the same data and budget, the shape-match
//! loss without translation (the paper's Table 4) and QLoss (at the paper's
//! γ = 1 for it), `--only` a subset of the three; `--seeds K`
//! trains each run K times (seeds 1…K) and reports mean ± half the range.
//! `--loss-terms` records each loss term's value and gradient norm on the
//! shared feature map for the initial network and after every epoch, and
//! adds the table to the report; `--depth` sets what the depth head
//! regresses (`DepthTarget`). `--classic` is the older benchmark: the
//! seven default objects (four of them symmetric, the mug and cup alike),
//! two to four a frame with repeats, `CenterVotingRun::cpu_tiny`.
//!
//! Everything goes under `target/posekit-examples/center-voting/`
//! (`report.md`, `report.json`, each run's `run-*/test.csv`, its
//! `loss.png` and `validation-*.png` learning curves).

mod common;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::Parser;
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::{SplitSpec, SynthConfig};
use posekit_metrics::{HeadlineReport, PoseMetricsConfig};
use posekit_train::Output;
use posekit_train::evaluate::evaluate_results_of;
use posekit_train::tasks::center_voting::{
    CenterReport, CenterVotingRun, DepthTarget, LossTermGradient, RotationLoss, TrainedCenterVoting,
};

/// Occlusion-LINEMOD's regime: 60 training scenes, 2 validation scenes
/// (the best epoch), 10 test scenes, 10 frames each.
const OCCLUSION_SPLITS: [SplitSpec<'static>; 3] = common::splits([60, 2, 10], 51);

/// The classic benchmark's data (60, 2, 6 scenes).
const CLASSIC_SPLITS: [SplitSpec<'static>; 3] = common::splits([60, 2, 6], 41);

/// The generator's objects in the occlusion regime: the classes first
/// (object ids 1–4), then the clutter.
const OCCLUSION_OBJECTS: [BuiltinObject; 6] = [
    BuiltinObject::Drill,
    BuiltinObject::Camera,
    BuiltinObject::Duck,
    BuiltinObject::Kettle,
    BuiltinObject::Box,
    BuiltinObject::Torus,
];

/// The network's objects in the occlusion regime.
const OCCLUSION_CLASSES: [u32; 4] = [1, 2, 3, 4];

/// Epochs of the default run: the example within 25 minutes on 2 cores.
const OCCLUSION_EPOCHS: usize = 10;

/// The loss terms, in the order `loss_term_gradients` gives them.
const TERMS: [&str; 4] = ["seg", "direction", "depth", "rotation"];

#[derive(Parser)]
struct Cli {
    /// Also train, on the same data and budget, the shape-match loss
    /// without translation and QLoss.
    #[arg(long)]
    ablation: bool,
    /// Train only these runs (keys: shape_match, shape_match_no_translation,
    /// q_loss; comma-separated).
    #[arg(long, value_delimiter = ',')]
    only: Vec<String>,
    /// Trainings of each run (seeds 1…K).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    seeds: u64,
    /// Epochs (default: 10; the classic benchmark 5).
    #[arg(long)]
    epochs: Option<usize>,
    /// Record and report each loss term's value and gradient norm.
    #[arg(long)]
    loss_terms: bool,
    /// What the depth head regresses (default: the preset's,
    /// `standardised`; the classic benchmark `metres`).
    #[arg(long, value_enum)]
    depth: Option<DepthArg>,
    /// The classic seven-object benchmark instead.
    #[arg(long)]
    classic: bool,
}

/// `--depth`'s values.
#[derive(Clone, Copy, clap::ValueEnum)]
enum DepthArg {
    Metres,
    Standardised,
    Log,
}

impl From<DepthArg> for DepthTarget {
    fn from(d: DepthArg) -> Self {
        match d {
            DepthArg::Metres => DepthTarget::Metres,
            DepthArg::Standardised => DepthTarget::Standardised,
            DepthArg::Log => DepthTarget::Log,
        }
    }
}

fn main() {
    common::main(run);
}

/// A test run's figures.
struct Scored {
    report: CenterReport,
    /// `posekit eval`'s ADD(-S) below 10 % of the diameter, per cent.
    add_10: f64,
    /// Its ground-truth instances.
    instances: usize,
}

/// The figures of a row, with their report key and how they print.
type Figure = (&'static str, fn(&Scored) -> f64);

const FIGURES: [Figure; 12] = [
    ("add_or_add_s_10pct", |s| s.add_10),
    ("found", |s| 100.0 * s.report.found),
    ("pixel_accuracy", |s| 100.0 * s.report.pixel_accuracy),
    ("direction_cosine", |s| s.report.direction_cosine),
    ("median_depth_error_cm", |s| {
        s.report
            .median_depth_error_m
            .map_or(f64::NAN, |e| 100.0 * e)
    }),
    ("always_mean_depth_error_cm", |s| {
        100.0 * s.report.always_mean_depth_error_m
    }),
    ("median_centre_error_px", |s| {
        s.report.median_centre_error_px.unwrap_or(f64::NAN)
    }),
    ("median_rotation_error_deg", |s| {
        s.report.median_rotation_error_deg.unwrap_or(f64::NAN)
    }),
    ("budget.true_rotation", |s| {
        100.0 * s.report.budget.true_rotation
    }),
    ("budget.true_depth", |s| 100.0 * s.report.budget.true_depth),
    ("budget.true_centre", |s| {
        100.0 * s.report.budget.true_centre
    }),
    ("budget.true_translation", |s| {
        100.0 * s.report.budget.true_translation
    }),
];

/// The runs: the paper's loss, and with `--ablation` its variants.
fn runs(cli: &Cli) -> common::Runs<CenterVotingRun> {
    let mut first = if cli.classic {
        let mut tiny = CenterVotingRun::cpu_tiny();
        if let Some(e) = cli.epochs {
            tiny.train.epochs = e;
        }
        tiny
    } else {
        let mut r = CenterVotingRun::occlusion(cli.epochs.unwrap_or(OCCLUSION_EPOCHS));
        r.objects = OCCLUSION_CLASSES.to_vec();
        r
    };
    first.loss_terms = cli.loss_terms;
    if let Some(d) = cli.depth {
        first.depth = d.into();
    }
    common::with_variants(
        ("shape_match", "shape-match loss with translation", first),
        &[
            (
                "shape_match_no_translation",
                "shape-match loss without translation",
                |r| r.loss.with_translation = false,
            ),
            // QLoss at the paper's weight for it (γ = 1): the preset's γ
            // is the shape-match term's.
            ("q_loss", "QLoss", |r| {
                r.loss.rotation = RotationLoss::QLoss;
                r.loss.gamma = None;
            }),
        ],
        cli.ablation,
    )
    .into_iter()
    .filter(|(key, _, _)| cli.only.is_empty() || cli.only.iter().any(|k| k == key))
    .collect()
}

fn run() -> common::Result {
    let cli = Cli::parse();
    let root = common::output_dir("center-voting");
    let t0 = std::time::Instant::now();
    let (data, data_s) = write_data(&root, cli.classic)?;
    let runs = runs(&cli);
    if runs.is_empty() {
        return Err(format!(
            "--only {} names none of this invocation's runs (shape_match; with --ablation also shape_match_no_translation, q_loss)",
            cli.only.join(",")
        )
        .into());
    }
    let device = burn::tensor::Device::flex();
    let mut md = format!(
        "# Centre-voting network on held-out synthetic scenes\n\n{} Depth head: `{:?}`; {} epochs. Data {data_s:.0} s.\n\n\
         | run | seed | test instances | ADD(-S) < 10 % d | found | pixel class accuracy | direction cosine | median depth error (cm) | always the mean (cm) | epochs | training (s) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        about(&cli),
        runs[0].2.depth,
        runs[0].2.train.epochs,
    );
    let mut balance = String::from(
        "\n## Loss balance\n\nEach weighted term of the loss (γ at its full value) on the first validation frames and the L2 norm of its gradient on the feature map the heads share, for the initial network and after each epoch (`loss_term_gradients`).\n\n| run | epoch | seg | ∇ seg | direction | ∇ direction | depth | ∇ depth | rotation | ∇ rotation |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut budget = String::from(
        "\n## Per-stage error budget\n\nThe found instances' median centre, depth and rotation errors, and ADD(-S) < 10 % d (the run's own matching, every test instance) with one stage of each found instance's pose replaced by the truth; an instance not found still fails.\n\n| run | seed | centre (px at the input scale) | depth (cm) | rotation (°) | ADD(-S) as estimated | true rotation | true depth (along the estimated ray) | true centre (at the estimated depth) | true translation |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut curves = String::from(
        "\n## Learning curves\n\nEach epoch's training loss and validation figures (seed 1; the run's `validation-*.png` plot them).\n\n| run | epoch | training loss | pixel class accuracy | direction cosine | found | median depth error (cm) | median rotation error (°) | ADD(-S) < 10 % d | seconds |\n|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut by_run: Vec<Vec<Scored>> = Vec::new();
    for (key, name, config) in &runs {
        let mut scored = Vec::new();
        for seed in 1..=cli.seeds {
            let mut config = config.clone();
            config.train.seed = seed;
            let run_dir = root.join(format!("run-{key}-seed{seed}"));
            common::fresh_dir(&run_dir)?;
            let t = std::time::Instant::now();
            let result = config.train(&data, &run_dir, false, Output::Auto)?;
            let train_s = t.elapsed().as_secs_f64();
            let trained = TrainedCenterVoting::load(&run_dir, &device)?;
            let s = score(&trained, &run_dir, &data, &config, &device)?;
            writeln!(
                md,
                "| {name} | {seed} | {} | {:.1} % | {:.1} % | {:.1} % | {:.3} | {} | {:.2} | {} | {train_s:.0} |",
                s.instances,
                s.add_10,
                100.0 * s.report.found,
                100.0 * s.report.pixel_accuracy,
                s.report.direction_cosine,
                cell(s.report.median_depth_error_m, 100.0),
                100.0 * s.report.always_mean_depth_error_m,
                result.state.epochs_done,
            )?;
            eprintln!(
                "{key} seed {seed}: ADD(-S) {:.1} %, found {:.1} %, pixel accuracy {:.1} %, depth {} cm (the mean: {:.2} cm), {train_s:.0} s",
                s.add_10,
                100.0 * s.report.found,
                100.0 * s.report.pixel_accuracy,
                cell(s.report.median_depth_error_m, 100.0),
                100.0 * s.report.always_mean_depth_error_m,
            );
            let b = &s.report.budget;
            writeln!(
                budget,
                "| {name} | {seed} | {} | {} | {} | {:.1} % | {:.1} % | {:.1} % | {:.1} % | {:.1} % |",
                cell(s.report.median_centre_error_px, 1.0),
                cell(s.report.median_depth_error_m, 100.0),
                cell(s.report.median_rotation_error_deg, 1.0),
                100.0 * s.report.add_10,
                100.0 * b.true_rotation,
                100.0 * b.true_depth,
                100.0 * b.true_centre,
                100.0 * b.true_translation,
            )?;
            if config.loss_terms {
                balance_rows(&mut balance, name, seed, &result)?;
            }
            if seed == 1 {
                curve_rows(&mut curves, name, &result.state)?;
            }
            scored.push(s);
        }
        by_run.push(scored);
    }
    let mut headline = HeadlineReport::new("train_center_voting");
    summarise(&cli, &runs, &by_run, &mut md, &mut headline)?;
    md.push_str(&budget);
    md.push_str(&curves);
    if cli.loss_terms {
        md.push_str(&balance);
    }
    common::write_reports(&root, md, headline, t0)
}

/// A figure times `scale` with two decimals, or a dash when there is none.
fn cell(v: Option<f64>, scale: f64) -> String {
    v.map_or("–".into(), |v| format!("{:.2}", v * scale))
}

/// Writes the regime's data under `root/data`; returns it and the seconds.
fn write_data(root: &Path, classic: bool) -> common::Result<(PathBuf, f64)> {
    let data = root.join("data");
    common::fresh_dir(&data)?;
    let seconds = if classic {
        common::write_default_data(&data, &CLASSIC_SPLITS)?
    } else {
        let base = SynthConfig {
            objects: OCCLUSION_OBJECTS.to_vec(),
            frames_per_scene: 10,
            ..SynthConfig::occlusion()
        };
        common::write_data(&data, &base, &OCCLUSION_SPLITS)?
    };
    Ok((data, seconds))
}

/// Scores a trained run on the test split: its own report, and
/// `posekit eval` on the BOP rows it writes to `run_dir/test.csv`.
fn score(
    trained: &TrainedCenterVoting,
    run_dir: &Path,
    data: &Path,
    config: &CenterVotingRun,
    device: &burn::tensor::Device,
) -> common::Result<Scored> {
    let (report, rows) = trained.test_split(data, "test", device)?;
    common::write_test_csv(run_dir, &rows)?;
    let objects = (!config.objects.is_empty()).then_some(config.objects.as_slice());
    let eval = evaluate_results_of(
        data,
        "test",
        &run_dir.join("test.csv"),
        PoseMetricsConfig::default(),
        objects,
    )?;
    eval.plot(&run_dir.join("accuracy.png"))?;
    Ok(Scored {
        report,
        add_10: eval.report.all.add_or_add_s_below_diameter_fraction,
        instances: eval.instances,
    })
}

/// The loss-balance rows of one run: the initial network, then each epoch.
fn balance_rows(
    md: &mut String,
    name: &str,
    seed: u64,
    result: &posekit_train::tasks::center_voting::CenterVotingRunResult,
) -> common::Result {
    let row = |md: &mut String, epoch: &str, value: &dyn Fn(&str, bool) -> Option<f64>| {
        let cells: Vec<String> = TERMS
            .iter()
            .flat_map(|t| {
                [value(t, false), value(t, true)]
                    .map(|v| v.map_or("–".into(), |v| format!("{v:.3e}")))
            })
            .collect();
        writeln!(
            md,
            "| {name} (seed {seed}) | {epoch} | {} |",
            cells.join(" | ")
        )
    };
    let initial = |t: &str, grad: bool| {
        result
            .initial_loss_terms
            .iter()
            .find(|g: &&LossTermGradient| g.term == t)
            .map(|g| if grad { g.feature_grad_norm } else { g.value })
    };
    row(md, "0", &initial)?;
    for e in &result.state.epochs {
        let of = |t: &str, grad: bool| {
            let key = format!("{}_{t}", if grad { "grad" } else { "loss" });
            e.valid.get(&key).copied()
        };
        row(md, &e.epoch.to_string(), &of)?;
    }
    Ok(())
}

/// The learning-curve rows of one run.
fn curve_rows(md: &mut String, name: &str, state: &posekit_train::TrainState) -> common::Result {
    for e in &state.epochs {
        let get = |k: &str| e.valid.get(k).copied();
        let fixed = |v: Option<f64>, scale: f64, digits: usize| {
            v.map_or("–".into(), |v| format!("{:.*}", digits, v * scale))
        };
        writeln!(
            md,
            "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {:.0} |",
            e.epoch,
            fixed(e.train_loss, 1.0, 3),
            fixed(get("pixel_accuracy"), 100.0, 1),
            fixed(get("direction_cosine"), 1.0, 3),
            fixed(get("found"), 100.0, 1),
            fixed(get("median_depth_error_m"), 100.0, 2),
            fixed(get("median_rotation_error_deg"), 1.0, 1),
            fixed(get("add_10"), 100.0, 1),
            e.seconds,
        )?;
    }
    Ok(())
}

/// The mean rows over seeds and the headline figures.
fn summarise(
    cli: &Cli,
    runs: &common::Runs<CenterVotingRun>,
    by_run: &[Vec<Scored>],
    md: &mut String,
    headline: &mut HeadlineReport,
) -> common::Result {
    if cli.seeds > 1 {
        md.push_str(&format!(
            "\nMean ± half the range over seeds 1–{}:\n\n| run | {} |\n|---|{}|\n",
            cli.seeds,
            FIGURES.map(|(k, _)| k).join(" | "),
            FIGURES.map(|_| "---:").join("|")
        ));
    }
    for ((key, name, _), scored) in runs.iter().zip(by_run) {
        let mut cells = Vec::new();
        for (figure, of) in FIGURES {
            let v: Vec<f64> = scored.iter().map(of).filter(|v| v.is_finite()).collect();
            if v.is_empty() {
                cells.push("–".to_string());
                continue;
            }
            let (mean, spread) = common::mean_spread(&v);
            headline.set(format!("{key}.{figure}"), mean);
            if cli.seeds > 1 {
                headline.set(format!("{key}.{figure}_spread"), spread);
            }
            cells.push(format!("{mean:.2} ± {spread:.2}"));
        }
        if cli.seeds > 1 {
            writeln!(md, "| {name} | {} |", cells.join(" | "))?;
        }
    }
    Ok(())
}

/// The report's first paragraph.
fn about(cli: &Cli) -> String {
    let cmd = "cargo run --release --example train_center_voting";
    if cli.classic {
        format!(
            "`{cmd} -- --classic`: the built-in generator's seven objects, two to four a frame with repeats, RGB only, whole frames at 160×128; every visible test instance, scored by `posekit eval`."
        )
    } else {
        format!(
            "`{cmd}`: Occlusion-LINEMOD's regime (the generator's `occlusion` preset): the drill, camera, duck and kettle as the network's four classes, the box and the torus as clutter, three to six different objects crowded in a 640×480 frame, resampled to 160×128; every visible test instance of the four ({} frames), scored by `posekit eval`'s multi-instance matching.",
            OCCLUSION_SPLITS[2].scenes * 10
        )
    }
}
