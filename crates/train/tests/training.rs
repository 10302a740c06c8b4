//! The training loop on a tiny RGB-D classifier: determinism, resume,
//! non-finite steps, checkpoints, and a falling loss on flex and wgpu.

use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Tensor};
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::Intrinsics;
use posekit_models::RgbdClassifierConfig;
use posekit_train::tasks::rgbd_classifier::{
    ClassifierBatch, ClassifierDataset, CropConfig, RgbdClassifierTask, TrainedClassifier,
    ViewLabels,
};
use posekit_train::{
    DeviceChoice, RunDir, Slot, Stage, TrainConfig, TrainError, TrainTask, Trainer,
};
use rand::rngs::StdRng;

/// Small frames (160×120) of the seven built-in objects.
fn tiny_generator(seed: u64, scenes: usize) -> SyntheticGenerator {
    SyntheticGenerator::new(SynthConfig {
        width: 160,
        height: 120,
        intrinsics: Intrinsics {
            fx: 143.1,
            fy: 143.4,
            cx: 81.3,
            cy: 60.5,
            skew: 0.0,
        },
        detail: 12,
        scenes,
        frames_per_scene: 6,
        seed,
        ..SynthConfig::default()
    })
    .unwrap()
}

fn crop_config() -> CropConfig {
    CropConfig {
        crop_size: 16,
        min_visible_pixels: 40,
        ..CropConfig::default()
    }
}

fn dataset(seed: u64, scenes: usize) -> ClassifierDataset {
    let g = tiny_generator(seed, scenes);
    let frames: Vec<_> = (0..scenes as u32)
        .flat_map(|s| (0..6).map(move |f| (s, f)))
        .map(|(s, f)| g.render_frame(s, f))
        .collect();
    let class_of: BTreeMap<u32, usize> = (1..=7).map(|id| (id, id as usize - 1)).collect();
    ClassifierDataset::from_frames(&frames, &class_of, &ViewLabels::none(), &crop_config()).unwrap()
}

fn task() -> RgbdClassifierTask {
    RgbdClassifierTask {
        train: dataset(1, 3),
        valid: dataset(2, 1),
        num_classes: 7,
        augment: Some(Default::default()),
        epoch_draws: Vec::new(),
    }
}

fn config(epochs: usize, seed: u64) -> TrainConfig {
    TrainConfig {
        epochs,
        batch_size: 8,
        learning_rate: 3e-3,
        seed,
        ..TrainConfig::default()
    }
}

fn net(trainer: &Trainer) -> posekit_models::RgbdClassifier {
    RgbdClassifierConfig::new(7)
        .with_widths([4, 8, 8, 8])
        .with_input_size(16)
        .init(&trainer.init_device().unwrap())
}

fn fit(task: &RgbdClassifierTask, cfg: TrainConfig, run: &Path, resume: bool) -> Vec<f64> {
    fit_for(task, cfg, run, resume, None)
}

fn fit_for(
    task: &RgbdClassifierTask,
    cfg: TrainConfig,
    run: &Path,
    resume: bool,
    stop_after: Option<usize>,
) -> Vec<f64> {
    let mut trainer = Trainer::new(cfg, run).unwrap().quiet(true);
    if let Some(k) = stop_after {
        trainer = trainer.stop_after_epochs(k);
    }
    let model = net(&trainer);
    trainer
        .fit(task, model, serde_json::json!({"test": true}), resume)
        .unwrap()
        .state
        .loss_curve()
}

#[test]
fn same_seed_same_curve_and_resume_repeats_it() {
    let task = task();
    assert!(
        task.train.samples.len() >= 40,
        "{}",
        task.train.samples.len()
    );
    let dir = tempfile::tempdir().unwrap();
    let full = fit(&task, config(3, 5), &dir.path().join("a"), false);
    let again = fit(&task, config(3, 5), &dir.path().join("b"), false);
    assert_eq!(full, again, "two runs with one seed must match exactly");
    let other = fit(&task, config(3, 6), &dir.path().join("c"), false);
    assert_ne!(full, other, "another seed must give another curve");

    // Interrupted after epoch 1, then resumed to epoch 3.
    let run = dir.path().join("d");
    let first = fit_for(&task, config(3, 5), &run, false, Some(1));
    assert_eq!(first[..], full[..first.len()]);
    let resumed = fit(&task, config(3, 5), &run, true);
    assert_eq!(
        resumed, full,
        "resumed curve differs from the uninterrupted one"
    );

    // The run directory has every artefact.
    for f in [
        "config.json",
        "metrics.jsonl",
        "steps.csv",
        "epochs.csv",
        "loss.png",
        "validation.png",
        "checkpoint/model.safetensors",
        "checkpoint/optimizer.bpk",
        "checkpoint/state.json",
        "best/model.safetensors",
        "best/state.json",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let jsonl = std::fs::read_to_string(run.join("metrics.jsonl")).unwrap();
    let steps = jsonl
        .lines()
        .filter(|l| l.contains("\"kind\":\"step\""))
        .count();
    let epochs = jsonl
        .lines()
        .filter(|l| l.contains("\"kind\":\"epoch\""))
        .count();
    assert_eq!((steps, epochs), (full.len(), 3));
    let csv = std::fs::read_to_string(run.join("steps.csv")).unwrap();
    assert_eq!(csv.lines().count(), full.len() + 1);

    // The loss falls over the run (mean of the last epoch below the first).
    let per = full.len() / 3;
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    assert!(
        mean(&full[2 * per..]) < mean(&full[..per]),
        "loss did not fall: {full:?}"
    );
}

/// The error of resuming `run` with `cfg`.
fn resume_error(task: &RgbdClassifierTask, cfg: TrainConfig, run: &Path) -> String {
    let trainer = Trainer::new(cfg, run).unwrap().quiet(true);
    trainer
        .fit(task, net(&trainer), serde_json::json!({"test": true}), true)
        .unwrap_err()
        .to_string()
}

#[test]
fn resume_checks_the_config_and_reports_corrupt_checkpoints() {
    let task = task();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("r");
    fit(&task, config(1, 0), &run, false);

    // Starting afresh over a checkpoint is refused.
    let trainer = Trainer::new(config(1, 0), &run).unwrap().quiet(true);
    let err = trainer
        .fit(
            &task,
            net(&trainer),
            serde_json::json!({"test": true}),
            false,
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("already has a checkpoint"), "{err}");

    let changed = TrainConfig {
        learning_rate: 1e-2,
        ..config(2, 0)
    };
    let err = resume_error(&task, changed, &run);
    assert!(
        err.contains("config.json") && err.contains("different configuration"),
        "{err}"
    );

    let state = run.join("checkpoint/state.json");
    std::fs::write(&state, b"{ not json").unwrap();
    let err = resume_error(&task, config(2, 0), &run);
    assert!(
        err.starts_with(&format!("{}: corrupt training state", state.display())),
        "{err}"
    );

    let trainer = Trainer::new(config(2, 0), &run).unwrap().quiet(true);
    let weights = run.join("checkpoint/model.safetensors");
    std::fs::write(&state, b"{}").unwrap();
    std::fs::write(&weights, b"garbage").unwrap();
    let err = RunDir::open(&run)
        .unwrap()
        .load_model(Slot::Latest, net(&trainer))
        .unwrap_err()
        .to_string();
    assert!(err.starts_with(&weights.display().to_string()), "{err}");
}

/// The classifier task with degenerate samples: a batch that holds one
/// gets a NaN loss, as a corrupt sample (NaN depth, zero-size box) would.
struct Poisoned {
    inner: RgbdClassifierTask,
    bad: Vec<usize>,
}

impl TrainTask for Poisoned {
    type Model = posekit_models::RgbdClassifier;
    type Batch = (ClassifierBatch, bool);

    fn train_len(&self) -> usize {
        self.inner.train_len()
    }

    fn batch(
        &self,
        indices: &[usize],
        stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> posekit_train::Result<Self::Batch> {
        let poisoned = indices.iter().any(|i| self.bad.contains(i));
        Ok((self.inner.batch(indices, stage, rng, device)?, poisoned))
    }

    fn loss(
        &self,
        model: &Self::Model,
        (batch, poisoned): Self::Batch,
        stage: &Stage,
    ) -> Tensor<1> {
        let loss = self.inner.loss(model, batch, stage);
        if poisoned {
            loss.mul_scalar(f32::NAN)
        } else {
            loss
        }
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        stage: &Stage,
    ) -> posekit_train::Result<BTreeMap<String, f64>> {
        self.inner.validate(model, device, stage)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        self.inner.selection_metric()
    }
}

#[test]
fn non_finite_losses_are_skipped_then_stop_the_run() {
    let mut inner = task();
    let whole = inner.train.samples.len() / 8 * 8;
    inner.train.samples.truncate(whole);
    // One degenerate sample: the batch that holds it is skipped and counted
    // in each epoch, and the run goes on.
    let task = Poisoned {
        inner,
        bad: vec![0],
    };
    let dir = tempfile::tempdir().unwrap();
    let trainer = Trainer::new(config(2, 1), dir.path().join("nan"))
        .unwrap()
        .quiet(true);
    let out = trainer
        .fit(&task, net(&trainer), serde_json::json!({}), false)
        .unwrap();
    let skipped: Vec<usize> = out.state.epochs.iter().map(|e| e.skipped_steps).collect();
    assert_eq!(skipped, [1, 1], "the bad sample is in one batch per epoch");
    assert_eq!(
        out.state.steps.iter().filter(|s| s.loss.is_none()).count(),
        2
    );
    assert!(
        out.state
            .epochs
            .iter()
            .all(|e| e.train_loss.unwrap().is_finite())
    );
    let csv = std::fs::read_to_string(dir.path().join("nan/steps.csv")).unwrap();
    assert_eq!(csv.lines().filter(|l| l.ends_with(",true")).count(), 2);

    // Every sample degenerate: the run stops with the step and batch named.
    let task = Poisoned {
        bad: (0..task.inner.train.samples.len()).collect(),
        inner: task.inner,
    };
    let trainer = Trainer::new(config(2, 1), dir.path().join("inf"))
        .unwrap()
        .quiet(true);
    let err = trainer
        .fit(&task, net(&trainer), serde_json::json!({}), false)
        .unwrap_err();
    match &err {
        TrainError::NonFinite {
            count,
            step,
            epoch,
            batch,
            samples,
        } => {
            assert_eq!((*count, *step, *epoch, *batch), (5, 5, 1, 4));
            assert_eq!(samples.len(), 8);
        }
        other => panic!("expected NonFinite, got {other}"),
    }
    assert!(
        err.to_string()
            .starts_with("5 non-finite losses in a row, the last at step 5 (epoch 1, batch 4"),
        "{err}"
    );
}

#[test]
fn trained_classifier_reloads_from_its_run() {
    let task = task();
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let trainer = Trainer::new(config(1, 3), &run).unwrap().quiet(true);
    let out = trainer
        .fit(&task, net(&trainer), serde_json::json!({}), false)
        .unwrap();
    // A run without the classifier task section is refused by name.
    let err = TrainedClassifier::load(&run, &burn::tensor::Device::flex())
        .unwrap_err()
        .to_string();
    assert!(err.contains("not an rgbd-classifier run"), "{err}");
    // The saved weights equal the returned model's.
    let back = RunDir::open(&run)
        .unwrap()
        .load_model(Slot::Latest, net(&trainer))
        .unwrap();
    let device = burn::tensor::Device::flex();
    let a = posekit_train::tasks::rgbd_classifier::evaluate(&out.model, &task.valid, 7, &device)
        .unwrap();
    let b =
        posekit_train::tasks::rgbd_classifier::evaluate(&back, &task.valid, 7, &device).unwrap();
    assert_eq!((a.accuracy, a.loss), (b.accuracy, b.loss));
    assert_eq!(a.confusion, b.confusion);
}

/// Whether a wgpu adapter exists (lavapipe in CI). Without one the wgpu
/// test skips loudly, unless `POSEKIT_REQUIRE_WGPU=1` makes it required.
fn wgpu_available() -> bool {
    let probe = std::panic::catch_unwind(|| {
        let d = DeviceChoice::Wgpu { index: None }.device().unwrap();
        let t = burn::tensor::Tensor::<1>::ones([2], &d);
        t.into_data().try_into_vec::<f32>().is_ok()
    });
    matches!(probe, Ok(true))
}

#[test]
fn loss_falls_on_wgpu() {
    let required = std::env::var("POSEKIT_REQUIRE_WGPU").is_ok_and(|v| v == "1");
    if !wgpu_available() {
        assert!(
            !required,
            "POSEKIT_REQUIRE_WGPU=1 but no wgpu adapter: install mesa-vulkan-drivers"
        );
        eprintln!(
            "\n*** SKIPPED loss_falls_on_wgpu: no wgpu adapter (apt-get install mesa-vulkan-drivers, or set POSEKIT_REQUIRE_WGPU=1 to make this a failure) ***\n"
        );
        return;
    }
    let mut task = task();
    task.train.samples.truncate(32);
    task.valid.samples.truncate(8);
    let cfg = TrainConfig {
        device: DeviceChoice::Wgpu { index: None },
        epochs: 4,
        ..config(4, 2)
    };
    let dir = tempfile::tempdir().unwrap();
    let curve = fit(&task, cfg, &dir.path().join("w"), false);
    assert_eq!(curve.len(), 16);
    let first = curve[..4].iter().sum::<f64>() / 4.0;
    let last = curve[12..].iter().sum::<f64>() / 4.0;
    assert!(last < first, "wgpu loss did not fall: {curve:?}");
}

/// Splitting each batch over two devices (here two flex devices, the one
/// kind this machine has twice) gives the single-device loss curve: each
/// shard's loss is weighted by its share, so the summed gradients are the
/// whole batch's. Without batch norm and augmentation the two runs differ
/// only by float rounding.
#[test]
fn data_parallel_steps_match_the_single_device_curve() {
    let mut task = task();
    task.augment = None;
    let net = |trainer: &Trainer| {
        RgbdClassifierConfig::new(7)
            .with_widths([4, 8, 8, 8])
            .with_batch_norm(false)
            .with_input_size(16)
            .init(&trainer.init_device().unwrap())
    };
    let dir = tempfile::tempdir().unwrap();
    let run = |name: &str, extra: Vec<DeviceChoice>| {
        let cfg = TrainConfig {
            extra_devices: extra,
            ..config(2, 9)
        };
        let trainer = Trainer::new(cfg, dir.path().join(name))
            .unwrap()
            .quiet(true);
        let model = net(&trainer);
        trainer
            .fit(&task, model, serde_json::json!({}), false)
            .unwrap()
            .state
            .loss_curve()
    };
    let single = run("single", vec![]);
    let split = run("split", vec![DeviceChoice::Flex]);
    assert_eq!(single.len(), split.len());
    assert!(single.len() >= 10, "{}", single.len());
    for (i, (a, b)) in single.iter().zip(&split).enumerate() {
        assert!(
            (a - b).abs() <= 1e-4 * a.abs().max(1.0),
            "step {}: single device {a}, two devices {b}",
            i + 1
        );
    }
    // A batch too small to split is a config error.
    let e = Trainer::new(
        TrainConfig {
            batch_size: 1,
            extra_devices: vec![DeviceChoice::Flex],
            ..config(1, 0)
        },
        dir.path().join("tiny"),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("batch_size"), "{e}");
}
