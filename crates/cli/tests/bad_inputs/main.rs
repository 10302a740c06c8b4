//! Bad and unusual inputs replayed against the `posekit` command, one table
//! row each ([`Case`]): the exit status, and what the one `error:` line (or
//! the report on standard output) must name: the file or flag, the field,
//! and what was expected. A message that regresses fails its row; every row
//! runs, and the test lists every row that failed.
//!
//! Each row gets its own copy of one small generated dataset (`d/`: split
//! `train` of 2 frames and `test` of 3, 160×120), changed by its `setup`.

#[path = "../common/mod.rs"]
mod common;
mod doctor;
mod eval;
mod others;
mod synth;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{posekit, s, small_frames, synth};
use serde_json::Value;

/// Where a row's message is.
#[derive(Clone, Copy, Debug)]
enum Said {
    /// The one `error:` line on standard error.
    Error,
    /// Standard output (the doctor's report, a table).
    Out,
}

/// One bad (or unusual but valid) input.
struct Case {
    /// What the row tries.
    name: &'static str,
    /// Changes the row's folder (the dataset is `d/` in it).
    setup: fn(&Path),
    /// The command line; `{d}` stands for the row's folder.
    args: &'static [&'static str],
    /// The exit status.
    status: i32,
    /// Where the message is, and what it must contain.
    said: Said,
    says: &'static [&'static str],
}

fn nothing(_: &Path) {}

fn scene(dir: &Path) -> PathBuf {
    dir.join("d/test/000000")
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, serde_json::to_string(&v).unwrap()).unwrap();
}

fn write(dir: &Path, name: &str, text: &str) {
    std::fs::write(dir.join(name), text).unwrap();
}

/// A triangle mesh in `dir/models/obj_000001.ply`, its vertices `scale`
/// times a 50-unit triangle; `extra` header lines after `format`.
fn triangle_ply(dir: &Path, scale: f64, extra: &str, uv: bool) {
    let models = dir.join("models");
    std::fs::create_dir_all(&models).unwrap();
    let uv_props = if uv {
        "property float texture_u\nproperty float texture_v\n"
    } else {
        ""
    };
    let v = |x: f64, y: f64, u: &str| {
        format!("{} {} 0{}\n", x * scale, y * scale, if uv { u } else { "" })
    };
    let text = format!(
        "ply\nformat ascii 1.0\n{extra}element vertex 3\nproperty float x\nproperty float y\n\
         property float z\n{uv_props}element face 1\nproperty list uchar int vertex_indices\n\
         end_header\n{}{}{}3 0 1 2\n",
        v(0.0, 0.0, " 0 0"),
        v(50.0, 0.0, " 1 0"),
        v(0.0, 50.0, " 0 1")
    );
    std::fs::write(models.join("obj_000001.ply"), text).unwrap();
}

/// A results CSV with the ground truth of test image 0's first instance,
/// as another tool might write it: a byte-order mark, Windows line
/// endings, upper-case names and the columns in another order.
fn results_from_another_tool(dir: &Path) {
    let gt: Value =
        serde_json::from_str(&std::fs::read_to_string(scene(dir).join("scene_gt.json")).unwrap())
            .unwrap();
    let e = &gt["0"][0];
    let join = |k: &str| {
        e[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(" ")
    };
    let text = format!(
        "\u{feff}OBJ_ID,Scene_ID,IM_ID,Score,R,T,Time\r\n{},0,0,0.9,{},{},-1\r\n",
        e["obj_id"],
        join("cam_R_m2c"),
        join("cam_t_m2c")
    );
    write(dir, "other.csv", &text);
}

const RESULTS_HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time\n";

/// The dataset every row copies, generated once.
fn fixture() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = small_frames(dir.path());
        let data = dir.path().join("d");
        synth(&data, "train", "1", "2", "1", &["--config", s(&cfg)]);
        synth(&data, "test", "1", "3", "2", &["--config", s(&cfg)]);
        dir
    })
    .path()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// What went wrong with one row, if anything.
fn replay(case: &Case) -> Option<String> {
    let dir = tempfile::tempdir().unwrap();
    copy_dir(&fixture().join("d"), &dir.path().join("d"));
    (case.setup)(dir.path());
    let args: Vec<String> = case
        .args
        .iter()
        .map(|a| a.replace("{d}", s(dir.path())))
        .collect();
    let out = posekit(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    let mut wrong = Vec::new();
    if out.status.code() != Some(case.status) {
        wrong.push(format!(
            "status {:?}, expected {}",
            out.status.code(),
            case.status
        ));
    }
    if stderr.contains("panicked") {
        wrong.push("it panicked".into());
    }
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    let text = match case.said {
        Said::Error if errors.len() != 1 => {
            wrong.push(format!("{} error lines, expected 1", errors.len()));
            stderr.to_string()
        }
        Said::Error => errors[0].to_string(),
        Said::Out => stdout.to_string(),
    };
    for want in case.says {
        if !text.contains(want) {
            wrong.push(format!("{:?} does not say {want:?}", case.said));
        }
    }
    (!wrong.is_empty()).then(|| {
        format!(
            "{}: {}\n  stderr: {}\n  stdout: {}",
            case.name,
            wrong.join("; "),
            stderr.trim(),
            &stdout[..stdout.len().min(1500)]
        )
    })
}

#[test]
fn every_bad_input_gets_its_exact_outcome() {
    let cases: Vec<&Case> = [doctor::CASES, eval::CASES, synth::CASES, others::CASES]
        .into_iter()
        .flatten()
        .collect();
    assert!(cases.len() >= 40, "{} rows", cases.len());
    let failed: Vec<String> = cases.iter().copied().filter_map(replay).collect();
    assert!(
        failed.is_empty(),
        "{} of {} rows:\n{}",
        failed.len(),
        cases.len(),
        failed.join("\n\n")
    );
}
