//! Trains the keypoint-voting network (the keypoint-voting paper: a ResNet-50 v2 feature
//! pyramid predicting per-pixel classes and keypoint directions, trained
//! with the distance-regularised voting loss; RANSAC voting and EPnP give
//! the pose) from nothing on the built-in synthetic data, RGB only, and
//! evaluates it on held-out scenes with `posekit eval`'s metrics.
//!
//! ```text
//! cargo run --release --example train_keypoint_voting \
//!     [-- [--object NAME | --all] [--ablation] [--seeds K] [--epochs N] [--classic]]
//! ```
//!
//! By default it works in LINEMOD's regime, as PVNet and the paper do: one
//! network for one object (`--object`, default `duck`), rendered by the
//! generator's `linemod` preset (the object at 60–190 px in a 640×480
//! frame, seen from its upper hemisphere, with up to three other objects as
//! clutter; it appears once per frame, so the voting runs over one region).
//! The network trains on 128×128 crops around the object at the frame's own
//! scale, turned and scaled about it (`KeypointVotingRun::linemod`), and is
//! tested on the whole held-out frames. `--all` trains one network per
//! asymmetric object and prints the per-object table LINEMOD papers print.
//! `--ablation` also trains, on the same data and budget, the network
//! without the voting loss and PVNet's ResNet-18 design; `--seeds K` trains
//! the network with and without the voting loss K times each (training
//! seeds 1…K; PVNet's design once) and reports mean ± half the range.
//!
//! `--classic` is the harder benchmark instead: the generator's seven
//! objects (four of them symmetric) at 17 px, whole frames at 160×128,
//! one network for all (`KeypointVotingRun::cpu_tiny`).
//!
//! Everything goes under `target/posekit-examples/keypoint-voting/`
//! (`report.md`, `report.json`, each run's `run-*/test.csv` and its
//! `loss.png` and `validation-*.png` learning curves).

mod common;

use std::fmt::Write as _;
use std::path::Path;

use burn::module::Module;
use clap::Parser;
use posekit_data::synth::SplitSpec;
use posekit_data::synth::meshes::BuiltinObject;
use posekit_metrics::{HeadlineReport, PoseMetricsConfig, PoseRow};
use posekit_models::KeypointBackbone;
use posekit_train::Output;
use posekit_train::evaluate::evaluate_results_of;
use posekit_train::tasks::common::class_weights;
use posekit_train::tasks::keypoint_voting::{
    KeypointVotingRun, TrainedKeypointVoting, loss_term_gradients, make_batch, model_config,
};
use rand::SeedableRng;

/// The LINEMOD regime's data: 60 training scenes, 1 validation scene (the
/// best epoch), 10 test scenes, 10 frames each.
const LINEMOD_SPLITS: [SplitSpec<'static>; 3] = common::splits([60, 1, 10], 41);

/// The classic benchmark's data (as before: 60, 2, 6 scenes).
const CLASSIC_SPLITS: [SplitSpec<'static>; 3] = common::splits([60, 2, 6], 41);

/// Epochs of the LINEMOD regime's default run: the example within 20
/// minutes on 2 cores.
const LINEMOD_EPOCHS: usize = 13;

#[derive(Parser)]
struct Cli {
    /// The object of the LINEMOD regime (an asymmetric built-in object).
    #[arg(long, default_value = "duck")]
    object: String,
    /// One network per asymmetric object, and their mean.
    #[arg(long, conflicts_with = "object")]
    all: bool,
    /// Also train, on the same data and budget, the network without the
    /// voting loss and PVNet's ResNet-18 design.
    #[arg(long)]
    ablation: bool,
    /// Trainings of each run (seeds 1…K).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    seeds: u64,
    /// Epochs (LINEMOD regime; default 13).
    #[arg(long)]
    epochs: Option<usize>,
    /// The classic seven-object benchmark instead.
    #[arg(long, conflicts_with_all = ["all", "object"])]
    classic: bool,
}

fn main() {
    common::main(run);
}

/// One figure of a pooled row.
type Figure = fn(&Scored) -> f64;

/// A test run's figures.
#[derive(Debug, Clone)]
struct Scored {
    row: PoseRow,
    median_keypoint_px: f64,
    direction_cosine: f64,
    mask_recall: f64,
    mask_precision: f64,
    not_found: usize,
}

/// The run configurations: the default, and with `--ablation` its
/// variants (key, name, configuration).
fn runs(cli: &Cli) -> common::Runs<KeypointVotingRun> {
    let first = if cli.classic {
        KeypointVotingRun::cpu_tiny()
    } else {
        KeypointVotingRun::linemod(cli.epochs.unwrap_or(LINEMOD_EPOCHS))
    };
    common::with_variants(
        ("resnet50v2", "ResNet-50 v2 pyramid, voting loss", first),
        &[
            (
                "resnet50v2_no_voting_loss",
                "ResNet-50 v2 pyramid, no voting loss",
                |r| r.loss.voting_loss = false,
            ),
            ("pvnet_resnet18", "PVNet ResNet-18, voting loss", |r| {
                r.model.backbone = KeypointBackbone::PvnetResNet18
            }),
        ],
        cli.ablation,
    )
}

fn run() -> common::Result {
    let cli = Cli::parse();
    let root = common::output_dir("keypoint-voting");
    let t0 = std::time::Instant::now();
    let objects: Vec<String> = if cli.classic {
        vec!["classic".into()]
    } else if cli.all {
        BuiltinObject::ASYMMETRIC
            .iter()
            .map(|o| o.name().to_string())
            .collect()
    } else {
        vec![cli.object.clone()]
    };
    let runs = runs(&cli);
    let device = burn::tensor::Device::flex();
    let mut headline = HeadlineReport::new("train_keypoint_voting");
    let mut md = format!(
        "# Keypoint-voting network on held-out synthetic scenes\n\n{}\n\n\
         | object | run | seed | test instances | ADD(-S) < 10 % d | 2D proj. < 5 px | median keypoint error (px) | direction cosine | mask recall | mask precision | not found | epochs | training (s) |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        about(&cli)
    );
    // Per run key: every (object, seed)'s figures.
    let mut by_run: Vec<(&str, Vec<(String, Scored)>)> =
        runs.iter().map(|(key, _, _)| (*key, Vec::new())).collect();
    let mut balance_md = String::from(
        "\n## Loss balance\n\nEach weighted term of the loss on one batch of training crops (validation frames, the run's augmentation and class weighting) and the L2 norm of its gradient on the feature map the heads share, for a freshly initialised network and the trained one (`loss_term_gradients`).\n\n| object | run | network | term | value | gradient norm |\n|---|---|---|---|---:|---:|\n",
    );
    for object in &objects {
        let (data, obj_id) = write_data(&root, object, cli.classic)?;
        for (r, (key, name, config)) in runs.iter().enumerate() {
            // The design comparison trains once; the loss ablation, whose
            // claim needs the seeds' spread, `--seeds` times.
            let seeds = if *key == "pvnet_resnet18" {
                1
            } else {
                cli.seeds
            };
            for seed in 1..=seeds {
                let mut config = config.clone();
                config.train.seed = seed;
                if let Some(id) = obj_id {
                    config.objects = vec![id];
                }
                let tag = format!("{object}-{key}-seed{seed}");
                let run_dir = root.join(format!("run-{tag}"));
                common::fresh_dir(&run_dir)?;
                let t = std::time::Instant::now();
                let result = config.train(&data, &run_dir, false, Output::Auto)?;
                let train_s = t.elapsed().as_secs_f64();
                let trained = TrainedKeypointVoting::load(&run_dir, &device)?;
                let scored = score(&trained, &run_dir, &data, obj_id, &device)?;
                if seed == 1 {
                    balance_md.push_str(&balance(
                        trained,
                        &data,
                        &config,
                        result.state.epochs_done,
                        &format!("| {object} | {name} "),
                    )?);
                }
                writeln!(
                    md,
                    "| {object} | {name} | {seed} | {} | {:.1} % | {:.1} % | {:.2} | {:.3} | {:.1} % | {:.1} % | {} | {} | {train_s:.0} |",
                    scored.row.instances,
                    scored.row.add_or_add_s_below_diameter_fraction,
                    scored.row.proj_2d_below_threshold,
                    scored.median_keypoint_px,
                    scored.direction_cosine,
                    100.0 * scored.mask_recall,
                    100.0 * scored.mask_precision,
                    scored.not_found,
                    result.state.epochs_done,
                )?;
                eprintln!(
                    "{tag}: ADD(-S) {:.1} %, 2D projection {:.1} %, keypoints {:.2} px, {train_s:.0} s",
                    scored.row.add_or_add_s_below_diameter_fraction,
                    scored.row.proj_2d_below_threshold,
                    scored.median_keypoint_px,
                );
                by_run[r].1.push((object.clone(), scored));
            }
        }
    }
    summarise(&cli, &objects, &runs, &by_run, &mut md, &mut headline);
    md.push_str(&balance_md);
    common::write_reports(&root, md, headline, t0)
}

/// The loss-balance rows of run `trained` (trained with `config` for
/// `epochs` epochs), each starting with `prefix`.
fn balance(
    trained: TrainedKeypointVoting,
    data: &Path,
    config: &KeypointVotingRun,
    epochs: usize,
    prefix: &str,
) -> common::Result<String> {
    let ad = burn::tensor::Device::flex().autodiff();
    let samples = trained.samples(data, "val")?;
    let indices: Vec<usize> = (0..samples.samples.len().min(8)).collect();
    let fresh = model_config(&config.model, &samples).init(&ad);
    // The run's class weights come from its training frames; these are the
    // validation frames' (the same weighting).
    let maps = samples.label_maps();
    let refs: Vec<&[u8]> = maps.iter().map(Vec::as_slice).collect();
    let weights = class_weights(config.loss.class_weighting, &refs, samples.num_classes());
    let mut out = String::new();
    for (label, net, done) in [
        ("initial", fresh, 0),
        ("trained", trained.model.fork(&ad), epochs),
    ] {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let batch = make_batch(&samples, &indices, config.augment.as_ref(), &mut rng, &ad);
        let lambda = config.loss.lambda_pv(done);
        for t in loss_term_gradients(&net, batch, &config.loss, lambda, &weights) {
            out.push_str(&format!(
                "{prefix}| {label} | {} | {:.4} | {:.3e} |\n",
                t.term, t.value, t.feature_grad_norm
            ));
        }
    }
    Ok(out)
}

/// The report's first paragraph.
fn about(cli: &Cli) -> String {
    let cmd = "cargo run --release --example train_keypoint_voting";
    if cli.classic {
        format!(
            "`{cmd} -- --classic`: the built-in generator's seven objects, RGB only, whole frames at 160×128; one pose per object and test frame."
        )
    } else {
        format!(
            "`{cmd}`: LINEMOD's regime (the generator's `linemod` preset), one network per object, trained on 128×128 crops at the frame's own scale and tested on whole 640×480 frames; `posekit eval`'s metrics on {} held-out frames per object.",
            LINEMOD_SPLITS[2].scenes * 10
        )
    }
}

/// Writes the data of `object` (or the classic benchmark's) under `root`;
/// returns the dataset and, in the LINEMOD regime, the object's id.
fn write_data(
    root: &Path,
    object: &str,
    classic: bool,
) -> common::Result<(std::path::PathBuf, Option<u32>)> {
    if classic {
        let data = root.join("data-classic");
        common::write_default_data(&data, &CLASSIC_SPLITS)?;
        return Ok((data, None));
    }
    let (data, id, _) = common::write_linemod_data(root, object, &LINEMOD_SPLITS)?;
    Ok((data, Some(id)))
}

/// Scores run `trained` (at `run_dir`) on the test split of `data`: `posekit
/// eval`'s figures from its BOP results (`posekit eval --objects ID` in
/// the LINEMOD regime: the other objects are clutter), with the keypoints'
/// and the direction field's.
fn score(
    trained: &TrainedKeypointVoting,
    run_dir: &Path,
    data: &Path,
    obj_id: Option<u32>,
    device: &burn::tensor::Device,
) -> common::Result<Scored> {
    let (report, rows) = trained.test_split(data, "test", device)?;
    common::write_test_csv(run_dir, &rows)?;
    let csv = run_dir.join("test.csv");
    let only = obj_id.map(|id| [id]);
    let eval = evaluate_results_of(
        data,
        "test",
        &csv,
        PoseMetricsConfig::default(),
        only.as_ref().map(|o| o.as_slice()),
    )?;
    eval.plot(&run_dir.join("accuracy.png"))?;
    Ok(Scored {
        row: eval.report.all.clone(),
        median_keypoint_px: report.median_keypoint_px,
        direction_cosine: report.direction_cosine,
        mask_recall: report.mask_recall,
        mask_precision: report.mask_precision,
        not_found: eval.missed_instances,
    })
}

/// The mean rows (over objects, over seeds) and the headline figures.
fn summarise(
    cli: &Cli,
    objects: &[String],
    runs: &common::Runs<KeypointVotingRun>,
    by_run: &[(&str, Vec<(String, Scored)>)],
    md: &mut String,
    headline: &mut HeadlineReport,
) {
    let figures: [(&str, Figure); 4] = [
        ("add_or_add_s_10pct", |s| {
            s.row.add_or_add_s_below_diameter_fraction
        }),
        ("proj_2d_5px", |s| s.row.proj_2d_below_threshold),
        ("median_keypoint_px", |s| s.median_keypoint_px),
        ("direction_cosine", |s| s.direction_cosine),
    ];
    let several = objects.len() > 1 || cli.seeds > 1;
    if several {
        md.push_str(&format!(
            "\n## Mean ± half the range ({} object(s) × {} seed(s))\n\n\
             | run | ADD(-S) < 10 % d | 2D proj. < 5 px | median keypoint error (px) | direction cosine |\n|---|---:|---:|---:|---:|\n",
            objects.len(),
            cli.seeds
        ));
    }
    for ((key, name, _), (_, scored)) in runs.iter().zip(by_run) {
        // The first training of the first object: the run's own figures.
        if let Some((_, first)) = scored.first() {
            headline.pose_row(key, &first.row);
            headline.set(
                format!("{key}.median_keypoint_px"),
                first.median_keypoint_px,
            );
            headline.set(format!("{key}.direction_cosine"), first.direction_cosine);
            headline.set(format!("{key}.mask_recall"), 100.0 * first.mask_recall);
            headline.set(
                format!("{key}.mask_precision"),
                100.0 * first.mask_precision,
            );
            headline.set(format!("{key}.not_found"), first.not_found as f64);
        }
        if objects.len() > 1 {
            for object in objects {
                let rows: Vec<&Scored> = scored
                    .iter()
                    .filter(|(o, _)| o == object)
                    .map(|(_, s)| s)
                    .collect();
                for (figure, f) in &figures[..2] {
                    let v: Vec<f64> = rows.iter().map(|s| f(s)).collect();
                    headline.set(
                        format!("{key}.{object}.{figure}"),
                        common::mean_spread(&v).0,
                    );
                }
            }
        }
        if several {
            let mut cells = Vec::new();
            for (figure, f) in figures {
                let v: Vec<f64> = scored.iter().map(|(_, s)| f(s)).collect();
                let (mean, spread) = common::mean_spread(&v);
                headline.set(format!("{key}.{figure}_mean"), mean);
                headline.set(format!("{key}.{figure}_spread"), spread);
                cells.push(format!("{mean:.2} ± {spread:.2}"));
            }
            md.push_str(&format!("| {name} | {} |\n", cells.join(" | ")));
        }
    }
}
