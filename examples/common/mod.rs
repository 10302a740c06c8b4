//! What the examples share: the program's start and exit, their output
//! folder under `target/posekit-examples/`, and their generated dataset.

#![allow(dead_code)]

use std::error::Error;
use std::path::{Path, PathBuf};
use std::time::Instant;

use posekit_data::synth::{SplitSpec, SynthConfig, write_splits};

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

/// An example's result.
pub type Result<T = ()> = std::result::Result<T, Box<dyn Error>>;

/// The `train`, `val` and `test` splits of an example's data: `scenes`
/// scenes each, seeds `first_seed`, `+1`, `+2` (so the splits never share
/// a scene).
pub const fn splits(scenes: [usize; 3], first_seed: u64) -> [SplitSpec<'static>; 3] {
    [
        SplitSpec {
            name: "train",
            scenes: scenes[0],
            seed: first_seed,
        },
        SplitSpec {
            name: "val",
            scenes: scenes[1],
            seed: first_seed + 1,
        },
        SplitSpec {
            name: "test",
            scenes: scenes[2],
            seed: first_seed + 2,
        },
    ]
}

/// Trains the example's network on generated data, scores it on held-out
/// scenes, and with `--ablation` its variants on the same data and budget.
#[derive(clap::Parser)]
pub struct Ablation {
    /// Also train the ablation runs, on the same data and budget.
    #[arg(long)]
    pub ablation: bool,
}

/// An example's runs: the figures' key, the table's name and the
/// configuration.
pub type Runs<R> = Vec<(&'static str, &'static str, R)>;

/// A variant of an example's run: its key, its name, and the change to a
/// copy of the first run's configuration.
pub type Variant<R> = (&'static str, &'static str, fn(&mut R));

/// The example's run `first`, and with `--ablation` one run per variant.
pub fn runs<R: Clone>(first: (&'static str, &'static str, R), variants: &[Variant<R>]) -> Runs<R> {
    with_variants(
        first,
        variants,
        <Ablation as clap::Parser>::parse().ablation,
    )
}

/// The run `first`, and when `ablation` one run per variant (for an
/// example with flags of its own).
pub fn with_variants<R: Clone>(
    first: (&'static str, &'static str, R),
    variants: &[Variant<R>],
    ablation: bool,
) -> Runs<R> {
    let mut runs = vec![first.clone()];
    if ablation {
        for (key, name, change) in variants {
            let mut config = first.2.clone();
            change(&mut config);
            runs.push((key, name, config));
        }
    }
    runs
}

/// Runs the example's `run`: freed activation buffers kept for reuse
/// (`posekit_nn::alloc`), the kernels `POSEKIT_CONV` asks for
/// (`POSEKIT_CONV=burn`: burn's, `posekit_nn::ops`), and an error printed
/// on one line with exit code 1.
pub fn main(run: impl FnOnce() -> Result) {
    posekit_nn::alloc::keep_freed_memory();
    let kernels = posekit_nn::ops::ConvKernels::from_env();
    if let Err(e) = posekit_nn::ops::with_conv_kernels(kernels, run) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

/// `target/posekit-examples/NAME` of the checkout.
pub fn output_dir(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("target/posekit-examples")
        .join(name)
}

/// Writes `splits` of the generator configured by `base` into `data`,
/// printing each split's size; returns the seconds it took.
pub fn write_data(data: &Path, base: &SynthConfig, splits: &[SplitSpec<'_>]) -> Result<f64> {
    let t0 = Instant::now();
    for (split, w) in splits.iter().zip(write_splits(data, base, splits)?) {
        eprintln!(
            "{}: {} frames, {} instances",
            split.name, w.frames, w.instances
        );
    }
    Ok(t0.elapsed().as_secs_f64())
}

/// Writes `splits` of the generator's defaults with 10 frames per scene
/// (what most examples train on) into `data`; returns the seconds it took.
pub fn write_default_data(data: &Path, splits: &[SplitSpec<'_>]) -> Result<f64> {
    let base = SynthConfig {
        frames_per_scene: 10,
        ..SynthConfig::default()
    };
    write_data(data, &base, splits)
}

/// Writes `splits` of the generator's `linemod` preset around `object`
/// (one of the asymmetric built-in objects; 10 frames per scene) into
/// `root/data-OBJECT`; returns that folder, the object's id and the
/// seconds it took.
pub fn write_linemod_data(
    root: &Path,
    object: &str,
    splits: &[SplitSpec<'_>],
) -> Result<(PathBuf, u32, f64)> {
    use posekit_data::synth::meshes::BuiltinObject;
    if !BuiltinObject::ASYMMETRIC.iter().any(|o| o.name() == object) {
        return Err(format!(
            "--object {object}: not one of the asymmetric built-in objects ({})",
            BuiltinObject::ASYMMETRIC.map(|o| o.name()).join(", ")
        )
        .into());
    }
    let data = root.join(format!("data-{object}"));
    let base = SynthConfig {
        frames_per_scene: 10,
        ..SynthConfig::linemod(object)
    };
    let s = write_data(&data, &base, splits)?;
    let catalog = posekit_data::bop::BopDataset::open(&data)?
        .catalog()?
        .unwrap_or_default();
    let id = catalog
        .id(object)
        .ok_or_else(|| format!("{}: no object named {object}", data.display()))?;
    Ok((data, id, s))
}

/// The part of an example's command line after its name, for its report:
/// `""` without flags, else ` -- ` and the flags joined by spaces.
pub fn flags_suffix(flags: &[String]) -> String {
    if flags.is_empty() {
        String::new()
    } else {
        format!(" -- {}", flags.join(" "))
    }
}

/// Where an example works and what it has done so far.
pub struct Setup {
    /// `target/posekit-examples/NAME`.
    pub root: PathBuf,
    /// Its generated dataset, `root/data`.
    pub data: PathBuf,
    /// When the example started.
    pub t0: Instant,
    /// Seconds writing the dataset took.
    pub data_s: f64,
}

impl Setup {
    /// The root, the dataset, the start and the data's seconds.
    pub fn parts(self) -> (PathBuf, PathBuf, Instant, f64) {
        (self.root, self.data, self.t0, self.data_s)
    }
}

/// Starts example `name`: its folder, and `splits` of the generator's
/// defaults with 10 frames per scene written into `root/data`.
pub fn setup(name: &str, splits: &[SplitSpec<'_>]) -> Result<Setup> {
    let root = output_dir(name);
    let data = root.join("data");
    let t0 = Instant::now();
    let data_s = write_default_data(&data, splits)?;
    Ok(Setup {
        root,
        data,
        t0,
        data_s,
    })
}

/// Trains run `k` of an example into a fresh `root/run-K` with `train`;
/// returns the run directory, what `train` returned and its seconds.
pub fn train_run<T>(
    root: &Path,
    k: usize,
    train: impl FnOnce(&Path) -> std::result::Result<T, posekit_train::TrainError>,
) -> Result<(PathBuf, T, f64)> {
    let dir = root.join(format!("run-{k}"));
    fresh_dir(&dir)?;
    let t0 = Instant::now();
    let out = train(&dir)?;
    Ok((dir, out, t0.elapsed().as_secs_f64()))
}

/// Ends an example that started at `t0`: its total time appended to the
/// Markdown report `md`, which is written to `root/report.md` and
/// printed, and its headline figures to `root/report.json`.
pub fn write_reports(
    root: &Path,
    mut md: String,
    mut headline: posekit_metrics::HeadlineReport,
    t0: Instant,
) -> Result {
    md.push_str(&format!("\nTotal {:.0} s.\n", t0.elapsed().as_secs_f64()));
    std::fs::write(root.join("report.md"), &md)?;
    headline.seconds = t0.elapsed().as_secs_f64();
    headline.write(&root.join("report.json"))?;
    println!("{md}");
    Ok(())
}

/// The start of an example's Markdown report: its `title`, the command
/// that makes it (`example`, with ` -- --ablation` when `ablation`), what
/// it trains on and the data's time, then the results table's header.
pub fn report_start(
    title: &str,
    example: &str,
    ablation: bool,
    about: &str,
    data_s: f64,
    columns: &[&str],
) -> String {
    let flag = if ablation { " -- --ablation" } else { "" };
    let align: Vec<&str> = std::iter::once("---")
        .chain(columns[1..].iter().map(|_| "---:"))
        .collect();
    format!(
        "# {title}\n\n`cargo run --release --example {example}{flag}`: {about} Data {data_s:.0} s.\n\n| {} |\n|{}|\n",
        columns.join(" | "),
        align.join("|")
    )
}

/// Writes a run's BOP results on the test split to `run_dir/test.csv`.
pub fn write_test_csv(run_dir: &Path, rows: &[posekit_data::bop::BopResult]) -> Result {
    Ok(posekit_data::bop::write_results_csv(
        rows,
        &run_dir.join("test.csv"),
    )?)
}

/// Mean ± half the range of `v`.
pub fn mean_spread(v: &[f64]) -> (f64, f64) {
    let mean = v.iter().sum::<f64>() / v.len().max(1) as f64;
    let lo = v.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (mean, (hi - lo) / 2.0)
}

/// Removes `dir` if it exists, so that a run starts from nothing.
pub fn fresh_dir(dir: &Path) -> Result {
    if dir.exists() {
        std::fs::remove_dir_all(dir)?;
    }
    Ok(())
}
