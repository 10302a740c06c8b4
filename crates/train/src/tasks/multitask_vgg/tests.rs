use burn::tensor::TensorData;
use burn::tensor::activation::sigmoid;
use nalgebra::Vector3;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_nn::losses::soft_dice_loss;

use super::*;
use crate::tasks::common::{IMAGENET_MEAN, IMAGENET_STD};
use rand::SeedableRng;

fn mask_of(rows: &[&str]) -> Mask {
    let h = rows.len();
    let w = rows[0].len();
    Mask {
        width: w,
        height: h,
        data: rows
            .iter()
            .flat_map(|r| r.chars().map(|c| c == '#'))
            .collect(),
    }
}

fn rows_of(m: &Mask) -> Vec<String> {
    m.data
        .chunks(m.width)
        .map(|r| r.iter().map(|&v| if v { '#' } else { '.' }).collect())
        .collect()
}

#[test]
fn box_dilation_and_erosion_by_hand() {
    let m = mask_of(&[
        "......", //
        ".###..", //
        ".###..", //
        ".###..", //
        "......", //
    ]);
    assert_eq!(rows_of(&morph_box(&m, 3, false)), ["#####."; 5]);
    assert_eq!(
        rows_of(&morph_box(&m, 3, true)),
        ["......", "......", "..#...", "......", "......"]
    );
    // Erosion treats outside the image as background: a full mask loses
    // its border ring.
    let full = mask_of(&["####", "####", "####"]);
    assert_eq!(
        rows_of(&morph_box(&full, 3, true)),
        ["....", ".##.", "...."]
    );
    // Kernel 1 changes nothing.
    assert_eq!(morph_box(&m, 1, true), m);
}

#[test]
fn perturbation_scales_its_kernel_and_never_empties_the_mask() {
    let m = mask_of(&[".....", ".....", "..#..", ".....", "....."]);
    let p = MaskPerturbation {
        probability: 1.0,
        erode_probability: 0.0,
        min_kernel_px: 12,
        max_kernel_px: 12,
    };
    // 12 frame pixels at scale 0.25 → 3 input pixels.
    let mut rng = StdRng::seed_from_u64(1);
    let d = perturb_mask(&m, &p, 0.25, &mut rng);
    assert_eq!(rows_of(&d), [".....", ".###.", ".###.", ".###.", "....."]);
    // An erosion that would leave nothing keeps the mask.
    let e = MaskPerturbation {
        erode_probability: 1.0,
        ..p
    };
    assert_eq!(perturb_mask(&m, &e, 0.25, &mut rng), m);
    // Probability 0: unchanged.
    let off = MaskPerturbation {
        probability: 0.0,
        ..p
    };
    assert_eq!(perturb_mask(&m, &off, 0.25, &mut rng), m);
}

#[test]
fn label_weights_by_hand() {
    // Mean |t| = (0.1, 0.2, 0.8); ω = (10, 5, 1.25), Σ = 16.25.
    let labels = [
        [0.1, -0.2, 0.6, 1.0, 0.0, 0.0, 0.5],
        [-0.1, 0.2, 1.0, 0.5, 0.5, 0.5, 0.5],
    ];
    let w = LabelWeights::from_labels(&labels, false, AxisWeighting::PerAxis).unwrap();
    let expect = [10.0 / 16.25, 5.0 / 16.25, 1.25 / 16.25];
    for (a, b) in w.translation.iter().zip(expect) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    // q: mean |q| = (0.75, 0.25, 0.25, 0.5); ω = (4/3, 4, 4, 2), Σ = 34/3.
    let expect = [4.0 / 34.0, 12.0 / 34.0, 12.0 / 34.0, 6.0 / 34.0];
    for (a, b) in w.rotation.iter().zip(expect) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    let joint = LabelWeights::from_labels(&labels, true, AxisWeighting::PerAxis).unwrap();
    assert_eq!(joint.translation.len(), 7);
    assert!(joint.rotation.is_empty());
    assert!((joint.translation.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    // A component that is zero in every label has no finite weight.
    let zero = [[0.0, 0.1, 0.5, 1.0, 0.0, 0.1, 0.1]; 2];
    let e = LabelWeights::from_labels(&zero, false, AxisWeighting::PerAxis)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("loss.weighting") && e.contains("component 0"),
        "{e}"
    );
}

#[test]
fn spread_weights_by_hand() {
    // t: σ = (0.1, 0.2, 0.2) (each column two values ± σ about its mean);
    // ω = (10, 5, 5), Σ = 20. The depth column, far from zero, is weighted
    // by its spread; the mean-size weights give it an eighth of x's.
    let labels = [
        [0.1, -0.2, 0.6, 1.0, 0.0, 0.0, 0.5],
        [-0.1, 0.2, 1.0, 0.5, 0.5, 0.5, 0.3],
    ];
    let w = LabelWeights::from_labels(&labels, false, AxisWeighting::PerAxisSpread).unwrap();
    for (a, b) in w.translation.iter().zip([0.5, 0.25, 0.25]) {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    // q: σ = (0.25, 0.25, 0.25, 0.1); ω = (4, 4, 4, 10), Σ = 22.
    for (a, b) in w
        .rotation
        .iter()
        .zip([4.0 / 22.0, 4.0 / 22.0, 4.0 / 22.0, 10.0 / 22.0])
    {
        assert!((a - b).abs() < 1e-12, "{a} vs {b}");
    }
    let size = LabelWeights::from_labels(&labels, false, AxisWeighting::PerAxis).unwrap();
    assert!((size.translation[2] / size.translation[0] - 1.0 / 8.0).abs() < 1e-12);
    // A component that never varies has no finite weight, and is named.
    let flat = [
        [0.1, 0.2, 0.5, 1.0, 0.0, 0.1, 0.1],
        [0.3, 0.2, 0.7, 0.9, 0.1, 0.2, 0.3],
    ];
    let e = LabelWeights::from_labels(&flat, false, AxisWeighting::PerAxisSpread)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("component 1") && e.contains("standard deviation"),
        "{e}"
    );
}

#[test]
fn pose_from_output_normalises_and_rejects_degenerate_quaternions() {
    let p = pose_from_output(&[0.1, 0.0, 0.5], &[2.0, 0.0, 0.0, 0.0]).unwrap();
    assert!(p.rotation.angle() < 1e-12);
    assert_eq!(p.translation, Vector3::new(0.1f32 as f64, 0.0, 0.5));
    assert_eq!(
        pose_from_output(&[0.0, 0.0, 0.5], &[0.0; 4]),
        Err(NoPose::DegenerateOutput)
    );
    assert_eq!(
        pose_from_output(&[f32::NAN, 0.0, 0.5], &[1.0, 0.0, 0.0, 0.0]),
        Err(NoPose::DegenerateOutput)
    );
}

fn write_dataset(dir: &Path) {
    SyntheticGenerator::new(SynthConfig {
        scenes: 1,
        frames_per_scene: 3,
        seed: 11,
        ..SynthConfig::default()
    })
    .unwrap()
    .write_bop(dir, "train")
    .unwrap();
}

fn tiny_input() -> FrameInputConfig {
    FrameInputConfig {
        width: 64,
        height: 48,
        ..FrameInputConfig::default()
    }
}

#[test]
fn samples_carry_canonical_labels_and_object_free_pixels() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let ids = [1, 2, 3, 4, 5, 6, 7];
    let data = MultiTaskDataset::from_bop(dir.path(), "train", &ids, &tiny_input()).unwrap();
    assert!(data.samples.len() >= 4, "{}", data.samples.len());
    let ds = BopDataset::open(dir.path()).unwrap();
    let mut symmetric_seen = false;
    for s in &data.samples {
        let frame = &data.frames[s.frame];
        assert_eq!((frame.rgb.width(), frame.rgb.height()), (64, 48));
        assert!((frame.scale - 0.1).abs() < 1e-12);
        // The mask's pixels are not object-free.
        for (k, &inside) in s.mask.data.iter().enumerate() {
            assert!(!(inside && frame.object_free[k]));
        }
        let label_pose = Pose::from_quat_translation(
            [s.label[3], s.label[4], s.label[5], s.label[6]],
            Vector3::new(s.label[0], s.label[1], s.label[2]),
        )
        .unwrap();
        assert!(s.label[3] >= 0.0);
        let sym = ds.models_info()[&ids[s.class]].symmetries().unwrap();
        if sym.is_empty() {
            assert!(label_pose.rotation_error_deg(&s.pose) < 1e-6);
        } else {
            symmetric_seen = true;
            // The label is an equivalent pose: same ADD-S, and it is its
            // own canonical form.
            let model = &data.objects[s.class];
            let d = posekit_metrics::pose_errors::add_m(
                &label_pose,
                &sym.canonical_pose(&s.pose),
                model,
            );
            assert!(d < 1e-6, "{d}");
            let again = sym.canonical_pose(&label_pose);
            assert!(again.rotation_error_deg(&label_pose) < 1e-4);
        }
    }
    assert!(symmetric_seen, "the scenes should hold a symmetric object");
}

#[test]
fn a_batch_replaces_only_object_free_pixels() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let data =
        MultiTaskDataset::from_bop(dir.path(), "train", &[1, 2, 3, 4, 5, 6, 7], &tiny_input())
            .unwrap();
    let device = Device::flex();
    let white = vec![RgbImage::from_pixel(64, 48, image::Rgb([255, 255, 255]))];
    let settings = MultiTaskAugment {
        mask: None,
        background_probability: 1.0,
        color: None,
    };
    let aug = BatchAugment {
        settings: &settings,
        backgrounds: &white,
    };
    let mut rng = StdRng::seed_from_u64(0);
    let batch = make_batch(&data, &[0, 1], Some(aug), &mut rng, &device);
    assert_eq!(batch.rgb.dims(), [2, 3, 48, 64]);
    assert_eq!(batch.mask.dims(), [2, 1, 48, 64]);
    let rgb: Vec<f32> = batch.rgb.into_data().try_into_vec().unwrap();
    let white_r = (1.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0];
    let s = &data.samples[0];
    let frame = &data.frames[s.frame];
    for (k, &v) in rgb.iter().take(64 * 48).enumerate() {
        if frame.object_free[k] {
            assert!((v - white_r).abs() < 1e-5);
        } else {
            let orig =
                (frame.rgb.as_raw()[k * 3] as f32 / 255.0 - IMAGENET_MEAN[0]) / IMAGENET_STD[0];
            assert!((v - orig).abs() < 1e-5);
        }
    }
    let t: Vec<f32> = batch.translation.into_data().try_into_vec().unwrap();
    assert!((f64::from(t[2]) - s.label[2]).abs() < 1e-6);
}

fn tiny_run() -> MultiTaskVggRun {
    MultiTaskVggRun {
        model: MultiTaskVggConfig::new()
            .with_vgg_width_divisor(32)
            .with_vgg_batch_norm(true)
            .with_batch_norm(true)
            .with_mask_widths([4, 4, 8])
            .with_fusion_widths(vec![8])
            .with_pool_grid([1, 2])
            .with_fc_width(16)
            .with_decoder_widths([8, 4, 4, 4, 4]),
        input: tiny_input(),
        backgrounds: BackgroundSource::Synthetic { count: 2, seed: 5 },
        train: TrainConfig {
            epochs: 2,
            batch_size: 4,
            log_every: 1000,
            ..MultiTaskVggRun::default().train
        },
        valid_split: "train".into(),
        ..MultiTaskVggRun::default()
    }
}

#[test]
fn a_tiny_run_trains_saves_and_predicts() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let run = dir.path().join("run");
    let r = tiny_run();
    let result = r
        .train(dir.path(), &run, false, crate::Output::Quiet)
        .unwrap();
    assert_eq!(result.state.epochs_done, 2);
    assert!(result.state.epochs[1].train_loss.unwrap().is_finite());
    let auc = result.state.epochs[1].valid[AUC_METRIC];
    assert!((0.0..=100.0).contains(&auc), "{auc}");
    // The paper's optimiser is the default.
    assert_eq!(r.train.optimizer, OptimizerChoice::keras_rmsprop());
    let device = Device::flex();
    let trained = TrainedMultiTaskVgg::load(&run, &device).unwrap();
    assert_eq!(trained.weights, result.weights);
    let rows = trained.predict_split(dir.path(), "train", &device).unwrap();
    // Every instance with a visible pixel gets a row, also those the
    // training filters leave out.
    let all = trained.samples(dir.path(), "train").unwrap();
    assert_eq!(rows.len(), all.samples.len());
    assert!(all.samples.len() >= result.train_samples);
    assert!(rows.iter().all(|r| r.pose.is_finite() && r.obj_id >= 1));
    // One frame and mask through the public entry point, at frame size.
    let ds = BopDataset::open(dir.path()).unwrap();
    let frame = ds.scene("train", 0).unwrap().load_frame(0).unwrap();
    let mask = frame.instances[0].mask_visib.clone().unwrap();
    let pose = trained.estimate(&frame.rgb, &mask, &device).unwrap();
    assert!(pose.unwrap().is_finite());
    let empty = Mask::new(frame.rgb.width() as usize, frame.rgb.height() as usize);
    assert_eq!(
        trained.estimate(&frame.rgb, &empty, &device).unwrap(),
        Err(NoPose::EmptyMask)
    );
    let wrong = Mask::new(10, 10);
    let e = trained
        .estimate(&frame.rgb, &wrong, &device)
        .unwrap_err()
        .to_string();
    assert!(e.contains("10×10"), "{e}");
}

#[test]
fn the_loss_falls_on_a_fixed_batch() {
    // A few RMSprop steps on one batch: the pose loss drops.
    use burn::optim::GradientsParams;
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let r = tiny_run();
    let data =
        MultiTaskDataset::from_bop(dir.path(), "train", &[1, 2, 3, 4, 5, 6, 7], &r.input).unwrap();
    let labels: Vec<[f64; 7]> = data.samples.iter().map(|s| s.label).collect();
    let weights = LabelWeights::from_labels(&labels, false, AxisWeighting::PerAxis).unwrap();
    let device = Device::flex().autodiff();
    device.seed(3);
    let mut model = r.model.init(&device);
    let mut optim = r.train.optimizer.init(0.0, None);
    let mut rng = StdRng::seed_from_u64(0);
    let batch = make_batch(&data, &[0, 1, 2, 3], None, &mut rng, &device);
    // The total is the pose loss plus λ_M times the dice of the decoder.
    let pose_only = MultiTaskLoss {
        lambda_mask: 0.0,
        ..r.loss.clone()
    };
    let total = multitask_loss(&model, batch.clone(), &r.loss, &weights).into_scalar::<f32>();
    let pose = multitask_loss(&model, batch.clone(), &pose_only, &weights).into_scalar::<f32>();
    let out = model.forward(batch.rgb.clone(), batch.mask.clone());
    let dice = soft_dice_loss(
        sigmoid(out.mask_logits.unwrap()),
        batch.target_mask.clone(),
        1.0,
    )
    .unwrap()
    .into_scalar::<f32>();
    assert!((total - pose - dice).abs() < 1e-5, "{total} {pose} {dice}");
    assert!(dice > 0.5 && pose > 0.0);
    let mut losses = Vec::new();
    for _ in 0..20 {
        let loss = multitask_loss(&model, batch.clone(), &pose_only, &weights);
        losses.push(loss.clone().into_scalar::<f32>());
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(1e-3, model, grads);
    }
    assert!(losses.iter().all(|l| l.is_finite()));
    // The initial weights are not reproducible while other tests draw
    // random numbers at the same time, and the fall depends on them: over
    // 60 seeds (a scratch run), 10 steps left the best of steps 5–9 above
    // half the first loss for 8, while after 20 steps the best of the last
    // 10 was at most 0.54 of it. The bound leaves room above that; steps
    // that do not descend stay near 1.
    let late = losses[10..].iter().copied().fold(f32::INFINITY, f32::min);
    assert!(late < 0.7 * losses[0], "{losses:?}");
}

#[test]
fn a_run_config_file_sets_only_what_it_names() {
    let r: MultiTaskVggRun = crate::settings::from_partial(serde_json::json!({
        "model": {"vgg_width_divisor": 8, "head_layout": "SharedTrunk"},
        "loss": {"weighting": "plain"},
        "backgrounds": {"kind": "directory", "path": "/data/VOC2007/JPEGImages", "max_images": 500}
    }))
    .unwrap();
    assert_eq!(r.model.vgg_width_divisor, 8);
    assert_eq!(r.model.fc_width, 2048);
    assert_eq!(r.loss.weighting, AxisWeighting::Plain);
    assert_eq!(r.train.batch_size, 32);
    assert!(matches!(
        r.backgrounds,
        BackgroundSource::Directory {
            max_images: 500,
            ..
        }
    ));
    // So does another optimiser.
    let r: MultiTaskVggRun = crate::settings::from_partial(serde_json::json!({
        "train": {"optimizer": {"kind": "sgd", "momentum": 0.9}}
    }))
    .unwrap();
    assert_eq!(r.train.optimizer, OptimizerChoice::Sgd { momentum: 0.9 });
    let e = crate::settings::from_partial::<MultiTaskVggRun>(
        serde_json::json!({"loss": {"lamda_mask": 2.0}}),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("loss.lamda_mask"), "{e}");
    // ImageNet weights need the full-width trunk, and a file that is there.
    let d = Device::flex();
    let tiny = tiny_run().model;
    let mut net = tiny.init(&d);
    let e = load_pretrained_vgg(&mut net, &tiny, Path::new("/models/vgg16.pth"))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("pretrained_vgg") && e.contains("divisor 1"),
        "{e}"
    );
    let full = MultiTaskVggConfig::new().with_decoder(false);
    let mut net = full.init(&d);
    let e = load_pretrained_vgg(&mut net, &full, Path::new("/nonexistent/vgg16.pth"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("/nonexistent/vgg16.pth"), "{e}");
    // A missing background folder is an error naming it.
    let e = load_backgrounds(
        &BackgroundSource::Directory {
            path: "/nonexistent/voc".into(),
            max_images: 10,
        },
        32,
        32,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("/nonexistent/voc"), "{e}");
}

#[test]
fn pose_loss_by_hand_and_the_quaternion_sign() {
    let device = Device::flex();
    let rows = |v: &[[f32; 4]]| {
        let flat: Vec<f32> = v.iter().flatten().copied().collect();
        Tensor::<2>::from_data(TensorData::new(flat, [v.len(), 4]), &device)
    };
    let t = |v: &[[f32; 3]]| {
        let flat: Vec<f32> = v.iter().flatten().copied().collect();
        Tensor::<2>::from_data(TensorData::new(flat, [v.len(), 3]), &device)
    };
    let weights = LabelWeights {
        translation: vec![0.5, 0.3, 0.2],
        rotation: vec![0.1, 0.2, 0.3, 0.4],
    };
    let q = [[0.1, 0.5, -0.5, 0.7], [0.9, 0.1, 0.3, -0.3]];
    // Sample 0 predicts −q (the same rotation), sample 1 is off by 0.1 in x.
    let pred_q = [[-0.1, -0.5, 0.5, -0.7], [0.9, 0.2, 0.3, -0.3]];
    let (pt, tt) = (
        [[0.1, 0.0, 0.5], [0.0, 0.0, 1.0]],
        [[0.0, 0.0, 0.5], [0.0, 0.2, 1.0]],
    );
    let run = |loss: &MultiTaskLoss| {
        pose_loss([t(&pt), rows(&pred_q)], [t(&tt), rows(&q)], loss, &weights).into_scalar::<f32>()
            as f64
    };
    let loss = MultiTaskLoss {
        lambda_translation: 2.0,
        lambda_rotation: 3.0,
        ..MultiTaskLoss::default()
    };
    // L_T = (0.5²·0.1² + 0.3²·0.2²) / 2.
    let lt = (0.25 * 0.01 + 0.09 * 0.04) / 2.0;
    // Sample 0: Σ w²(2q)²; sample 1: 0.2²·0.1².
    let s0: f64 = [0.1f64, 0.5, 0.5, 0.7]
        .iter()
        .zip([0.1f64, 0.2, 0.3, 0.4])
        .map(|(q, w)| w * w * 4.0 * q * q)
        .sum();
    let s1 = 0.04 * 0.01;
    let fixed = run(&loss);
    assert!(
        (fixed - (2.0 * lt + 3.0 * (s0 + s1) / 2.0)).abs() < 1e-6,
        "{fixed}"
    );
    let invariant = run(&MultiTaskLoss {
        quaternion_sign_invariant: true,
        ..loss.clone()
    });
    assert!(
        (invariant - (2.0 * lt + 3.0 * s1 / 2.0)).abs() < 1e-6,
        "{invariant}"
    );
    // Keras' plain `mse`: the mean over the components and the batch.
    let plain = run(&MultiTaskLoss {
        weighting: AxisWeighting::Plain,
        quaternion_sign_invariant: true,
        ..loss.clone()
    });
    let lt_plain = (0.01 + 0.04) / 6.0;
    assert!(
        (plain - (2.0 * lt_plain + 3.0 * 0.01 / 8.0)).abs() < 1e-6,
        "{plain}"
    );
    // The joint weights: one set over [t, q], no λ.
    let joint = LabelWeights {
        translation: vec![0.5, 0.3, 0.2, 0.1, 0.2, 0.3, 0.4],
        rotation: Vec::new(),
    };
    let j = pose_loss(
        [t(&pt), rows(&pred_q)],
        [t(&tt), rows(&q)],
        &MultiTaskLoss {
            joint: true,
            ..loss.clone()
        },
        &joint,
    )
    .into_scalar::<f32>() as f64;
    assert!((j - (lt + (s0 + s1) / 2.0)).abs() < 1e-6, "{j}");
}

#[test]
fn the_error_split_scores_each_half_of_the_pose_with_the_other_true() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let ids = [1, 2, 3, 4, 5, 6, 7];
    let data = MultiTaskDataset::from_bop(dir.path(), "train", &ids, &tiny_input()).unwrap();
    let n = data.samples.len();
    assert!(n >= 3, "{n}");
    // Every pose but the last: the true rotation, its translation 3 cm
    // deeper and 4 cm to the side (5 cm off); the last has none.
    let mut poses: Vec<std::result::Result<Pose, NoPose>> = data
        .samples
        .iter()
        .map(|s| {
            Ok(Pose::new(
                s.pose.rotation,
                s.pose.translation + Vector3::new(0.04, 0.0, 0.03),
            ))
        })
        .collect();
    poses[n - 1] = Err(NoPose::EmptyMask);
    let split = PoseErrorSplit::of(&data, &poses);
    for (k, (r, t)) in split
        .add_true_rotation_m
        .iter()
        .zip(&split.add_true_translation_m)
        .enumerate()
    {
        if k == n - 1 {
            assert!(r.is_infinite() && t.is_infinite());
        } else {
            // A pure shift moves every point by its length; the true
            // translation with the (true) rotation is exact.
            assert!((r - 0.05).abs() < 1e-9, "{r}");
            assert!(t.abs() < 1e-9, "{t}");
        }
    }
    assert!((split.median_translation_m - 0.05).abs() < 1e-9);
    assert!((split.median_depth_m - 0.03).abs() < 1e-9);
    assert!((split.median_lateral_m - 0.04).abs() < 1e-9);
    assert!(split.median_rotation_deg.abs() < 1e-6);
    // The pooled AUC counts the missed instance as a failure: that of n − 1
    // errors of 5 cm and one infinite, below that of n errors of 5 cm.
    let (_, _, all) = auc_of_add(&data, &split.add_true_rotation_m).unwrap();
    let mut expect = vec![0.05; n - 1];
    expect.push(f64::INFINITY);
    let expect = 100.0 * posekit_metrics::ycb_auc(&expect, AUC_MAX_M).unwrap();
    let full = 100.0 * posekit_metrics::ycb_auc(&vec![0.05; n], AUC_MAX_M).unwrap();
    assert!(
        (all - expect).abs() < 1e-9 && all < full - 1.0,
        "{all} vs {expect}, {full}"
    );
}
