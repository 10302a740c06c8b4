//! Trains the multi-task VGG16 pose network (the multi-task VGG paper: direct translation
//! and quaternion regression from the image and the object's mask, with a
//! mask decoder and the per-axis weighted loss) from nothing on the
//! built-in synthetic data and evaluates it on held-out scenes.
//!
//! ```text
//! cargo run --release --example train_multitask_vgg \
//!     [-- [--object NAME] [--ablation] [--epochs N] [--classic]]
//! ```
//!
//! By default it works in LINEMOD's regime, as the paper's Table I does:
//! one network for one object (`--object`, an asymmetric built-in object,
//! default `duck`), rendered by the generator's `linemod` preset (the
//! object spanning 10–30 % of a 640×480 frame, seen from its upper
//! hemisphere within 45° of upright, with up to three other objects as
//! clutter). The network (`MultiTaskVggRun::linemod`) sees the whole frame
//! at 160×120 with the object's visible mask (standing in for the paper's
//! Mask R-CNN) and is scored on the held-out frames with `posekit eval`'s
//! ADD AUC over 0–10 cm (the paper's metric) for that object. Every epoch's
//! log line, `metrics.jsonl` and the `validation-*.png` plots carry the
//! rotation and translation errors apart: their medians, and the ADD AUC
//! with the true rotation (`auc_add_true_rotation`: what the translation
//! alone costs) and with the true translation (`auc_add_true_translation`).
//!
//! `--ablation` also trains, on the same data and budget, the paper's
//! per-axis weights from the labels' mean size (the default weighs each
//! axis by its spread), the plain MSE, and the network without its mask
//! branch and decoder (the image outside the mask set to the mean colour).
//! `--epochs N` sets the budget. `--classic` is the harder benchmark
//! instead: the generator's seven objects (three symmetric) in any
//! rotation, one network for all (`MultiTaskVggRun::cpu_tiny`).
//!
//! Everything goes under `target/posekit-examples/multitask-vgg/`
//! (`report.md`, `report.json`, each run's `run-*/test.csv`, `loss.png`
//! and `validation-*.png`).

mod common;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use clap::Parser;
use posekit_data::synth::SplitSpec;
use posekit_metrics::{HeadlineReport, PoseMetricsConfig};
use posekit_models::MaskInput;
use posekit_train::Output;
use posekit_train::evaluate::evaluate_results_of;
use posekit_train::tasks::multitask_vgg::{
    AxisWeighting, MultiTaskVggRun, PoseErrorSplit, TrainedMultiTaskVgg, auc_of_add,
    predict_samples,
};

/// The LINEMOD regime's data: 300 training scenes, 10 validation scenes
/// (the best epoch), 10 test scenes, 10 frames each. Three times the
/// classic benchmark's frames for the same steps: with 100 scenes and 40
/// epochs the training loss kept falling while the validation translation
/// stayed 5–7 cm off.
const LINEMOD_SPLITS: [SplitSpec<'static>; 3] = common::splits([300, 10, 10], 61);

/// The classic benchmark's data (as before: 100, 4, 10 scenes).
const CLASSIC_SPLITS: [SplitSpec<'static>; 3] = common::splits([100, 4, 10], 21);

/// Epochs of the LINEMOD regime's default run: the example within 20
/// minutes on 2 cores.
const LINEMOD_EPOCHS: usize = 16;

#[derive(Parser)]
struct Cli {
    /// The object of the LINEMOD regime (an asymmetric built-in object).
    #[arg(long, default_value = "duck")]
    object: String,
    /// Also train, on the same data and budget, the paper's mean-size
    /// axis weights, plain MSE, and the network without its mask branch.
    #[arg(long)]
    ablation: bool,
    /// Epochs (default: 16 in the LINEMOD regime, 8 for `--classic`).
    #[arg(long)]
    epochs: Option<usize>,
    /// The classic seven-object benchmark instead.
    #[arg(long, conflicts_with = "object")]
    classic: bool,
}

fn main() {
    common::main(run);
}

/// The runs: the default, and with `--ablation` its variants.
fn runs(cli: &Cli) -> common::Runs<MultiTaskVggRun> {
    let mut first = if cli.classic {
        MultiTaskVggRun::cpu_tiny()
    } else {
        MultiTaskVggRun::linemod(LINEMOD_EPOCHS)
    };
    if let Some(e) = cli.epochs {
        first.train.epochs = e;
    }
    let first_name = if cli.classic {
        "mean-size weights + mask branch + decoder"
    } else {
        "spread weights + mask branch + decoder"
    };
    let mut variants: Vec<common::Variant<MultiTaskVggRun>> = Vec::new();
    if !cli.classic {
        variants.push((
            "mean_size_weights",
            "mean-size weights (the paper's) + mask branch + decoder",
            |r| r.loss.weighting = AxisWeighting::PerAxis,
        ));
    }
    variants.push(("plain_mse", "plain MSE + mask branch + decoder", |r| {
        r.loss.weighting = AxisWeighting::Plain
    }));
    variants.push(("no_mask_branch", "no mask branch, no decoder", |r| {
        r.model.mask_input = MaskInput::MaskedImage;
        r.model.decoder = false;
    }));
    common::with_variants(("main", first_name, first), &variants, cli.ablation)
}

/// Writes the example's data; returns its root, the target object's id
/// (none for `--classic`) and the seconds it took.
fn write_data(root: &Path, cli: &Cli) -> common::Result<(PathBuf, Option<u32>, f64)> {
    if cli.classic {
        let data = root.join("data-classic");
        let s = common::write_default_data(&data, &CLASSIC_SPLITS)?;
        return Ok((data, None, s));
    }
    let (data, id, s) = common::write_linemod_data(root, &cli.object, &LINEMOD_SPLITS)?;
    Ok((data, Some(id), s))
}

fn run() -> common::Result {
    let cli = Cli::parse();
    let root = common::output_dir("multitask-vgg");
    let t0 = std::time::Instant::now();
    let (data, obj_id, data_s) = write_data(&root, &cli)?;
    let device = burn::tensor::Device::flex();
    let mut headline = HeadlineReport::new("train_multitask_vgg");
    let regime = match obj_id {
        Some(_) => format!(
            "LINEMOD's regime (the generator's `linemod` preset) around the {}, one network \
             for it, whole frames at 160×120 with its visible mask; `posekit eval`'s ADD AUC \
             (0–10 cm) for that object",
            cli.object
        ),
        None => "the classic benchmark: the generator's seven objects (three symmetric), any \
                 rotation, one network for all at 160×120; ADD AUC (0–10 cm, ADD for every \
                 object) per object and their mean"
            .into(),
    };
    let mut flags = Vec::new();
    if cli.classic {
        flags.push("--classic".to_string());
    } else if cli.object != "duck" {
        flags.push(format!("--object {}", cli.object));
    }
    if cli.ablation {
        flags.push("--ablation".into());
    }
    if let Some(e) = cli.epochs {
        flags.push(format!("--epochs {e}"));
    }
    let flags = common::flags_suffix(&flags);
    let mut md = format!(
        "# Multi-task VGG16 pose network on held-out synthetic scenes\n\n\
         `cargo run --release --example train_multitask_vgg{flags}`: {regime}. Data {data_s:.0} s.\n\n\
         | run | test instances | ADD AUC | ADD AUC, true rotation | ADD AUC, true translation | ADD(-S) < 10 % d | median rotation (°) | median translation (cm) | of it: depth (cm) | across (cm) | epochs (best) | training (s) |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n"
    );
    let mut curves = String::from(
        "\n## Learning curves (validation split)\n\n\
         | run | epoch | train loss | ADD AUC | ADD AUC, true rotation | ADD AUC, true translation | median rotation (°) | median translation (cm) | of it: depth (cm) | across (cm) | mask IoU | seconds |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
    );
    let mut details = String::new();
    for (k, (key, name, config)) in runs(&cli).iter().enumerate() {
        let mut config = config.clone();
        if let Some(id) = obj_id {
            config.objects = vec![id];
        }
        let run_dir = root.join(format!("run-{k}"));
        common::fresh_dir(&run_dir)?;
        let t = std::time::Instant::now();
        let result = config.train(&data, &run_dir, false, Output::Auto)?;
        let train_s = t.elapsed().as_secs_f64();
        let trained = TrainedMultiTaskVgg::load(&run_dir, &device)?;
        // One inference over the test instances serves both the BOP rows
        // and the rotation and translation scored apart.
        let samples = trained.samples(&data, "test")?;
        let poses = predict_samples(&trained.model, &samples, &device)?.poses;
        common::write_test_csv(&run_dir, &trained.results_of(&samples, &poses))?;
        let ids = obj_id.map(|id| vec![id]);
        let eval = evaluate_results_of(
            &data,
            "test",
            &run_dir.join("test.csv"),
            PoseMetricsConfig::default(),
            ids.as_deref(),
        )?;
        eval.plot(&run_dir.join("accuracy.png"))?;
        // The rotation and the translation apart (each with the other
        // half of the pose taken true).
        let split = PoseErrorSplit::of(&samples, &poses);
        let auc_true_r = auc_of_add(&samples, &split.add_true_rotation_m)?.2;
        let auc_true_t = auc_of_add(&samples, &split.add_true_translation_m)?.2;
        let r = &eval.report;
        // The paper's figure: the ADD AUC of the object (the mean over
        // objects for the classic benchmark).
        let add_auc = if obj_id.is_some() {
            r.all.auc_add
        } else {
            r.mean.auc_add
        };
        headline
            .pose_row(&format!("{key}.all"), &r.all)
            .set(format!("{key}.add_auc"), add_auc)
            .set(format!("{key}.add_auc_true_rotation"), auc_true_r)
            .set(format!("{key}.add_auc_true_translation"), auc_true_t)
            .set(
                format!("{key}.median_translation_cm"),
                r.all.median_translation_m * 100.0,
            );
        let best = result.state.best.map_or("–".into(), |(_, e)| e.to_string());
        writeln!(
            md,
            "| {name} | {} | {add_auc:.1} | {auc_true_r:.1} | {auc_true_t:.1} | {:.1} % | {:.1} | {:.2} | {:.2} | {:.2} | {} ({best}) | {train_s:.0} |",
            r.all.instances,
            r.all.add_or_add_s_below_diameter_fraction,
            r.all.median_rotation_deg,
            r.all.median_translation_m * 100.0,
            split.median_depth_m * 100.0,
            split.median_lateral_m * 100.0,
            result.state.epochs_done,
        )?;
        for e in &result.state.epochs {
            let get = |k: &str, digits: usize| {
                e.valid
                    .get(k)
                    .map_or("–".into(), |v| format!("{v:.digits$}"))
            };
            writeln!(
                curves,
                "| {name} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.0} |",
                e.epoch,
                e.train_loss.map_or("–".into(), |l| format!("{l:.3}")),
                get("auc_add_all", 1),
                get("auc_add_true_rotation", 1),
                get("auc_add_true_translation", 1),
                get("median_rotation_deg", 1),
                get("median_translation_cm", 2),
                get("median_depth_cm", 2),
                get("median_lateral_cm", 2),
                get("mask_iou", 3),
                e.seconds
            )?;
        }
        write!(
            details,
            "\n## {name}\n\n{} training and {} validation samples; label weights ω̃: translation \
             {:?}, rotation {:?}; run directory `run-{k}`.\n\n{}",
            result.train_samples,
            result.valid_samples,
            rounded(&result.weights.translation),
            rounded(&result.weights.rotation),
            r.to_markdown()
        )?;
        eprintln!(
            "{name}: {} epochs in {train_s:.0}s, test ADD AUC {add_auc:.1} (true rotation {auc_true_r:.1}, true translation {auc_true_t:.1})",
            result.state.epochs_done
        );
    }
    md.push_str(&curves);
    md.push_str(&details);
    common::write_reports(&root, md, headline, t0)
}

/// `w` rounded to three decimals, for the report.
fn rounded(w: &[f64]) -> Vec<f64> {
    w.iter().map(|v| (v * 1000.0).round() / 1000.0).collect()
}
