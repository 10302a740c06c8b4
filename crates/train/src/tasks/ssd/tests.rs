use posekit_geometry::boxes::BBox;
use posekit_metrics::GroundTruthBox;
use rand::SeedableRng;

use posekit_models::ssd::{Ssd300Config, ssd300_priors};

use super::*;
use crate::trainer::host_values;

fn sample(width: usize, height: usize, targets: Vec<(BBox, usize)>) -> DetectionSample {
    DetectionSample {
        rgb: (0..width * height * 3).map(|i| (i % 251) as u8).collect(),
        width,
        height,
        targets: targets
            .into_iter()
            .map(|(bbox, class_id)| GroundTruthBox {
                bbox,
                class_id,
                difficult: false,
            })
            .collect(),
        source: (0, 0),
    }
}

fn bx(x1: f64, y1: f64, x2: f64, y2: f64) -> BBox {
    BBox::new(x1, y1, x2, y2).unwrap()
}

#[test]
fn windows_keep_boxes_whose_centre_is_inside_clipped_and_mark_small_ones() {
    let s = sample(
        640,
        480,
        vec![
            // Centre (130, 130): in the window at (100, 100), cut at x 100.
            (bx(80.0, 100.0, 180.0, 160.0), 1),
            // Centre (85, 85): outside.
            (bx(70.0, 70.0, 100.0, 100.0), 2),
            // 30 × 30 = 900 px² < 2 % of 90 000: difficult.
            (bx(300.0, 300.0, 330.0, 330.0), 3),
        ],
    );
    let config = DetectionDataConfig::default();
    let w = s.window(100, 100, &config);
    assert_eq!(w.rgb.len(), 300 * 300 * 3);
    // Window pixel (0, 0) is sample pixel (100, 100).
    assert_eq!(w.rgb[0], ((100 * 640 + 100) * 3 % 251) as u8);
    let got: Vec<([f64; 4], usize, bool)> = w
        .targets
        .iter()
        .map(|t| (t.bbox.to_array(), t.class_id, t.difficult))
        .collect();
    assert_eq!(
        got,
        [
            ([0.0, 0.0, 80.0, 60.0], 1, false),
            ([200.0, 200.0, 230.0, 230.0], 3, true)
        ]
    );
    // Corners beyond the sample are clamped: the window ends at 640.
    let far = s.window(500, 400, &config);
    assert_eq!(far.rgb[0], ((180 * 640 + 340) * 3 % 251) as u8);
    // Evaluation tiles of 640×480: 3 × 2 (48 px least overlap).
    assert_eq!(s.tiles(&config).len(), 6);
    assert_eq!(sample(300, 300, vec![]).tiles(&config).len(), 1);
    // A sample smaller than the window is padded with black.
    let small = sample(100, 50, vec![]).window(0, 0, &config);
    assert_eq!(
        small.rgb[(49 * 300 + 99) * 3],
        ((49 * 100 + 99) * 3 % 251) as u8
    );
    assert_eq!(small.rgb[(49 * 300 + 100) * 3], 0);
    assert_eq!(small.rgb[(50 * 300) * 3], 0);
}

#[test]
fn out_of_range_settings_are_config_errors() {
    let loss = SsdLossSettings {
        alpha: -1.0,
        ..SsdLossSettings::default()
    };
    let e = loss.validate().unwrap_err().to_string();
    assert!(e.contains("loss.alpha"), "{e}");
    let iou = SsdLossSettings {
        match_iou: 0.0,
        ..SsdLossSettings::default()
    };
    assert!(
        iou.validate()
            .unwrap_err()
            .to_string()
            .contains("loss.match_iou")
    );
    let post = PostprocessConfig {
        nms_threshold: f64::NAN,
        ..PostprocessConfig::default()
    };
    let e = post
        .validate()
        .unwrap_err()
        .within("postprocess")
        .to_string();
    assert!(e.contains("postprocess.nms_threshold"), "{e}");
    let arch = SsdArch {
        width_divisor: 3,
        batch_norm: false,
    };
    let e = arch.model_config(7).unwrap_err().to_string();
    assert!(
        e.contains("model.width_divisor") && e.contains("must divide 64"),
        "{e}"
    );
    // Classes that do not fit the network or name no object.
    let d = Device::flex();
    let classes = |class_of: Vec<(u32, usize)>| DetectionClasses {
        class_of: class_of.into_iter().collect(),
        names: vec!["a".into(), "b".into()],
    };
    let new = |c| {
        TrainedSsd::new(
            Ssd300Config::new(3).with_width_divisor(32).init(&d),
            c,
            DetectionDataConfig::default(),
            PostprocessConfig::default(),
            &d,
        )
    };
    assert!(new(classes(vec![(1, 1), (2, 2)])).is_ok());
    let e = new(classes(vec![(1, 1)])).unwrap_err().to_string();
    assert!(e.contains("class 2 (b) has no object"), "{e}");
    let e = new(classes(vec![(1, 1), (2, 3)])).unwrap_err().to_string();
    assert!(e.contains("object 2 maps to class 3"), "{e}");
    let three = DetectionClasses {
        class_of: [(1, 1), (2, 2), (3, 3)].into_iter().collect(),
        names: vec!["a".into(), "b".into(), "c".into()],
    };
    let e = new(three).unwrap_err().to_string();
    assert!(e.contains("the network has 3 outputs"), "{e}");
}

#[test]
fn batches_match_mirrored_targets_and_are_reproducible() {
    let s = sample(300, 300, vec![(bx(10.0, 100.0, 70.0, 160.0), 2)]);
    let data = DetectionDataset {
        samples: vec![s.clone(), s],
    };
    let config = Ssd300Config::new(3);
    let priors = ssd300_priors(&config.default_boxes).unwrap();
    let d = Device::flex();
    let augment = DetectionAugment {
        flip: true,
        brightness: 0.0,
        contrast: 0.0,
    };
    let run = |seed| {
        let mut rng = StdRng::seed_from_u64(seed);
        make_batch(
            &data,
            &[0, 1],
            &priors,
            &MatchConfig::default(),
            &DetectionDataConfig::default(),
            Some(&augment),
            &mut rng,
            &d,
        )
        .unwrap()
    };
    let b = run(7);
    assert_eq!(b.images.dims(), [2, 3, 300, 300]);
    assert_eq!(b.labels.dims(), [2, 8732]);
    let labels: Vec<i64> = host_values(b.labels.clone().into_data(), "labels").unwrap();
    let images: Vec<f32> = host_values(b.images.clone().into_data(), "images").unwrap();
    // Each image's positives are the priors of its (maybe mirrored) box:
    // the box centre is x 40, or 260 mirrored.
    let mut flipped = 0;
    for i in 0..2 {
        let pos: Vec<usize> = (0..8732).filter(|&a| labels[i * 8732 + a] == 2).collect();
        assert!(!pos.is_empty());
        let cx = pos.iter().map(|&a| priors.boxes[a].center().0).sum::<f64>() / pos.len() as f64;
        let mirrored = cx > 150.0;
        assert!(
            (cx - if mirrored { 260.0 } else { 40.0 }).abs() < 15.0,
            "{cx}"
        );
        // The pixels agree: pixel (0, 0) is sample pixel (299, 0) mirrored.
        let want = if mirrored { 299 * 3 % 251 } else { 0 } as f32 / 255.0;
        assert!((images[i * 3 * 90000] - want).abs() < 1e-6);
        flipped += mirrored as usize;
    }
    assert!(labels.iter().all(|&l| l == 0 || l == 2));
    // Same seed, same batch; the mirror draws differ across seeds.
    let again: Vec<i64> = host_values(run(7).labels.into_data(), "labels").unwrap();
    assert_eq!(again, labels);
    let flips: usize = (0..16)
        .map(|seed| {
            let l: Vec<i64> = host_values(run(seed).labels.into_data(), "labels").unwrap();
            let pos = (0..8732).filter(|&a| l[a] == 2);
            let cx: Vec<f64> = pos.map(|a| priors.boxes[a].center().0).collect();
            (cx.iter().sum::<f64>() / cx.len() as f64 > 150.0) as usize
        })
        .sum();
    assert!(flips > 0 && flips < 16, "{flips} of 16 mirrored");
    let _ = flipped;
}

#[test]
fn look_alikes_share_a_class_when_merged() {
    let dir = tempfile::tempdir().unwrap();
    let generator =
        posekit_data::synth::SyntheticGenerator::new(posekit_data::synth::SynthConfig {
            scenes: 1,
            frames_per_scene: 1,
            width: 64,
            height: 48,
            ..Default::default()
        })
        .unwrap();
    generator.write_bop(dir.path(), "train").unwrap();
    let ds = BopDataset::open(dir.path()).unwrap();
    let merged = DetectionClasses::for_dataset(&ds, true).unwrap();
    let separate = DetectionClasses::for_dataset(&ds, false).unwrap();
    let pair = generator.look_alikes()[0];
    assert_eq!(separate.names.len(), 7);
    assert_eq!(merged.names.len(), 6);
    assert_eq!(merged.class_of[&pair.object], merged.class_of[&pair.twin]);
    assert_ne!(
        separate.class_of[&pair.object],
        separate.class_of[&pair.twin]
    );
    let k = merged.class_of[&pair.twin];
    assert_eq!(merged.names[k - 1], "cup/mug");
    assert_eq!(merged.num_classes(), 7);
}
