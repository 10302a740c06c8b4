//! How precise must the voted keypoints be? EPnP on the ground-truth
//! keypoints of held-out synthetic frames, each keypoint moved by Gaussian
//! noise of σ pixels, scored with the keypoint-voting targets' metrics
//! (ADD(-S) below 10 % of the diameter, 2D projection below 5 px at the
//! frame's own 640×480), at several network input sizes.
//!
//! ```text
//! cargo run --release --example keypoint_noise_budget [-- --linemod OBJECT]
//! ```
//!
//! No network is involved: this is the ceiling any keypoint network reaches
//! at a given keypoint error, so it says which input size a target needs.
//! It renders the test split of `train_keypoint_voting -- --classic` (same
//! scenes and seed), or with `--linemod OBJECT` that of the example's
//! LINEMOD regime for that object (its 640×480 frames, that object alone
//! scored), under `target/posekit-examples/keypoint-noise-budget/` and
//! writes `report.md` there.

mod common;

use std::collections::BTreeSet;
use std::fmt::Write as _;

use nalgebra::Point2;
use posekit_data::bop::BopDataset;
use posekit_data::synth::{SplitSpec, SynthConfig, write_splits};
use posekit_geometry::pnp::epnp;
use posekit_metrics::pose_errors::{add_or_add_s_m, proj_2d_px};
use posekit_train::tasks::keypoint_voting::{
    KeypointDataset, KeypointInputConfig, KeypointVotingRun,
};
use rand::{RngExt, SeedableRng, rngs::StdRng};

/// `train_keypoint_voting -- --classic`'s test split.
const TEST: SplitSpec<'static> = SplitSpec {
    name: "test",
    scenes: 6,
    seed: 43,
};

/// `train_keypoint_voting`'s test split in the LINEMOD regime.
const LINEMOD_TEST: SplitSpec<'static> = SplitSpec {
    name: "test",
    scenes: 10,
    seed: 43,
};

#[derive(clap::Parser)]
struct Cli {
    /// The LINEMOD regime's test frames of this object instead.
    #[arg(long)]
    linemod: Option<String>,
}

/// Keypoint noise, pixels of the network input.
const SIGMAS: [f64; 7] = [0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0];

/// Input sizes: `cpu_tiny`'s, twice it, and the paper's.
const INPUTS: [(usize, usize); 3] = [(160, 128), (320, 256), (640, 480)];

/// A draw from N(0, σ²) (Box–Muller).
fn gaussian(rng: &mut StdRng, sigma: f64) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random_range(0.0..1.0);
    sigma * (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// ADD(-S) and 2D-projection pass rates (fractions) and the instances
/// scored, one per object and frame as `posekit eval` scores keypoint voting.
fn pass_rates(data: &KeypointDataset, sigma: f64, rng: &mut StdRng) -> (f64, f64, usize) {
    let (mut n, mut add_ok, mut proj_ok) = (0usize, 0usize, 0usize);
    for s in &data.samples {
        let mut seen = BTreeSet::new();
        for inst in s.instances.iter().filter(|t| seen.insert(t.class)) {
            let class = usize::from(inst.class) - 1;
            let model = &data.models[class];
            let noisy: Vec<Point2<f64>> = inst
                .keypoints
                .iter()
                .map(|p| Point2::new(p.x + gaussian(rng, sigma), p.y + gaussian(rng, sigma)))
                .collect();
            n += 1;
            let Ok(pose) = epnp(&data.keypoints[class], &noisy, &s.intrinsics) else {
                continue;
            };
            add_ok +=
                usize::from(add_or_add_s_m(&pose, &inst.pose, model) < 0.1 * model.diameter_m());
            let px = proj_2d_px(&pose, &inst.pose, model, &s.intrinsics).unwrap_or(f64::INFINITY);
            proj_ok += usize::from(px / s.scale < 5.0);
        }
    }
    let frac = |k: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    (frac(add_ok), frac(proj_ok), n)
}

fn main() {
    // `POSEKIT_CONV=burn` runs the example on burn's kernels (`posekit_nn::ops`).
    let kernels = posekit_nn::ops::ConvKernels::from_env();
    if let Err(e) = posekit_nn::ops::with_conv_kernels(kernels, run) {
        eprintln!("error: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let cli = <Cli as clap::Parser>::parse();
    let root = common::output_dir("keypoint-noise-budget");
    let data = root.join("data");
    let (base, split, inputs, flag) = match &cli.linemod {
        Some(object) => (
            SynthConfig {
                frames_per_scene: 10,
                ..SynthConfig::linemod(object)
            },
            LINEMOD_TEST,
            &INPUTS[2..],
            format!(" -- --linemod {object}"),
        ),
        None => (
            SynthConfig {
                frames_per_scene: 10,
                ..SynthConfig::default()
            },
            TEST,
            &INPUTS[..],
            String::new(),
        ),
    };
    common::fresh_dir(&data)?;
    write_splits(&data, &base, &[split])?;
    let ds = BopDataset::open(&data)?;
    let class_ids = match &cli.linemod {
        Some(object) => {
            let catalog = ds.catalog()?.unwrap_or_default();
            let id = catalog
                .id(object)
                .ok_or_else(|| format!("--linemod {object}: no built-in object of that name"))?;
            vec![id]
        }
        None => ds.object_ids(),
    };
    let settings = KeypointVotingRun::cpu_tiny().keypoints;
    let mut md = String::new();
    writeln!(
        md,
        "# Keypoint precision the keypoint-voting targets need\n\n`cargo run --release --example keypoint_noise_budget{flag}`: EPnP on the ground-truth keypoints ({} per object, the run's choice) of `train_keypoint_voting`'s test split, each moved by N(0, σ²) pixels of the network input; one instance per object and frame.\n",
        settings.num_keypoints
    )?;
    for &(width, height) in inputs {
        let input = KeypointInputConfig { width, height };
        let set = KeypointDataset::from_bop(&data, "test", &class_ids, &settings, &input)?;
        let mut pixels: Vec<usize> = set
            .samples
            .iter()
            .flat_map(|s| {
                (1..=s.instances.len()).map(|slot| {
                    s.instance_map
                        .iter()
                        .filter(|&&v| usize::from(v) == slot)
                        .count()
                })
            })
            .collect();
        pixels.sort_unstable();
        let median = pixels.get(pixels.len() / 2).copied().unwrap_or(0);
        writeln!(
            md,
            "\n## Input {width}×{height} (median instance {median} pixels)\n\n| σ (input px) | σ (640×480 px) | ADD(-S) < 10 % d | 2D proj. < 5 px | instances |\n|---:|---:|---:|---:|---:|"
        )?;
        let scale = set.samples.first().map_or(1.0, |s| s.scale);
        for sigma in SIGMAS {
            let mut rng = StdRng::seed_from_u64(1);
            let (add, proj, n) = pass_rates(&set, sigma, &mut rng);
            writeln!(
                md,
                "| {sigma} | {:.2} | {:.1} % | {:.1} % | {n} |",
                sigma / scale,
                100.0 * add,
                100.0 * proj
            )?;
        }
    }
    std::fs::write(root.join("report.md"), &md)?;
    println!("{md}");
    Ok(())
}
