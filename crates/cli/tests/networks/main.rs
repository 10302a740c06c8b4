//! Each network through the `posekit` binary on a tiny generated dataset:
//! one table row per network ([`Case`]) through the same sequence
//! (synthesise, train, predict, `info`; [`ran`]), and each row's own checks
//! of what its run and predictions must be.

#[path = "../common/mod.rs"]
mod common;
mod estimate;

use std::path::{Path, PathBuf};

use common::{fails_with, ok, predict, s, synth, train};
use estimate::{
    estimate, estimate_refuses_what_it_cannot_use, eval_split, overlays_show_the_estimates,
    same_rows, stripped,
};

/// One network's row: its settings and what each command must print.
struct Case {
    /// The command's model name.
    model: &'static str,
    /// Generated splits: split, scenes, frames per scene, seed.
    splits: &'static [(&'static str, &'static str, &'static str, &'static str)],
    /// The run's settings (TOML), written to `settings.toml`.
    config: &'static str,
    /// What `train` prints.
    trained: &'static [&'static str],
    /// The file or folder `predict` writes, in the test's folder.
    prediction: &'static str,
    /// What `predict --split val` prints.
    predicted: &'static [&'static str],
    /// `info`'s flags (`{config}` stands for the settings file).
    info: &'static [&'static str],
    /// What `info` prints.
    info_has: &'static [&'static str],
}

/// What a row left behind: its folder, dataset, run and prediction.
struct Ran {
    dir: tempfile::TempDir,
    data: PathBuf,
    run: PathBuf,
    prediction: PathBuf,
}

/// Runs `case` through synth, train, predict and info, checking what each
/// prints.
fn ran(case: &Case) -> Ran {
    ran_in(case, tempfile::tempdir().unwrap())
}

/// [`ran`] in `dir`; a dataset already there (`dir/data`) is kept, so two
/// stages of one system train on the same frames.
fn ran_in(case: &Case, dir: tempfile::TempDir) -> Ran {
    let data = dir.path().join("data");
    if !data.exists() {
        for &(split, scenes, frames, seed) in case.splits {
            synth(&data, split, scenes, frames, seed, &[]);
        }
    }
    let config = dir.path().join(format!("{}.toml", case.model));
    std::fs::write(&config, case.config).unwrap();
    let run = dir.path().join(case.model);
    let out = train(case.model, &data, &run, &config);
    for want in case.trained {
        assert!(out.contains(want), "{}: {want:?} in {out}", case.model);
    }
    let prediction = dir.path().join(case.prediction);
    let out = predict(case.model, &run, &data, "val", &prediction);
    for want in case.predicted {
        assert!(out.contains(want), "{}: {want:?} in {out}", case.model);
    }
    let mut args = vec!["info", case.model];
    args.extend(
        case.info
            .iter()
            .map(|&a| if a == "{config}" { s(&config) } else { a }),
    );
    let info = ok(&args);
    // The run's own config.json is a settings file too: `info` reads the
    // same network from it as from the settings the run was trained with.
    let info_with = |settings: &Path| {
        // Each row's run learns the seven built-in objects.
        ok(&[
            "info",
            case.model,
            "--config",
            s(settings),
            "--classes",
            "7",
        ])
    };
    assert_eq!(
        info_with(&run.join("config.json")),
        info_with(&config),
        "{}: info --config RUN/config.json",
        case.model
    );
    for want in case.info_has {
        assert!(
            info.contains(want),
            "{}: {want:?} in …{}",
            case.model,
            &info[info.len().saturating_sub(400)..]
        );
    }
    Ran {
        dir,
        data,
        run,
        prediction,
    }
}

/// Two generated splits of one scene with two frames each.
const TWO_FRAMES: &[(&str, &str, &str, &str)] = &[("train", "1", "2", "1"), ("val", "1", "2", "2")];

/// `posekit eval` of `results` against split `val` of `data`.
fn eval_val(data: &Path, results: &Path) -> String {
    ok(&[
        "eval",
        "--data",
        s(data),
        "--split",
        "val",
        "--results",
        s(results),
    ])
}

/// Every row of a BOP results CSV is one of the seven built-in objects.
fn rows_are_built_in_objects(csv: &Path) {
    let rows = posekit_data::bop::read_results_csv(csv).unwrap();
    assert!(rows.iter().all(|r| (1..=7).contains(&r.obj_id)));
}

/// A partial TOML: a very small network, one estimator epoch, then the
/// refiner phase (forced after one epoch); everything else defaults.
const DENSEFUSION: Case = Case {
    model: "densefusion",
    splits: &[("train", "2", "3", "1"), ("val", "1", "3", "2")],
    config: r#"
[model]
head_widths = [16, 16, 16]
refiner_head_widths = [16, 16]
[model.color]
psp_channels = 32
rrb_channels = 8
decoder_widths = [16, 8, 8]
embedding_dim = 8
dilation = [false, false, true]
[model.fusion]
emb_channels = 8
width1 = 8
width2 = 16
global_hidden = 16
global_width = 32
[model.refiner_feat]
emb_channels = 8
width1 = 8
width2 = 16
global_hidden = 16
global_width = 32
[crop]
crop_size = 24
num_points = 48
num_model_points = 40
refine_model_points = 60
[schedule]
decay_after_epochs = 1
refine_after_epochs = 1
[train]
epochs = 2
batch_size = 4
learning_rate = 1e-3
"#,
    // The best checkpoint comes from the refiner phase, whatever the
    // estimator's distance was (its refiner would be untrained).
    trained: &["trained densefusion on", "(epoch 2)"],
    prediction: "results.csv",
    predicted: &["pose estimates written"],
    info: &["--classes", "3", "--config", "{config}"],
    info_has: &["densefusion:", "refiner.conv3_t"],
};

#[test]
fn densefusion_trains_through_both_phases_predicts_and_evaluates() {
    let r = ran(&DENSEFUSION);
    // Epoch 1 trains the estimator, epoch 2 the refiner: only then are the
    // refined distances logged.
    let epochs = std::fs::read_to_string(r.run.join("epochs.csv")).unwrap();
    let header: Vec<&str> = epochs.lines().next().unwrap().split(',').collect();
    assert!(header.contains(&"refined_distance_m"), "{epochs}");
    let col = header
        .iter()
        .position(|h| *h == "refined_distance_m")
        .unwrap();
    let rows: Vec<Vec<&str>> = epochs
        .lines()
        .skip(1)
        .map(|l| l.split(',').collect())
        .collect();
    assert_eq!(rows.len(), 2);
    assert!(rows[0][col].is_empty(), "{epochs}");
    assert!(rows[1][col].parse::<f64>().unwrap() > 0.0, "{epochs}");
    let text = std::fs::read_to_string(&r.prediction).unwrap();
    assert_eq!(
        text.lines().next(),
        Some("scene_id,im_id,obj_id,score,R,t,time")
    );
    assert!(text.lines().count() > 3, "{text}");
    let report = eval_val(&r.data, &r.prediction);
    assert!(report.contains("ALL (pooled)"), "{report}");
    fails_with(
        &[
            "info",
            "densefusion",
            "--config",
            s(&r.data.join("nope.toml")),
        ],
        "nope.toml",
    );
}

/// A very small network on 64×48 frames, one epoch of the paper's RMSprop;
/// everything else defaults. `info` shows the paper's full-width network.
const MULTITASK_VGG: Case = Case {
    model: "multitask-vgg",
    splits: TWO_FRAMES,
    config: r#"
[model]
vgg_width_divisor = 32
vgg_batch_norm = true
batch_norm = true
mask_widths = [4, 4, 8]
fusion_widths = [8]
fc_width = 16
decoder_widths = [8, 4, 4, 4, 4]
[input]
width = 64
height = 48
[backgrounds]
kind = "synthetic"
count = 2
seed = 3
[train]
epochs = 1
batch_size = 4
"#,
    trained: &["trained multitask-vgg on", "best validation ADD AUC"],
    prediction: "results.csv",
    predicted: &["pose estimates written"],
    info: &[],
    info_has: &["multitask-vgg:", "q_out.weight"],
};

#[test]
fn multitask_vgg_trains_predicts_bop_results_and_reports_its_size() {
    let r = ran(&MULTITASK_VGG);
    // The label weights are saved with the run.
    let saved = std::fs::read_to_string(r.run.join("config.json")).unwrap();
    assert!(
        saved.contains("\"weights\"") && saved.contains("rms_prop"),
        "{saved}"
    );
    let text = std::fs::read_to_string(&r.prediction).unwrap();
    assert!(text.lines().count() > 2, "{text}");
    let report = eval_val(&r.data, &r.prediction);
    assert!(report.contains("AUC ADD |"), "{report}");
    fails_with(
        &[
            "train",
            "multitask-vgg",
            "--data",
            s(&r.data.join("missing")),
        ],
        "missing",
    );
}

const RGBD_UNET: Case = Case {
    model: "rgbd-unet",
    splits: TWO_FRAMES,
    config: r#"
class_weighting = "median_frequency"
[model]
widths = [4, 8]
bottleneck_width = 8
[input]
width = 64
height = 48
[train]
epochs = 1
batch_size = 2
"#,
    trained: &[
        "trained rgbd-unet (7 classes + background) on 2 frames (2 validation)",
        "best validation mIoU",
    ],
    prediction: "labels",
    predicted: &["2 label images written", "| background |"],
    info: &["--classes", "10"],
    info_has: &["rgbd-unet:", "depth.0.convs.0.conv.weight"],
};

#[test]
fn rgbd_unet_trains_writes_label_images_and_reports_its_size() {
    let r = ran(&RGBD_UNET);
    let (w, h, ids) =
        posekit_data::image_io::read_labels(&r.prediction.join("000000/000001.png")).unwrap();
    assert_eq!((w, h), (640, 480));
    assert!(ids.iter().all(|&v| v <= 7));
    fails_with(
        &["train", "rgbd-unet", "--data", s(&r.data.join("missing"))],
        "missing",
    );
}

const KEYPOINT_VOTING: Case = Case {
    model: "keypoint-voting",
    splits: TWO_FRAMES,
    config: r#"
[model]
backbone = "PvnetResNet18"
pvnet_widths = [8, 8, 8, 8, 8]
[input]
width = 64
height = 64
[train]
epochs = 1
batch_size = 2
"#,
    trained: &["trained keypoint-voting (7 objects) on 2 frames (2 validation)"],
    prediction: "results.csv",
    predicted: &["pose estimates written"],
    info: &["--classes", "13"],
    info_has: &["keypoint-voting:", "head.weight"],
};

#[test]
fn keypoint_voting_trains_predicts_bop_results_and_reports_its_size() {
    let r = ran(&KEYPOINT_VOTING);
    // Every row parses back as a BOP result of the run's objects.
    rows_are_built_in_objects(&r.prediction);
    // The run on a user's frames (a ycbv-preset scene with only its colour,
    // depth and camera) gives what it gives on the dataset: the same
    // rows, so `eval` against the withheld ground truth the same figures.
    synth(&r.data, "ycbv", "1", "2", "5", &["--preset", "ycbv"]);
    let predicted = r.dir.path().join("predicted.csv");
    predict("keypoint-voting", &r.run, &r.data, "ycbv", &predicted);
    let frames = stripped(&r.data, "ycbv", &r.dir.path().join("mine"));
    let estimated = r.dir.path().join("estimated.csv");
    let out = estimate(&[&r.run], &frames, &estimated, &[]);
    assert!(
        out.contains("2 frames, ") && out.contains("pose (keypoint-voting)"),
        "{out}"
    );
    same_rows(&predicted, &estimated);
    assert_eq!(
        eval_split(&r.data, "ycbv", &estimated),
        eval_split(&r.data, "ycbv", &predicted)
    );
    fails_with(&["info", "keypoint-voting", "--classes", "0"], "--classes");
}

const CENTER_VOTING: Case = Case {
    model: "center-voting",
    splits: TWO_FRAMES,
    config: r#"
loss_points = 20
[model]
variant = "B0"
bifpn_width = 16
bifpn_repeats = 1
decoder_widths = [8, 8]
pad_multiple = 32
[input]
width = 64
height = 48
[train]
epochs = 1
batch_size = 2
"#,
    trained: &["trained center-voting (7 objects) on 2 frames (2 validation)"],
    prediction: "results.csv",
    predicted: &["pose estimates written"],
    info: &["--classes", "13"],
    info_has: &["center-voting:", "pose_head.weight"],
};

#[test]
fn center_voting_trains_predicts_bop_results_and_reports_its_size() {
    let r = ran(&CENTER_VOTING);
    rows_are_built_in_objects(&r.prediction);
    fails_with(&["info", "center-voting", "--classes", "0"], "--classes");
}

const THREE_STREAM_SEG: Case = Case {
    model: "three-stream-seg",
    splits: TWO_FRAMES,
    config: r#"
[model]
widths = [4, 8]
convs = [1, 1]
[input]
width = 64
height = 48
[train]
epochs = 1
batch_size = 2
"#,
    trained: &["trained three-stream-seg (7 classes + background) on 2 frames (2 validation)"],
    prediction: "labels",
    predicted: &["2 label images written", "aHash", "three-channel histogram"],
    info: &["--classes", "21"],
    info_has: &["three-stream-seg:", "cross_modal.0.rgb_gate"],
};

const THREE_STREAM_POSE: Case = Case {
    model: "three-stream-pose",
    splits: TWO_FRAMES,
    config: r#"
[model]
head_widths = [16, 8, 8]
refiner_head_widths = [16, 8]
cbam_reduction = 4
[model.color]
variant = "PlainDenseFusion"
psp_channels = 32
decoder_widths = [16, 8, 8]
embedding_dim = 8
dilation = [false, false, true]
[model.mask]
variant = "PlainDenseFusion"
psp_channels = 32
decoder_widths = [16, 8, 8]
embedding_dim = 8
dilation = [false, false, true]
[model.fusion]
emb_channels = 8
width1 = 8
width2 = 16
global_hidden = 16
global_width = 32
[model.refiner_feat]
emb_channels = 8
width1 = 8
width2 = 16
global_hidden = 16
global_width = 32
[crop]
crop_size = 32
num_model_points = 30
refine_model_points = 40
[crop.adaptive_points]
area_threshold_px = 2000
large_box_points = 24
small_box_points = 48
[schedule]
decay_after_epochs = 1
refine_after_epochs = 1
[train]
epochs = 2
batch_size = 4
"#,
    trained: &["trained three-stream-pose on"],
    prediction: "results.csv",
    predicted: &["pose estimates written"],
    info: &["--classes", "21"],
    info_has: &["three-stream-pose:", "estimator.mask_cnn"],
};

#[test]
fn three_stream_stages_train_predict_labels_and_poses_and_report_their_size() {
    let seg = ran(&THREE_STREAM_SEG);
    let (w, h, _) =
        posekit_data::image_io::read_labels(&seg.prediction.join("000000/000001.png")).unwrap();
    assert_eq!((w, h), (640, 480));
    // The pose stage on the same frames, from the visible masks (its row)
    // and from the segmentation run's regions (the paper's two stages).
    let pose = ran_in(&THREE_STREAM_POSE, seg.dir);
    rows_are_built_in_objects(&pose.prediction);
    let csv = pose.dir.path().join("segmented.csv");
    let out = ok(&[
        "predict",
        "three-stream-pose",
        "--run",
        s(&pose.run),
        "--data",
        s(&pose.data),
        "--split",
        "val",
        "--out",
        s(&csv),
        "--segmentation",
        s(&seg.run),
    ]);
    assert!(out.contains("pose estimates written"), "{out}");
    assert!(out.contains("2 frames: segmentation"), "{out}");
    rows_are_built_in_objects(&csv);
    // The two stages on the user's copy of those frames (colour, depth,
    // camera): the same rows, with a picture of each frame.
    let frames = stripped(&pose.data, "val", &pose.dir.path().join("mine"));
    let estimated = pose.dir.path().join("estimated.csv");
    let pictures = pose.dir.path().join("overlay");
    let models = pose.data.join("models");
    let out = estimate(
        &[&seg.run, &pose.run],
        &frames,
        &estimated,
        &["--models", s(&models), "--overlay", s(&pictures)],
    );
    assert!(out.contains("segmentation (three-stream-seg)"), "{out}");
    same_rows(&csv, &estimated);
    overlays_show_the_estimates(&frames[0], &pictures, &estimated);
    estimate_refuses_what_it_cannot_use(&seg.run, &pose.run, &frames, pose.dir.path());
    // A segmentation run is not a pose run.
    fails_with(
        &[
            "predict",
            "three-stream-pose",
            "--run",
            s(&seg.run),
            "--data",
            s(&pose.data),
            "--out",
            s(&pose.dir.path().join("x.csv")),
        ],
        "three-stream-pose",
    );
    fails_with(
        &["info", "three-stream-pose", "--classes", "0"],
        "--classes",
    );
}

/// A partial TOML: SSD300 at width/32, one epoch of batch 2. Seven built-in
/// objects, the mug and cup merged: six classes. `info` shows
/// torchvision's ssd300_vgg16 with its 91 classes (90 + background).
const SSD300: Case = Case {
    model: "ssd300",
    splits: TWO_FRAMES,
    config: "[model]\nwidth_divisor = 32\nbatch_norm = true\n[train]\nepochs = 1\nbatch_size = 2\n",
    trained: &[
        "trained ssd300 (6 classes) on 2 frames (2 validation)",
        "mAP@0.5",
    ],
    prediction: "detections.json",
    predicted: &["detections written"],
    info: &["--classes", "90"],
    info_has: &[
        "ssd300: 35641826 trainable parameters",
        "backbone.base.fc7.weight",
    ],
};

#[test]
fn ssd300_trains_predicts_coco_json_and_reports_torchvision_size() {
    let r = ran(&SSD300);
    let dets: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&r.prediction).unwrap()).unwrap();
    let dets = dets.as_array().unwrap();
    assert!(!dets.is_empty());
    for d in dets {
        let b: Vec<f64> = d["bbox"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        // COCO [x, y, w, h] inside the 640×480 frame.
        assert!(
            b[0] >= 0.0 && b[1] >= 0.0 && b[2] >= 0.0 && b[3] >= 0.0,
            "{d}"
        );
        assert!(
            b[0] + b[2] <= 640.0 + 1e-6 && b[1] + b[3] <= 480.0 + 1e-6,
            "{d}"
        );
        assert!((1..=7).contains(&d["category_id"].as_u64().unwrap()), "{d}");
        assert_eq!(d["scene_id"], 0, "{d}");
        let score = d["score"].as_f64().unwrap();
        assert!(score > 0.01 && score <= 1.0, "{d}");
    }
}
