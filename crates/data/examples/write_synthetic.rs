//! Writes a synthetic BOP dataset with the built-in generator.
//!
//! `cargo run --release -p posekit-data --example write_synthetic -- OUT_DIR [SCENES FRAMES SEED]`

use std::path::PathBuf;
use std::time::Instant;

use posekit_data::synth::{SynthConfig, SyntheticGenerator};

fn main() {
    let mut args = std::env::args().skip(1);
    let Some(out) = args.next().map(PathBuf::from) else {
        eprintln!("usage: write_synthetic OUT_DIR [SCENES FRAMES SEED]");
        std::process::exit(2);
    };
    let mut number = |name: &str, default: u64| -> u64 {
        match args.next() {
            None => default,
            Some(v) => v.parse().unwrap_or_else(|_| {
                eprintln!("error: {name} '{v}' is not a non-negative integer");
                std::process::exit(2)
            }),
        }
    };
    let config = SynthConfig {
        scenes: number("SCENES", 2) as usize,
        frames_per_scene: number("FRAMES", 10) as usize,
        seed: number("SEED", 0),
        ..SynthConfig::default()
    };
    let started = Instant::now();
    let result = SyntheticGenerator::new(config).and_then(|g| g.write_bop(&out, "train"));
    match result {
        Ok(s) => println!(
            "wrote {} scenes, {} frames, {} instances to {} in {:.1} s",
            s.scenes,
            s.frames,
            s.instances,
            out.display(),
            started.elapsed().as_secs_f64()
        ),
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
