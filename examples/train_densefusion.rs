//! Trains the UAV system's pose network (the UAV-system paper: DenseFusion with the
//! ResNet-18-PPM-RRB colour stream, then its iterative refiner) from nothing
//! on the built-in synthetic data and evaluates it on held-out scenes.
//!
//! ```text
//! cargo run --release --example train_densefusion [-- --variant plain|rrb|both] [--seeds K] [--config SETTINGS.json]
//! ```
//!
//! It writes a BOP dataset with three splits rendered from different seeds
//! (`train`, `val` for DenseFusion's schedule and the best epoch, `test`
//! held out), trains the CPU configuration (`DenseFusionRun::cpu_tiny`) on
//! flex, predicts the test split with the estimator alone ("per") and after
//! refinement ("iter"), and evaluates both with every pose metric, as
//! `posekit eval` does. `--variant both` trains the paper's RRB stream and
//! plain DenseFusion one after the other and prints them side by side;
//! `--seeds K` trains each variant K times on the same data, with the
//! run's training seed and the K − 1 after it (the first run is the
//! default one), and adds their mean and spread; `--config SETTINGS.json`
//! merges a partial settings file (the `posekit train densefusion --config`
//! format, JSON only) over `DenseFusionRun::cpu_tiny` (the variant flag
//! still chooses the colour stream).
//! Everything goes under `target/posekit-examples/densefusion/`, with a
//! Markdown report (`report.md`: pooled and per-object figures) that points
//! to the plots, and the headline figures in `report.json`
//! ([`HeadlineReport`]; `scripts/results.sh` compares them with
//! `docs/results.md`).

mod common;

use std::time::Instant;

use posekit_data::bop::{BopDataset, write_results_csv};
use posekit_data::synth::{SplitSpec, SynthConfig};
use posekit_metrics::HeadlineReport;
use posekit_metrics::PoseMetricsConfig;
use posekit_metrics::report::PoseRow;
use posekit_models::ColorStreamVariant;
use posekit_train::Output;
use posekit_train::evaluate::evaluate_results;
use posekit_train::settings::merged_over;
use posekit_train::tasks::densefusion::{DenseFusionRun, TrainedDenseFusion};

/// The example's data: scenes and seed per split, 10 frames per scene.
const SPLITS: [SplitSpec<'static>; 3] = common::splits([30, 3, 6], 1);

fn main() {
    common::main(run);
}

/// Trains DenseFusion (estimator and refiner) on generated data and scores it on held-out scenes.
#[derive(clap::Parser)]
struct Cli {
    /// The colour stream: the paper's ResNet-18-PPM-RRB (`rrb`),
    /// DenseFusion's own (`plain`), or both, one after the other.
    #[arg(long, value_enum, default_value = "rrb")]
    variant: VariantChoice,
    /// Training runs per variant: the configured seed and the `K − 1`
    /// after it.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    seeds: u64,
    /// Settings merged over `DenseFusionRun::cpu_tiny` (JSON; a partial
    /// file sets only what it names).
    #[arg(long, value_name = "SETTINGS.json")]
    config: Option<std::path::PathBuf>,
}

#[derive(Clone, Copy, clap::ValueEnum)]
enum VariantChoice {
    Rrb,
    Plain,
    Both,
}

/// What the command line asks for.
struct Args {
    variants: Vec<(&'static str, ColorStreamVariant)>,
    /// Training runs per variant.
    seeds: u64,
    /// The run's settings: `cpu_tiny`, with `--config FILE` merged over it.
    config: DenseFusionRun,
}

fn args() -> Result<Args, Box<dyn std::error::Error>> {
    let cli: Cli = clap::Parser::parse();
    let mut config = DenseFusionRun::cpu_tiny();
    if let Some(path) = &cli.config {
        let shown = path.display();
        let text = std::fs::read_to_string(path).map_err(|e| format!("{shown}: {e}"))?;
        let partial = serde_json::from_str(&text).map_err(|e| format!("{shown}: {e}"))?;
        config = merged_over(&config, partial).map_err(|e| format!("{shown}: {e}"))?;
    }
    let rrb = ("rrb", ColorStreamVariant::RrbFusion);
    let plain = ("plain", ColorStreamVariant::PlainDenseFusion);
    let variants = match cli.variant {
        VariantChoice::Rrb => vec![rrb],
        VariantChoice::Plain => vec![plain],
        VariantChoice::Both => vec![rrb, plain],
    };
    Ok(Args {
        variants,
        seeds: cli.seeds,
        config,
    })
}

const POOLED_HEADER: &str = "| run | instances | ADD-S AUC | ADD-S < 2 cm | ADD(-S) AUC | ADD(-S) < 10% d | median ADD-S (cm) | median rotation (°) |\n|---|---:|---:|---:|---:|---:|---:|---:|";

fn row(name: &str, r: &PoseRow) -> String {
    format!(
        "| {name} | {} | {:.1} | {:.1} | {:.1} | {:.1} | {:.2} | {:.1} |",
        r.instances,
        r.auc_add_s,
        r.add_s_below_threshold,
        r.auc_add_or_add_s,
        r.add_or_add_s_below_diameter_fraction,
        r.median_add_s_m * 100.0,
        r.median_rotation_deg
    )
}

/// One figure of a pooled row.
type Figure = fn(&PoseRow) -> f64;

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let args = args()?;
    let root = common::output_dir("densefusion");
    let data = root.join("data");
    let t0 = Instant::now();
    let base = SynthConfig {
        frames_per_scene: 10,
        ..SynthConfig::default()
    };
    common::write_data(&data, &base, &SPLITS)?;
    let dataset = BopDataset::open(&data)?;
    let catalog = dataset.catalog()?.unwrap_or_default();
    // The objects models_info.json declares symmetric, by name.
    let symmetric = dataset
        .models_info()
        .iter()
        .filter(|(_, info)| info.is_symmetric())
        .map(|(&id, _)| catalog.name(id))
        .collect::<Vec<_>>()
        .join(", ");
    let device = burn::tensor::Device::flex();
    let mut pooled = vec![POOLED_HEADER.to_string()];
    let mut objects = String::new();
    let mut headline = HeadlineReport::new("train_densefusion");
    // Per variant and stage: the pooled rows of every seed.
    let mut by_seed: Vec<(String, Vec<PoseRow>)> = Vec::new();
    for (name, variant) in &args.variants {
        for k in 0..args.seeds {
            let run_name = if args.seeds == 1 {
                name.to_string()
            } else {
                format!("{name}-seed{}", args.config.train.seed + k)
            };
            let run_dir = root.join(format!("run-{run_name}"));
            common::fresh_dir(&run_dir)?;
            let mut config = args.config.clone();
            config.model.color.variant = *variant;
            config.train.seed += k;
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
                pooled.push(row(&format!("{run_name} {stage}"), &eval.report.all));
                objects.push_str(&format!(
                    "\n### {run_name} {stage}\n\n{}\n",
                    POOLED_HEADER.replacen("| run |", "| object |", 1)
                ));
                // The figures of a variant and stage; the first seed's (the
                // default run's) go to report.json as they are.
                let key = format!("{name}.{stage}");
                for r in &eval.report.objects {
                    let object = r.object_id.map_or(r.name.clone(), |id| catalog.name(id));
                    objects.push_str(&row(&object, r));
                    objects.push('\n');
                    if k == 0 {
                        headline.pose_row(&format!("{key}.{object}"), r);
                    }
                }
                if k == 0 {
                    headline.pose_row(&key, &eval.report.all);
                }
                match by_seed.iter_mut().find(|(seen, _)| *seen == key) {
                    Some((_, rows)) => rows.push(eval.report.all.clone()),
                    None => by_seed.push((key, vec![eval.report.all.clone()])),
                }
            }
            eprintln!(
                "{run_name}: {} training and {} validation samples, {} epochs in {train_s:.0}s ({:.1}s per epoch); run directory {}",
                result.train_samples,
                result.valid_samples,
                result.state.epochs_done,
                train_s / result.state.epochs_done.max(1) as f64,
                run_dir.display()
            );
        }
    }
    let mut spread_table = String::new();
    if args.seeds > 1 {
        spread_table.push_str(&format!(
            "\n## Over {} training seeds (mean ± half the range)\n\n\
             | run | ADD-S AUC | ADD-S < 2 cm | ADD(-S) < 10% d | median rotation (°) |\n|---|---:|---:|---:|---:|\n",
            args.seeds
        ));
        for (key, rows) in &by_seed {
            let figures: [(&str, Figure); 4] = [
                ("add_s_auc", |r| r.auc_add_s),
                ("add_s_2cm", |r| r.add_s_below_threshold),
                ("add_or_add_s_10pct", |r| {
                    r.add_or_add_s_below_diameter_fraction
                }),
                ("median_rotation_deg", |r| r.median_rotation_deg),
            ];
            let mut cells = Vec::new();
            for (figure, f) in figures {
                let (mean, spread) = common::mean_spread(&rows.iter().map(f).collect::<Vec<_>>());
                headline.set(format!("{key}.{figure}_mean"), mean);
                headline.set(format!("{key}.{figure}_spread"), spread);
                cells.push(format!("{mean:.1} ± {spread:.1}"));
            }
            spread_table.push_str(&format!("| {key} | {} |\n", cells.join(" | ")));
        }
    }
    let total_s = t0.elapsed().as_secs_f64();
    headline.seconds = total_s;
    let report = format!(
        "# DenseFusion on held-out synthetic scenes\n\n\
         `cargo run --release --example train_densefusion`: {} test frames of the built-in \
         generator's seven objects, all instances pooled; \"per\" is the estimator's most \
         confident hypothesis, \"iter\" after the refiner. ADD(-S) is ADD-S on the objects \
         declared symmetric ({symmetric}) and ADD on the others; the rotation error is the angle \
         to the annotated rotation, blind to symmetry, so on the symmetric objects it says \
         little. Total time {total_s:.0} s.\n\n{}\n{spread_table}\n\
         ## Per object\n{objects}\n\
         Per run directory: `loss.png` (training loss and validation distance), \
         `accuracy-per.png` and `accuracy-iter.png` (accuracy vs. threshold), `test-*.csv` \
         (BOP results), `epochs.csv`, `config.json`. The headline figures are in `report.json`.\n",
        SPLITS[2].scenes * 10,
        pooled.join("\n")
    );
    std::fs::write(root.join("report.md"), &report)?;
    headline.write(&root.join("report.json"))?;
    println!("\n{}\n{spread_table}", pooled.join("\n"));
    println!(
        "\ntotal {total_s:.0}s; report: {}",
        root.join("report.md").display()
    );
    Ok(())
}
