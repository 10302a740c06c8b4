use posekit_data::bop::BopDataset;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use rand::{SeedableRng, rngs::StdRng};

use super::*;
use crate::tasks::dense_pose::{BatchSpec, PoseDataset, make_batch};

fn write_dataset(dir: &Path) {
    for (split, seed) in [("train", 21), ("val", 22)] {
        SyntheticGenerator::new(SynthConfig {
            width: 128,
            height: 96,
            scenes: 1,
            frames_per_scene: 3,
            seed,
            ..SynthConfig::default()
        })
        .unwrap()
        .write_bop(dir, split)
        .unwrap();
    }
}

fn tiny_seg() -> ThreeStreamSegRun {
    let mut run = ThreeStreamSegRun::cpu_tiny();
    run.model = ThreeStreamSegConfig::new(0)
        .with_widths(vec![4, 8, 8])
        .with_convs(vec![1, 1, 1]);
    run.input.width = 32;
    run.input.height = 24;
    run.train.epochs = 1;
    run.train.batch_size = 2;
    run
}

fn tiny_pose() -> ThreeStreamPoseRun {
    let mut run = ThreeStreamPoseRun::cpu_tiny();
    run.crop.crop_size = 32;
    run.crop.num_model_points = 30;
    run.crop.refine_model_points = 40;
    run.crop.adaptive_points = Some(AdaptivePoints {
        area_threshold_px: 2000,
        large_box_points: 24,
        small_box_points: 48,
    });
    run.schedule.decay_after_epochs = Some(1);
    run.schedule.refine_after_epochs = Some(1);
    run.train.epochs = 2;
    run.train.batch_size = 4;
    run
}

#[test]
fn both_stages_train_load_and_run_as_one_system() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write_dataset(&data);
    let device = posekit_nn::testing::test_device();
    let seg_dir = dir.path().join("seg");
    let seg = tiny_seg()
        .train(&data, &seg_dir, false, crate::progress::Output::Quiet)
        .unwrap();
    assert_eq!(seg.state.epochs_done, 1);
    assert_eq!(seg.class_ids.len(), 7);
    let pose_dir = dir.path().join("pose");
    let pose = tiny_pose()
        .train(&data, &pose_dir, false, crate::progress::Output::Quiet)
        .unwrap();
    assert_eq!(pose.state.epochs_done, 2);
    // The second epoch was the refiner phase: its validation has the
    // refined distance.
    let last = pose.state.epochs.last().unwrap();
    assert!(last.valid.contains_key("refined_distance_m"), "{last:?}");

    // Label PNGs and the paper's scores from the segmentation stage.
    let trained = TrainedThreeStreamSeg::load(&seg_dir, &device).unwrap();
    let out = trained
        .predict_split(&data, "val", &dir.path().join("labels"), &device)
        .unwrap();
    assert_eq!(out.files.len(), 3);
    let s = out.similarity.unwrap();
    assert!((0.0..=64.0).contains(&s.a_hash) && (0.0..=100.0).contains(&s.hist_rgb_pct));
    // A run of the other segmentation network is refused by name.
    let e = posekit_train_load_error(&pose_dir, &device);
    assert!(e.contains("three-stream-seg"), "{e}");

    // The system: every found object of a known class gets a pose or a
    // reason, with finite rows in the BOP results.
    let system = ThreeStreamSystem::load(&seg_dir, &pose_dir, &device).unwrap();
    let frame = BopDataset::open(&data)
        .unwrap()
        .scene("val", 0)
        .unwrap()
        .load_frame(0)
        .unwrap();
    let r = system.process(&frame, &device).unwrap();
    assert_eq!(r.classes.len(), 128 * 96);
    for o in &r.objects {
        assert!(o.mask.count() >= system.config.min_region_pixels);
        assert!(system.pose.class_ids.contains(&o.obj_id));
    }
    let split = system.predict_split(&data, "val", &device).unwrap();
    assert_eq!(split.frames, 3);
    assert_eq!(split.per.len(), split.iter.len());
    assert!(split.iter.iter().all(|r| r.pose.is_finite()));
}

fn posekit_train_load_error(run: &Path, device: &Device) -> String {
    TrainedThreeStreamSeg::load(run, device)
        .unwrap_err()
        .to_string()
}

#[test]
fn adaptive_batches_repeat_each_samples_own_draw_evenly() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("data");
    write_dataset(&data);
    let run = tiny_pose();
    let set = PoseDataset::from_bop(&data, "train", &[1, 2, 3, 4, 5, 6, 7], &run.crop).unwrap();
    let rule = run.crop.adaptive_points.unwrap();
    // One sample of each kind of box, if the frames have both.
    let small = set.samples.iter().position(|s| s.box_area_px < 2000);
    let large = set.samples.iter().position(|s| s.box_area_px >= 2000);
    let (Some(small), Some(large)) = (small, large) else {
        panic!(
            "the test frames need small and large boxes: {:?}",
            set.samples
                .iter()
                .map(|s| s.box_area_px)
                .collect::<Vec<_>>()
        );
    };
    let d = posekit_nn::testing::test_device();
    let spec = BatchSpec {
        num_points: 999,
        adaptive: Some(rule),
        with_mask: true,
        num_model_points: 10,
        augment: None,
    };
    let batch = make_batch(
        &set,
        &[large, small],
        spec,
        &mut StdRng::seed_from_u64(5),
        &d,
    );
    assert_eq!(
        batch.choose.dims(),
        [2, 48],
        "the batch takes the larger count"
    );
    let choose: Vec<i64> = batch
        .choose
        .into_data()
        .convert::<i64>()
        .try_to_vec::<i64>()
        .unwrap();
    // The large box drew 24 points; repeated twice, the second half is the
    // first again.
    assert_eq!(choose[..24], choose[24..48]);
    // The mask crops are the samples' masks.
    let mask: Vec<f32> = batch.mask.unwrap().into_data().try_to_vec::<f32>().unwrap();
    let inside = mask[..32 * 32].iter().filter(|&&v| v == 1.0).count();
    assert_eq!(
        inside,
        set.samples[large].mask.iter().filter(|&&v| v).count()
    );
    assert!(inside > 0);
    // Alone, each sample gets its own count.
    let alone = make_batch(&set, &[small], spec, &mut StdRng::seed_from_u64(5), &d);
    assert_eq!(alone.choose.dims(), [1, 48]);
    let alone = make_batch(&set, &[large], spec, &mut StdRng::seed_from_u64(5), &d);
    assert_eq!(alone.choose.dims(), [1, 24]);
}

#[test]
fn adaptive_counts_must_divide_each_other() {
    let mut crop = ThreeStreamPoseRun::default().crop;
    assert_eq!(crop.adaptive_points, Some(AdaptivePoints::default()));
    assert!(crop.validate().is_ok());
    let rule = AdaptivePoints::default();
    assert_eq!(
        (rule.points_for(2000), rule.points_for(1999)),
        (1000, 2000),
        "Table 1: ≥ 2000 px → 1000 points"
    );
    crop.adaptive_points = Some(AdaptivePoints {
        large_box_points: 1000,
        small_box_points: 1500,
        ..rule
    });
    let e = crop.validate().unwrap_err().to_string();
    assert!(e.contains("crop.adaptive_points"), "{e}");
}

#[test]
fn pose_configs_check_their_embedding_widths() {
    let mut arch = ThreeStreamPoseArch::tiny();
    assert!(arch.validate().is_ok());
    arch.mask.embedding_dim = 8;
    let e = arch.validate().unwrap_err().to_string();
    assert!(e.contains("embedding widths differ"), "{e}");
    // The runs round-trip through JSON with every field.
    let run = ThreeStreamPoseRun::cpu_tiny();
    let back: ThreeStreamPoseRun =
        serde_json::from_str(&serde_json::to_string(&run).unwrap()).unwrap();
    assert_eq!(back.crop, run.crop);
    let seg = ThreeStreamSegRun::cpu_tiny();
    let back: ThreeStreamSegRun =
        serde_json::from_str(&serde_json::to_string(&seg).unwrap()).unwrap();
    assert_eq!(back.model.widths, seg.model.widths);
    // An input smaller than the network's poolings is refused up front.
    let mut small = ThreeStreamSegRun::cpu_tiny();
    small.input.width = 12;
    let e = small.model_config(7).unwrap_err().to_string();
    assert!(e.contains("input") && e.contains("16 pixels"), "{e}");
    // A partial file takes the defaults for the rest.
    let part: ThreeStreamSegRun = serde_json::from_str(r#"{"dice_weight": 0.5}"#).unwrap();
    assert_eq!(part.train.batch_size, 2);
}
