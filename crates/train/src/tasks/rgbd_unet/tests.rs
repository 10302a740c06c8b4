use std::collections::BTreeMap;

use burn::tensor::Tensor;
use posekit_data::bop::BopDataset;
use posekit_data::image_io::read_labels;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use rand::{SeedableRng, rngs::StdRng};

use super::*;
use crate::tasks::common::{ClassWeighting, class_weights};
use crate::tasks::segmentation::{
    MIOU_METRIC, SegAugment, SegDataset, SegInputConfig, SplitSegmentation, look_alike_aliases,
    make_batch, predict_frames, report_names, segmentation_loss,
};
use crate::trainer::host_values;

#[test]
fn median_frequency_weights_by_hand() {
    // Frame A: 6 background, 2 of class 1 (8 px). Frame B: 4 background,
    // 4 of class 2 (8 px). Class 3 never appears.
    let a = [0u8, 0, 0, 0, 0, 0, 1, 1];
    let b = [0u8, 0, 0, 0, 2, 2, 2, 2];
    // f₀ = 10/16, f₁ = 2/8, f₂ = 4/8; median of (0.625, 0.25, 0.5) = 0.5.
    let w = class_weights(ClassWeighting::MedianFrequency, &[&a, &b], 4);
    let expected = [0.5 / 0.625, 0.5 / 0.25, 1.0, 1.0];
    for (got, want) in w.iter().zip(expected) {
        assert!((f64::from(*got) - want).abs() < 1e-6, "{w:?}");
    }
    let sqrt = class_weights(ClassWeighting::SqrtMedianFrequency, &[&a, &b], 4);
    for (got, want) in sqrt.iter().zip(expected) {
        assert!((f64::from(*got) - want.sqrt()).abs() < 1e-6, "{sqrt:?}");
    }
    assert_eq!(
        class_weights(ClassWeighting::Uniform, &[&a, &b], 4),
        vec![1.0; 4]
    );
}

#[test]
fn depth_is_offset_and_scaled_and_holes_are_zero() {
    let input = SegInputConfig::default();
    // Raw units of 0.1 mm: 0 (hole), 1.0 m, 1.5 m, 0.5 m.
    let v = input.encode_depth(&[0, 10_000, 15_000, 5_000], 1e-4);
    assert_eq!(v, vec![0.0, 0.0, 1.0, -1.0]);
    let bad = SegInputConfig {
        depth_scale_m: 0.0,
        ..SegInputConfig::default()
    };
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("input.depth_scale_m"), "{e}");
}

fn write_dataset(dir: &Path) {
    SyntheticGenerator::new(SynthConfig {
        width: 128,
        height: 96,
        scenes: 1,
        frames_per_scene: 4,
        seed: 12,
        ..SynthConfig::default()
    })
    .unwrap()
    .write_bop(dir, "train")
    .unwrap();
}

fn tiny_input() -> SegInputConfig {
    SegInputConfig {
        width: 32,
        height: 24,
        ..SegInputConfig::default()
    }
}

#[test]
fn merged_look_alikes_share_one_class_named_after_both() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let ds = BopDataset::open(dir.path()).unwrap();
    let all: Vec<u32> = (1..=7).collect();
    // The generator's catalogue pairs the mug (6) with the cup (7).
    let aliases = look_alike_aliases(&ds, &all).unwrap();
    assert_eq!(aliases, BTreeMap::from([(6, 7)]));
    assert!(look_alike_aliases(&ds, &[1, 6]).unwrap().is_empty());
    let classes = [1, 2, 3, 4, 5, 7];
    let data =
        SegDataset::from_bop_merged(dir.path(), "train", &classes, &aliases, &tiny_input(), true)
            .unwrap();
    assert_eq!(data.num_classes(), 7);
    assert_eq!((data.class_of(6), data.class_of(7)), (6, 6));
    let frame = ds.scene("train", 0).unwrap().load_frame(0).unwrap();
    let full = data.frames[0].full_labels.as_ref().unwrap();
    for inst in &frame.instances {
        // The mug takes the cup's class; every other object its own.
        let shown = if inst.obj_id == 6 { 7 } else { inst.obj_id };
        let want = classes.iter().position(|&c| c == shown).unwrap() as u8 + 1;
        for (k, &m) in inst.mask_visib.as_ref().unwrap().data.iter().enumerate() {
            if m {
                assert_eq!(full[k], want, "object {} pixel {k}", inst.obj_id);
            }
        }
    }
    let names = report_names(dir.path(), &classes, &aliases).unwrap();
    assert_eq!(names[6], "cup/mug");
    // An alias onto no class, or of an object with a class of its own.
    let e = SegDataset::new(vec![1, 7])
        .unwrap()
        .with_aliases(BTreeMap::from([(6, 5)]))
        .unwrap_err();
    assert!(e.to_string().contains("object 6"), "{e}");
    assert!(
        SegDataset::new(vec![1, 7])
            .unwrap()
            .with_aliases(BTreeMap::from([(1, 7)]))
            .is_err()
    );
}

#[test]
fn frames_carry_class_maps_at_both_sizes() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    // Objects 2 and 5 only: every other object is background.
    let data = SegDataset::from_bop(dir.path(), "train", &[2, 5], &tiny_input(), true).unwrap();
    assert_eq!(data.frames.len(), 4);
    assert_eq!(data.num_classes(), 3);
    let ds = BopDataset::open(dir.path()).unwrap();
    let frame = ds.scene("train", 0).unwrap().load_frame(0).unwrap();
    let f = &data.frames[0];
    assert_eq!(f.full_size, [128, 96]);
    assert_eq!(f.labels.len(), 32 * 24);
    assert_eq!(f.depth.len(), 32 * 24);
    let full = f.full_labels.as_ref().unwrap();
    for inst in &frame.instances {
        let mask = inst.mask_visib.as_ref().unwrap();
        let want = match inst.obj_id {
            2 => 1,
            5 => 2,
            _ => 0,
        };
        for (k, &m) in mask.data.iter().enumerate() {
            if m {
                assert_eq!(full[k], want, "object {} pixel {k}", inst.obj_id);
            }
        }
    }
    // The small map is the nearest-neighbour resample of the large one
    // (every 4th pixel of each 4×4 block, up to the sampling phase): the
    // class shares agree within a few pixels.
    let share = |v: &[u8], c: u8| v.iter().filter(|&&x| x == c).count() as f64 / v.len() as f64;
    for c in 0..3 {
        assert!(
            (share(&f.labels, c) - share(full, c)).abs() < 0.05,
            "class {c}"
        );
    }
    // Depth: the background plane lies beyond the objects.
    assert!(f.depth.iter().all(|d| d.is_finite()));
}

#[test]
fn a_flip_mirrors_colour_depth_and_labels_together() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let data = SegDataset::from_bop(
        dir.path(),
        "train",
        &[1, 2, 3, 4, 5, 6, 7],
        &tiny_input(),
        false,
    )
    .unwrap();
    let device = Device::flex();
    let flip = SegAugment {
        flip_probability: 1.0,
        color: None,
    };
    let mut rng = StdRng::seed_from_u64(0);
    let plain = make_batch(&data, &[1], None, &mut rng, &device);
    let flipped = make_batch(&data, &[1], Some(&flip), &mut rng, &device);
    assert_eq!(plain.rgb.dims(), [1, 3, 24, 32]);
    assert_eq!(plain.labels.dims(), [1, 24, 32]);
    let mirror4 = |t: Tensor<4>| t.flip([3]).into_data();
    assert_eq!(mirror4(plain.rgb), flipped.rgb.into_data());
    assert_eq!(mirror4(plain.depth), flipped.depth.into_data());
    assert_eq!(
        plain.labels.flip([2]).into_data(),
        flipped.labels.into_data()
    );
}

fn tiny_run() -> RgbdUnetRun {
    RgbdUnetRun {
        model: RgbdUnetConfig::new(0)
            .with_widths(vec![4, 8])
            .with_bottleneck_width(8),
        input: tiny_input(),
        class_weighting: ClassWeighting::MedianFrequency,
        train: TrainConfig {
            epochs: 2,
            batch_size: 2,
            log_every: 1000,
            ..RgbdUnetRun::default().train
        },
        valid_split: "train".into(),
        ..RgbdUnetRun::default()
    }
}

#[test]
fn a_tiny_run_trains_saves_and_writes_label_images() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let run = dir.path().join("run");
    let result = tiny_run()
        .train(dir.path(), &run, false, crate::Output::Quiet)
        .unwrap();
    assert_eq!(result.state.epochs_done, 2);
    assert_eq!(result.class_ids, vec![1, 2, 3, 4, 5, 6, 7]);
    assert_eq!(result.class_weights.len(), 8);
    let miou = result.state.epochs[1].valid[MIOU_METRIC];
    assert!((0.0..=1.0).contains(&miou), "{miou}");
    let device = Device::flex();
    let trained = TrainedRgbdUnet::load(&run, &device).unwrap();
    let out = dir.path().join("labels");
    let SplitSegmentation {
        files,
        report,
        similarity,
    } = trained
        .predict_split(dir.path(), "train", &out, &device)
        .unwrap();
    assert_eq!(files.len(), 4);
    assert_eq!(files[0], out.join("000000/000000.png"));
    assert_eq!(report.classes.len(), 8);
    assert_eq!(report.classes[0].name, "background");
    // The label image holds object ids at the frame's size, and it is the
    // class map of `segment` with classes turned into ids.
    let (w, h, ids) = read_labels(&files[0]).unwrap();
    assert_eq!((w, h), (128, 96));
    let ds = BopDataset::open(dir.path()).unwrap();
    let frame = ds.scene("train", 0).unwrap().load_frame(0).unwrap();
    let classes = trained.segment(&frame, &device).unwrap();
    let as_ids: Vec<u8> = classes
        .iter()
        .map(|&c| {
            if c == 0 {
                0
            } else {
                trained.net.class_ids[usize::from(c) - 1] as u8
            }
        })
        .collect();
    assert_eq!(ids, as_ids);
    // The validation metric is the report's mIoU on the same frames.
    let again = trained
        .evaluate(
            dir.path(),
            &trained.frames(dir.path(), "train").unwrap(),
            &device,
        )
        .unwrap();
    assert_eq!(again.0.mean_iou, report.mean_iou);
    // And so are the label-image scores, averaged over the four frames.
    assert_eq!(again.1, similarity);
    assert!(similarity.is_some_and(|s| (0.0..=64.0).contains(&s.p_hash)));
    // A network with another class count is an error, not wrapped labels.
    let wrong = RgbdUnetConfig::new(3)
        .with_widths(vec![4])
        .with_bottleneck_width(4)
        .init(&device);
    let frames = trained.frames(dir.path(), "train").unwrap();
    let e = predict_frames(&wrong, &frames, &[0], &device)
        .unwrap_err()
        .to_string();
    assert!(e.contains("model.num_classes"), "{e}");
}

#[test]
fn the_loss_falls_on_a_fixed_batch_and_matches_its_definition() {
    use burn::optim::GradientsParams;
    use burn::tensor::activation::log_softmax;
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let r = tiny_run();
    let data =
        SegDataset::from_bop(dir.path(), "train", &[1, 2, 3, 4, 5, 6, 7], &r.input, false).unwrap();
    let device = Device::flex().autodiff();
    device.seed(4);
    let config = r.model_config(7).unwrap();
    let mut model = config.init(&device);
    let mut rng = StdRng::seed_from_u64(0);
    let batch = make_batch(&data, &[0, 1, 2, 3], None, &mut rng, &device);
    // Uniform weights: the mean over pixels of −log p(label).
    let uniform = vec![1.0; 8];
    let loss = segmentation_loss(&model, batch.clone(), &uniform, 0.0).into_scalar::<f32>();
    let logits = model.forward(batch.rgb.clone(), batch.depth.clone());
    let lp: Vec<f32> = log_softmax(logits, 1).into_data().try_into_vec().unwrap();
    let labels: Vec<i64> = host_values(batch.labels.clone().into_data(), "labels").unwrap();
    let (hw, c) = (24 * 32, 8);
    let manual: f64 = labels
        .iter()
        .enumerate()
        .map(|(i, &l)| {
            let (b, k) = (i / hw, i % hw);
            -f64::from(lp[(b * c + l as usize) * hw + k])
        })
        .sum::<f64>()
        / labels.len() as f64;
    assert!((f64::from(loss) - manual).abs() < 1e-4, "{loss} {manual}");
    let mut optim = r.train.optimizer.init(0.0, None);
    let mut losses = Vec::new();
    for _ in 0..40 {
        let loss = segmentation_loss(&model, batch.clone(), &uniform, 0.0);
        losses.push(loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(1e-2, model, grads);
    }
    assert!(losses.iter().all(|l| l.is_finite()));
    // The initial weights are not reproducible while other tests draw
    // random numbers at the same time: over 40 seeds (a scratch run) the
    // last loss was 0.30–0.56 of the first, so 0.5 failed for 3 of them.
    // Steps that do not descend stay near 1.
    assert!(losses[39] < 0.7 * losses[0], "{losses:?}");
}

#[test]
fn run_settings_are_checked_and_partial_files_merge() {
    let r: RgbdUnetRun = crate::settings::from_partial(serde_json::json!({
        "model": {"depth_branch": false, "widths": [16, 32, 64]},
        "class_weighting": "median_frequency"
    }))
    .unwrap();
    assert!(!r.model.depth_branch);
    assert_eq!(r.model.widths, vec![16, 32, 64]);
    assert_eq!(r.model.bottleneck_width, 1024);
    assert_eq!(r.class_weighting, ClassWeighting::MedianFrequency);
    assert_eq!(r.model_config(7).unwrap().num_classes, 8);
    let wrong = RgbdUnetRun {
        model: RgbdUnetConfig::new(5),
        ..RgbdUnetRun::default()
    };
    let e = wrong.model_config(7).unwrap_err().to_string();
    assert!(e.contains("model.num_classes"), "{e}");
    assert!(SegDataset::new(vec![]).is_err());
    assert!(SegDataset::new((1..=255).collect()).is_err());
    let e = SegDataset::from_bop(
        Path::new("/nonexistent/bop"),
        "train",
        &[1],
        &tiny_input(),
        false,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("/nonexistent/bop"), "{e}");
}
