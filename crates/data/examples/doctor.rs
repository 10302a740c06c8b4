//! Runs the dataset doctor on a BOP or native YCB-Video folder.
//!
//! `cargo run --release -p posekit-data --example doctor -- DIR [--json FILE]`

use std::path::PathBuf;

use posekit_data::doctor::{DoctorConfig, doctor};

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let Some(dir) = args.first().map(PathBuf::from) else {
        eprintln!("usage: doctor DIR [--json FILE]");
        std::process::exit(2);
    };
    let json = args
        .iter()
        .position(|a| a == "--json")
        .and_then(|i| args.get(i + 1));
    match doctor(&dir, &DoctorConfig::default()) {
        Ok(report) => {
            println!("{}", report.to_markdown());
            if let Some(path) = json
                && let Err(e) = std::fs::write(path, report.to_json())
            {
                eprintln!("error: cannot write {path}: {e}");
                std::process::exit(1);
            }
            std::process::exit(if report.passed() { 0 } else { 1 });
        }
        Err(e) => {
            eprintln!("error: {e}");
            std::process::exit(1);
        }
    }
}
