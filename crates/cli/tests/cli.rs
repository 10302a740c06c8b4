//! The `posekit` binary end to end on a tiny generated dataset: every
//! subcommand's happy path and its one-line errors.

mod common;

use common::{fails_with, ok, posekit, s, small_frames, synth};

#[test]
fn synth_doctor_train_eval_info() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let cfg = small_frames(dir.path());
    let out = synth(&data, "train", "2", "4", "1", &["--config", s(&cfg)]);
    assert!(out.contains("2 scenes, 8 frames"), "{out}");
    synth(&data, "val", "1", "3", "2", &["--config", s(&cfg)]);
    let report = ok(&[
        "doctor",
        s(&data),
        "--json",
        s(&dir.path().join("doctor.json")),
    ]);
    assert!(report.contains("pose_consistency"), "{report}");
    assert!(dir.path().join("doctor.json").is_file());

    let train_cfg = dir.path().join("train.json");
    std::fs::write(
        &train_cfg,
        r#"{"model": {"widths": [4, 8, 8, 8]}, "crop": {"crop_size": 16, "min_visible_pixels": 40},
            "train": {"epochs": 2, "batch_size": 4, "log_every": 1}}"#,
    )
    .unwrap();
    let run = dir.path().join("run");
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "rgbd-classifier",
            "--data",
            s(&data),
            "--out",
            s(&run),
        ];
        args.extend_from_slice(&["--config", s(&train_cfg)]);
        args.extend_from_slice(extra);
        ok(&args)
    };
    let out = train(&["--epochs", "1"]);
    assert!(out.contains("trained rgbd-classifier"), "{out}");
    // The effective config (with the --epochs override) is in the run.
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(saved["train"]["epochs"], 1);
    assert_eq!(saved["task"]["crop"]["crop_size"], 16);
    // Resume to two epochs, data-parallel over two devices this time (the
    // devices may change on resume).
    train(&["--resume", "--device", "flex,flex", "--plain"]);
    let epochs = std::fs::read_to_string(run.join("epochs.csv")).unwrap();
    assert_eq!(epochs.lines().count(), 3, "{epochs}");

    let acc = ok(&[
        "eval-classifier",
        "--run",
        s(&run),
        "--data",
        s(&data),
        "--split",
        "val",
    ]);
    assert!(acc.contains("| **all** |"), "{acc}");
    let crops: usize = acc
        .lines()
        .find(|l| l.starts_with("| **all** |"))
        .and_then(|l| l.split('|').nth(2))
        .and_then(|n| n.trim().parse().ok())
        .expect("the crop count of the all row");

    let predictions = dir.path().join("predictions.csv");
    let out = ok(&[
        "predict",
        "rgbd-classifier",
        "--run",
        s(&run),
        "--data",
        s(&data),
        "--split",
        "val",
        "--out",
        s(&predictions),
    ]);
    assert!(out.contains(&format!("{crops} predictions")), "{out}");
    let text = std::fs::read_to_string(&predictions).unwrap();
    let mut lines = text.lines();
    assert_eq!(
        lines.next(),
        Some("scene_id,im_id,instance,obj_id,label_obj_id,predicted_obj_id,probability")
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), crops);
    for r in &rows {
        assert_eq!(r.len(), 7);
        assert!((1.0..=7.0).contains(&r[5]), "{r:?}");
        // The top class of 7 has probability at least 1/7.
        assert!(r[6] >= 1.0 / 7.0 - 1e-6 && r[6] <= 1.0, "{r:?}");
    }
    let info = ok(&["info", "rgbd-classifier", "--classes", "5"]);
    assert!(
        info.contains("rgbd-classifier: 778501 trainable parameters"),
        "{info}"
    );
}

#[test]
fn eval_scores_ground_truth_as_perfect_and_writes_a_plot() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    synth(&data, "test", "1", "2", "4", &["--objects", "box,mug"]);
    // A results file that repeats the ground truth (mm), as another tool would write it.
    let gt: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(data.join("test/000000/scene_gt.json")).unwrap(),
    )
    .unwrap();
    let mut csv = String::from("scene_id,im_id,obj_id,score,R,t,time\n");
    for (im, entries) in gt.as_object().unwrap() {
        for e in entries.as_array().unwrap() {
            let join = |k: &str| {
                e[k].as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.to_string())
                    .collect::<Vec<_>>()
                    .join(" ")
            };
            csv.push_str(&format!(
                "0,{im},{},1.0,{},{},-1\n",
                e["obj_id"],
                join("cam_R_m2c"),
                join("cam_t_m2c")
            ));
        }
    }
    let results = dir.path().join("results.csv");
    std::fs::write(&results, csv).unwrap();
    let plot = dir.path().join("curve.png");
    let json = dir.path().join("eval.json");
    let eval = |extra: &[&str]| {
        let mut args = vec!["eval", "--data", s(&data), "--split", "test"];
        args.extend_from_slice(&["--results", s(&results), "--json", s(&json)]);
        args.extend_from_slice(extra);
        ok(&args)
    };
    let table = eval(&["--plot", s(&plot)]);
    assert!(table.contains("ALL (pooled)"), "{table}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["all"]["add_s_below_threshold"], 100.0);
    assert_eq!(report["all"]["deg_cm"], 100.0);
    assert!(std::fs::metadata(&plot).unwrap().len() > 1000);

    assert!(
        table.contains("matched a ground-truth instance, 0 matched none")
            && table.contains("ground truth: 0 of"),
        "{table}"
    );

    // The same rows with the columns in another order, named by a header
    // (and a byte-order mark): the same figures.
    let text = std::fs::read_to_string(&results).unwrap();
    let mut shuffled = String::from("\u{feff}time,R,obj_id,t,scene_id,score,im_id\n");
    for line in text.lines().skip(1) {
        let c: Vec<&str> = line.split(',').collect();
        shuffled.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            c[6], c[4], c[2], c[5], c[0], c[3], c[1]
        ));
    }
    std::fs::write(&results, shuffled).unwrap();
    let again = eval(&[]);
    assert_eq!(again, table);

    // `--objects`: the ground truth of one object only (LINEMOD's
    // protocol); the other objects' estimates match nothing.
    let ids: Vec<u64> = gt
        .as_object()
        .unwrap()
        .values()
        .flat_map(|e| {
            e.as_array()
                .unwrap()
                .iter()
                .map(|e| e["obj_id"].as_u64().unwrap())
        })
        .collect();
    let one = ids[0];
    let (mine, others) = (
        ids.iter().filter(|&&i| i == one).count(),
        ids.iter().filter(|&&i| i != one).count(),
    );
    assert!(others > 0);
    let only = eval(&["--objects", &one.to_string()]);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["all"]["instances"], mine as u64);
    assert!(
        only.contains(&format!(
            "{mine} matched a ground-truth instance, {others} matched none"
        )),
        "{only}"
    );

    // An empty results file: every instance is a miss, and nothing
    // matched, which is status 3 unless --allow-unmatched says it is meant.
    std::fs::write(&results, "scene_id,im_id,obj_id,score,R,t,time\n").unwrap();
    let args = [
        "eval",
        "--data",
        s(&data),
        "--split",
        "test",
        "--results",
        s(&results),
    ];
    let out = posekit(&args);
    assert_eq!(out.status.code(), Some(3));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.lines().filter(|l| l.starts_with("error:")).count() == 1
            && err.contains("no estimate matched")
            && err.contains("--allow-unmatched"),
        "{err}"
    );
    let table = eval(&["--allow-unmatched"]);
    assert!(
        table.contains("0 matched a ground-truth instance"),
        "{table}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["all"]["add_s_below_threshold"], 0.0);
}

#[test]
fn user_mistakes_are_one_line_errors() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    fails_with(&["doctor", s(&missing)], "nope");
    fails_with(
        &[
            "train",
            "rgbd-classifier",
            "--data",
            s(&missing),
            "--out",
            s(&dir.path().join("r")),
        ],
        "nope",
    );
    fails_with(
        &[
            "train",
            "rgbd-classifier",
            "--data",
            s(&missing),
            "--device",
            "tpu",
        ],
        "--device: device `tpu`: unknown device",
    );
    fails_with(
        &[
            "synth",
            "--out",
            s(&dir.path().join("d")),
            "--objects",
            "box,teapot",
        ],
        "--objects: unknown object `teapot`",
    );
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, r#"{"train": {"epochs": 1, "bogus": 3}}"#).unwrap();
    fails_with(
        &[
            "train",
            "rgbd-classifier",
            "--data",
            s(&missing),
            "--config",
            s(&bad),
        ],
        "train.bogus: unknown setting",
    );
    fails_with(
        &["eval", "--data", s(&missing), "--results", s(&bad)],
        "nope",
    );
    // Usage mistakes are clap's: exit 2.
    let out = posekit(&["train", "no-such-model", "--data", "x"]);
    assert_eq!(out.status.code(), Some(2));
}

#[test]
fn train_takes_its_splits_from_flags_and_a_missing_validation_split_means_none() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    let cfg = small_frames(dir.path());
    synth(&data, "fit", "1", "3", "4", &["--config", s(&cfg)]);
    let train_cfg = dir.path().join("train.json");
    std::fs::write(
        &train_cfg,
        r#"{"model": {"widths": [4, 8, 8, 8]}, "crop": {"crop_size": 16, "min_visible_pixels": 40},
            "train": {"epochs": 1, "batch_size": 4}}"#,
    )
    .unwrap();
    let run = dir.path().join("run");
    let out = ok(&[
        "train",
        "rgbd-classifier",
        "--data",
        s(&data),
        "--out",
        s(&run),
        "--config",
        s(&train_cfg),
        "--train-split",
        "fit",
        "--val-split",
        "none-such",
        "--plain",
    ]);
    assert!(out.contains("0 validation"), "{out}");
    let saved: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("config.json")).unwrap()).unwrap();
    assert_eq!(saved["task"]["train_split"], "fit");
    assert_eq!(saved["task"]["valid_split"], "none-such");
    // Without --train-split the default `train` split is missing: named.
    fails_with(
        &[
            "train",
            "rgbd-classifier",
            "--data",
            s(&data),
            "--out",
            s(&dir.path().join("run2")),
            "--config",
            s(&train_cfg),
        ],
        "train",
    );
    // `doctor` and `convert` take the dataset as `--data`.
    let report = ok(&["doctor", "--data", s(&data)]);
    assert!(report.contains("pose_consistency"), "{report}");
    let help = ok(&["synth", "--help"]);
    let defaults = posekit_data::synth::SynthConfig::default();
    for (flag, default) in [
        ("Scenes", defaults.scenes.to_string()),
        ("Frames per scene", defaults.frames_per_scene.to_string()),
        ("Seed of the scenes", defaults.seed.to_string()),
    ] {
        assert!(
            help.contains(&format!("{flag} [default: {default}")),
            "{flag}: {help}"
        );
    }
}

#[test]
fn synth_linemod_preset_writes_one_target_per_frame_that_the_doctor_passes() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("lm");
    let out = ok(&[
        "synth",
        "--preset",
        "linemod",
        "--object",
        "l_bracket",
        "--out",
        s(&data),
        "--scenes",
        "2",
        "--frames-per-scene",
        "5",
    ]);
    assert!(out.contains("2 scenes, 10 frames"), "{out}");
    let report = ok(&["doctor", "--data", s(&data)]);
    assert!(report.contains("PASSED"), "{report}");
    // The target (object 5, l_bracket) is the first instance of every frame.
    let gt = std::fs::read_to_string(data.join("train/000000/scene_gt.json")).unwrap();
    let gt: serde_json::Value = serde_json::from_str(&gt).unwrap();
    let frames = gt.as_object().unwrap();
    assert_eq!(frames.len(), 5);
    for instances in frames.values() {
        assert_eq!(instances[0]["obj_id"], 5, "{instances}");
    }
    // A config file changes the preset's ranges; the preset needs its target.
    let cfg = dir.path().join("lm.toml");
    std::fs::write(
        &cfg,
        "[placement]\nkind = \"linemod\"\ndistractors = [0, 0]\n",
    )
    .unwrap();
    let alone = dir.path().join("alone");
    ok(&[
        "synth",
        "--preset",
        "linemod",
        "--object",
        "mug",
        "--config",
        s(&cfg),
        "--out",
        s(&alone),
        "--scenes",
        "1",
        "--frames-per-scene",
        "3",
    ]);
    let gt = std::fs::read_to_string(alone.join("train/000000/scene_gt.json")).unwrap();
    let gt: serde_json::Value = serde_json::from_str(&gt).unwrap();
    for instances in gt.as_object().unwrap().values() {
        let instances = instances.as_array().unwrap();
        assert_eq!(instances.len(), 1, "{instances:?}");
        assert_eq!(instances[0]["obj_id"], 6);
    }
    for preset in ["occlusion", "ycbv"] {
        let data = dir.path().join(preset);
        ok(&[
            "synth",
            "--preset",
            preset,
            "--out",
            s(&data),
            "--scenes",
            "1",
            "--frames-per-scene",
            "3",
        ]);
        let report = ok(&["doctor", "--data", s(&data)]);
        assert!(report.contains("PASSED"), "{preset}: {report}");
    }
    // The first dataset's meshes as one's own objects.
    let own = dir.path().join("own");
    ok(&[
        "synth",
        "--models",
        s(&data),
        "--preset",
        "linemod",
        "--object",
        "obj_000002",
        "--out",
        s(&own),
        "--scenes",
        "1",
        "--frames-per-scene",
        "3",
    ]);
    let report = ok(&["doctor", "--data", s(&own)]);
    assert!(report.contains("PASSED"), "{report}");
    fails_with(
        &[
            "synth",
            "--models",
            s(&dir.path().join("nowhere")),
            "--out",
            s(&dir.path().join("y")),
        ],
        "nowhere",
    );
    let usage = posekit(&["synth", "--preset", "linemod", "--out", s(&alone)]);
    assert_eq!(usage.status.code(), Some(2));
    fails_with(
        &[
            "synth",
            "--preset",
            "linemod",
            "--object",
            "teapot",
            "--out",
            s(&dir.path().join("x")),
        ],
        "teapot",
    );
}

#[test]
fn a_closed_output_ends_the_command_quietly() {
    use std::process::{Command, Stdio};
    // The reading end of the pipe is closed before the command writes:
    // every write fails with a broken pipe, as under `posekit … | head`.
    for args in [
        vec!["info", "ssd300", "--classes", "90"],
        vec!["info", "densefusion", "--classes", "3"],
    ] {
        let mut child = Command::new(env!("CARGO_BIN_EXE_posekit"))
            .args(&args)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        drop(child.stdout.take());
        let out = child.wait_with_output().unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert_eq!(out.status.code(), Some(0), "{args:?}: {err}");
    }
}

#[test]
fn synth_keeps_a_split_unless_told_to_replace_it_and_stays_inside_the_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("d");
    synth(&data, "train", "1", "3", "1", &[]);
    let rgb = data.join("train/000000/rgb");
    assert_eq!(std::fs::read_dir(&rgb).unwrap().count(), 3);
    // Again into the same split: refused, the first run's files kept.
    let again = [
        "synth",
        "--out",
        s(&data),
        "--split",
        "train",
        "--scenes",
        "1",
        "--frames-per-scene",
        "1",
    ];
    fails_with(&again, "--overwrite");
    assert_eq!(std::fs::read_dir(&rgb).unwrap().count(), 3);
    // Replaced: only the new run's frame is left.
    let mut replace = again.to_vec();
    replace.push("--overwrite");
    ok(&replace);
    assert_eq!(std::fs::read_dir(&rgb).unwrap().count(), 1);
    // A split is one folder inside the dataset; a dataset has frames.
    for split in ["../outside", "a/b", ".."] {
        fails_with(
            &["synth", "--out", s(&data), "--split", split],
            "not a folder name",
        );
    }
    assert!(!dir.path().join("outside").exists());
    fails_with(
        &[
            "synth",
            "--out",
            s(&data),
            "--split",
            "val",
            "--scenes",
            "0",
        ],
        "at least one",
    );
}
