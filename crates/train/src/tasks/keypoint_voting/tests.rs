use burn::module::Module;
use nalgebra::Point2;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::Intrinsics;
use posekit_models::KeypointBackbone;
use rand::SeedableRng;

use super::data::{random_affine, random_crop};
use super::*;

fn write_dataset(dir: &Path) {
    SyntheticGenerator::new(SynthConfig {
        width: 128,
        height: 96,
        intrinsics: Intrinsics::new(114.0, 114.0, 64.0, 48.0).unwrap(),
        scenes: 1,
        frames_per_scene: 3,
        seed: 21,
        ..SynthConfig::default()
    })
    .unwrap()
    .write_bop(dir, "train")
    .unwrap();
}

fn input() -> KeypointInputConfig {
    KeypointInputConfig {
        width: 64,
        height: 64,
    }
}

fn dataset(dir: &Path) -> KeypointDataset {
    KeypointDataset::from_bop(
        dir,
        "train",
        &[1, 2, 3, 4, 5, 6, 7],
        &KeypointSettings::default(),
        &input(),
    )
    .unwrap()
}

#[test]
fn keypoints_are_farthest_point_samples_and_the_centre_is_optional() {
    // The 8 corners of a box and its centre: FPS from the centre takes the
    // corners first.
    let mut pts: Vec<Point3<f64>> = (0..8)
        .map(|i| {
            Point3::new(
                if i & 1 == 0 { -1.0 } else { 1.0 },
                if i & 2 == 0 { -2.0 } else { 2.0 },
                if i & 4 == 0 { -3.0 } else { 3.0 },
            )
        })
        .collect();
    pts.push(Point3::origin());
    let s = KeypointSettings::default();
    let k = s.keypoints(&pts).unwrap();
    assert_eq!(k.len(), 8);
    assert!(k.iter().all(|p| p.coords.norm() > 3.0));
    let with_centre = KeypointSettings {
        num_keypoints: 5,
        include_centre: true,
        ..KeypointSettings::default()
    };
    let k = with_centre.keypoints(&pts).unwrap();
    assert_eq!(k.len(), 5);
    assert_eq!(k[4], Point3::origin());
    let e = KeypointSettings {
        num_keypoints: 3,
        ..s
    }
    .validate()
    .unwrap_err();
    assert!(e.to_string().contains("keypoints.num_keypoints"), "{e}");
}

#[test]
fn samples_hold_each_instance_and_its_projected_keypoints() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let data = dataset(dir.path());
    assert_eq!(data.samples.len(), 3);
    assert_eq!(data.num_keypoints(), 8);
    let frame = BopDataset::open(dir.path())
        .unwrap()
        .scene("train", 0)
        .unwrap()
        .load_frame(0)
        .unwrap();
    let s = &data.samples[0];
    assert_eq!(s.scale, 0.5);
    assert!(!s.instances.is_empty());
    for (t, inst) in s.instances.iter().enumerate() {
        let gt = frame
            .instances
            .iter()
            .find(|i| i.pose == inst.pose)
            .unwrap();
        assert_eq!(gt.obj_id, inst.obj_id);
        // Keypoints: projected at the frame's scale, then halved (pixel
        // centres: (u + 0.5)·0.5 − 0.5), from the canonical pose of a
        // symmetric object (the annotated one for the others).
        let class = usize::from(inst.class) - 1;
        let target = data.symmetries[class].canonical_pose(&gt.pose);
        let full = posekit_data::targets::project_keypoints(
            &target,
            &data.keypoints[class],
            &frame.intrinsics,
        )
        .unwrap();
        for (a, b) in inst.keypoints.iter().zip(&full) {
            assert!((a.x - ((b.x + 0.5) * 0.5 - 0.5)).abs() < 1e-9);
            assert!((a.y - ((b.y + 0.5) * (64.0 / 96.0) - 0.5)).abs() < 1e-9);
        }
        // The instance map covers about the visible mask's share.
        let share_map = s
            .instance_map
            .iter()
            .filter(|&&v| usize::from(v) == t + 1)
            .count() as f64
            / (64.0 * 64.0);
        let mask = gt.mask_visib.as_ref().unwrap();
        let share_mask = mask.count() as f64 / (128.0 * 96.0);
        assert!(
            (share_map - share_mask).abs() < 0.01,
            "{share_map} {share_mask}"
        );
    }
}

#[test]
fn batch_targets_point_at_the_keypoints_in_the_class_channels() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let data = dataset(dir.path());
    let d = posekit_nn::testing::test_device();
    let mut rng = StdRng::seed_from_u64(1);
    let b = make_batch(&data, &[0], None, &mut rng, &d);
    let (w, plane, k) = (64usize, 64 * 64, 8);
    let dirs: Vec<f32> = b.directions.into_data().try_to_vec().unwrap();
    let kps: Vec<f32> = b.keypoints.into_data().try_to_vec().unwrap();
    let ch: Vec<i64> = b
        .channels
        .into_data()
        .convert::<i64>()
        .try_to_vec()
        .unwrap();
    let labels: Vec<i64> = b.labels.into_data().convert::<i64>().try_to_vec().unwrap();
    let mask: Vec<f32> = b.mask.into_data().try_to_vec().unwrap();
    let s = &data.samples[0];
    let mut checked = 0;
    for q in 0..plane {
        let slot = usize::from(s.instance_map[q]);
        assert_eq!(mask[q], if slot > 0 { 1.0 } else { 0.0 });
        if slot == 0 {
            assert_eq!(labels[q], 0);
            continue;
        }
        let inst = &s.instances[slot - 1];
        assert_eq!(labels[q], i64::from(inst.class));
        for j in 0..k {
            let kp = inst.keypoints[j];
            let (dx, dy) = (kp.x - (q % w) as f64, kp.y - (q / w) as f64);
            let n = (dx * dx + dy * dy).sqrt();
            let at = |c: usize| (2 * j + c) * plane + q;
            assert!((f64::from(dirs[at(0)]) - dx / n).abs() < 1e-5);
            assert!((f64::from(dirs[at(1)]) - dy / n).abs() < 1e-5);
            assert!((f64::from(kps[at(0)]) - kp.x).abs() < 1e-3);
            let block = (usize::from(inst.class) - 1) * 2 * k;
            assert_eq!(ch[at(1)], (block + 2 * j + 1) as i64);
        }
        checked += 1;
    }
    assert!(checked > 100);
}

#[test]
fn augmentation_moves_the_keypoints_with_the_pixels() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let data = dataset(dir.path());
    let d = posekit_nn::testing::test_device();
    let aug = KeypointAugment {
        color: None,
        ..KeypointAugment::default()
    };
    let s = &data.samples[0];
    for seed in 0..4 {
        // The same draw as make_batch's: the affine comes after the colour
        // jitter, which is off.
        let mut rng = StdRng::seed_from_u64(seed);
        let m = random_affine(&aug, 64, 64, &mut StdRng::seed_from_u64(seed));
        let b = make_batch(&data, &[0], Some(&aug), &mut rng, &d);
        let labels: Vec<i64> = b.labels.into_data().convert::<i64>().try_to_vec().unwrap();
        let kps: Vec<f32> = b.keypoints.into_data().try_to_vec().unwrap();
        let plane = 64 * 64;
        // Every labelled pixel's keypoint 0 is the original keypoint moved
        // by the affine.
        let mut seen = 0;
        for q in (0..plane).filter(|&q| labels[q] > 0) {
            let class = labels[q] as u8;
            let moved: Vec<(f64, f64)> = s
                .instances
                .iter()
                .filter(|t| t.class == class)
                .map(|t| {
                    let p = t.keypoints[0];
                    (
                        m[0] * p.x + m[1] * p.y + m[2],
                        m[3] * p.x + m[4] * p.y + m[5],
                    )
                })
                .collect();
            let got = (f64::from(kps[q]), f64::from(kps[plane + q]));
            assert!(
                moved
                    .iter()
                    .any(|v| (v.0 - got.0).abs() < 1e-3 && (v.1 - got.1).abs() < 1e-3),
                "seed {seed} pixel {q}: {got:?} not in {moved:?}"
            );
            seen += 1;
        }
        assert!(seen > 0);
        // The pixels move with the same affine: the label map's centroid
        // of the largest instance is its moved centroid (up to the border).
        let centroid = |pts: &[(f64, f64)]| {
            let n = pts.len() as f64;
            (
                pts.iter().map(|p| p.0).sum::<f64>() / n,
                pts.iter().map(|p| p.1).sum::<f64>() / n,
            )
        };
        let c = s.instances[0].class;
        let before: Vec<(f64, f64)> = (0..plane)
            .filter(|&q| {
                s.instance_map[q] > 0 && s.instances[usize::from(s.instance_map[q]) - 1].class == c
            })
            .map(|q| ((q % 64) as f64, (q / 64) as f64))
            .collect();
        let after: Vec<(f64, f64)> = (0..plane)
            .filter(|&q| labels[q] == i64::from(c))
            .map(|q| ((q % 64) as f64, (q / 64) as f64))
            .collect();
        if after.len() * 10 < before.len() * 9 {
            continue; // cut by the border: the centroid moves
        }
        let (bx, by) = centroid(&before);
        let want = (m[0] * bx + m[1] * by + m[2], m[3] * bx + m[4] * by + m[5]);
        let got = centroid(&after);
        assert!(
            (want.0 - got.0).abs() < 1.5 && (want.1 - got.1).abs() < 1.5,
            "seed {seed}: {got:?} vs {want:?}"
        );
    }
}

#[test]
fn crops_are_cut_around_an_instance_at_the_frames_scale() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    // The frames at their own 128×96: the crops see them at scale 1.
    let native = KeypointInputConfig {
        width: 128,
        height: 96,
    };
    let data = KeypointDataset::from_bop(
        dir.path(),
        "train",
        &[1, 2, 3, 4, 5, 6, 7],
        &KeypointSettings::default(),
        &native,
    )
    .unwrap();
    let d = posekit_nn::testing::test_device();
    let crop = KeypointCrop {
        width: 64,
        height: 32,
        max_offset: 0.25,
        context_share: 0.0,
    };
    let aug = KeypointAugment {
        color: None,
        crop: Some(crop),
        ..KeypointAugment::default()
    };
    let (w, h) = (64usize, 32usize);
    let mut centred = 0;
    for seed in 0..8 {
        let i = (seed % data.samples.len() as u64) as usize;
        let s = &data.samples[i];
        // make_batch draws the crop first (the colour jitter is off).
        let m = random_crop(s, &aug, &crop, &mut StdRng::seed_from_u64(seed));
        let b = make_batch(
            &data,
            &[i],
            Some(&aug),
            &mut StdRng::seed_from_u64(seed),
            &d,
        );
        assert_eq!(b.rgb.dims(), [1, 3, h, w]);
        assert_eq!(b.directions.dims(), [1, 16, h, w]);
        let labels: Vec<i64> = b.labels.into_data().convert::<i64>().try_to_vec().unwrap();
        let kps: Vec<f32> = b.keypoints.into_data().try_to_vec().unwrap();
        let moved = |p: Point2<f64>| {
            (
                m[0] * p.x + m[1] * p.y + m[2],
                m[3] * p.x + m[4] * p.y + m[5],
            )
        };
        // Every labelled pixel's keypoint 0 is its instance's, moved by the
        // crop's matrix.
        for q in (0..w * h).filter(|&q| labels[q] > 0) {
            let got = (f64::from(kps[q]), f64::from(kps[w * h + q]));
            assert!(
                s.instances
                    .iter()
                    .filter(|t| i64::from(t.class) == labels[q])
                    .map(|t| moved(t.keypoints[0]))
                    .any(|v| (v.0 - got.0).abs() < 1e-3 && (v.1 - got.1).abs() < 1e-3),
                "seed {seed} pixel {q}: {got:?}"
            );
        }
        // The matrix puts one instance's visible centre within the offset
        // of the window's centre.
        let slots = 1..=s.instances.len();
        let near = slots.into_iter().any(|slot| {
            let pts: Vec<(f64, f64)> = (0..s.instance_map.len())
                .filter(|&q| usize::from(s.instance_map[q]) == slot)
                .map(|q| ((q % 128) as f64, (q / 128) as f64))
                .collect();
            let n = pts.len() as f64;
            let c = Point2::new(
                pts.iter().map(|p| p.0).sum::<f64>() / n,
                pts.iter().map(|p| p.1).sum::<f64>() / n,
            );
            let (x, y) = moved(c);
            (x - 31.5).abs() <= 0.25 * 64.0 + 1e-6 && (y - 15.5).abs() <= 0.25 * 32.0 + 1e-6
        });
        assert!(near, "seed {seed}: no instance at the window's centre");
        centred += usize::from(labels.iter().any(|&l| l > 0));
    }
    // Around an instance, the crop shows it.
    assert_eq!(centred, 8);
    // A window that is not a multiple of 32 is refused, naming the field.
    let bad = KeypointCrop { width: 100, ..crop };
    assert!(
        bad.validate()
            .unwrap_err()
            .to_string()
            .contains("augment.crop")
    );
}

#[test]
fn perfect_outputs_give_the_true_pose_and_small_masks_are_not_found() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let data = dataset(dir.path());
    let d = posekit_nn::testing::test_device();
    let s = &data.samples[0];
    let mut rng = StdRng::seed_from_u64(2);
    let b = make_batch(&data, &[0], None, &mut rng, &d);
    let (m, k, plane) = (7usize, 8usize, 64 * 64);
    let labels: Vec<i64> = b.labels.into_data().convert::<i64>().try_to_vec().unwrap();
    let dirs: Vec<f32> = b.directions.into_data().try_to_vec().unwrap();
    // One-hot logits and the true directions in each pixel's class block.
    let mut seg = vec![0f32; (m + 1) * plane];
    let mut vectors = vec![0f32; m * 2 * k * plane];
    for q in 0..plane {
        let c = labels[q] as usize;
        seg[c * plane + q] = 10.0;
        if c > 0 {
            for j in 0..2 * k {
                vectors[((c - 1) * 2 * k + j) * plane + q] = dirs[j * plane + q];
            }
        }
    }
    let out = HostOutput {
        size: [64, 64],
        seg,
        vectors,
    };
    // The report's diagnostics of these outputs: every vector points at
    // its keypoint and every visible pixel has its class.
    for (slot, inst) in s.instances.iter().enumerate() {
        let class = usize::from(inst.class) - 1;
        let (sum, count) = super::eval::direction_agreement(s, &out, slot, class);
        assert!(
            count > 0 && (sum / count as f64 - 1.0).abs() < 1e-6,
            "{sum} / {count}"
        );
        let [visible, given, both] = super::eval::mask_overlap(s, &out, slot, class);
        assert_eq!(both, visible);
        assert!(given >= visible);
    }
    let zero = HostOutput {
        vectors: vec![0.0; out.vectors.len()],
        ..out.clone()
    };
    let (sum, count) =
        super::eval::direction_agreement(s, &zero, 0, usize::from(s.instances[0].class) - 1);
    assert!(count > 0 && sum == 0.0);
    let poses = estimate_poses(
        &out,
        &data.keypoints,
        &s.intrinsics,
        &KeypointInference::default(),
        &mut rng,
    );
    let mut found = 0;
    for inst in &s.instances {
        let pixels = s
            .instance_map
            .iter()
            .filter(|&&v| v > 0 && s.instances[usize::from(v) - 1].class == inst.class)
            .count();
        let single = s.instances.iter().filter(|t| t.class == inst.class).count() == 1;
        match &poses[usize::from(inst.class) - 1] {
            Ok(p) if single => {
                let dt = (p.pose.translation - inst.pose.translation).norm();
                assert!(dt < 2e-3, "object {}: {dt} m", inst.obj_id);
                for (a, b) in p.keypoints.iter().zip(&inst.keypoints) {
                    assert!((a - b).norm() < 0.05, "{a} vs {b}");
                }
                found += 1;
            }
            Ok(_) => {}
            Err(e) => assert!(pixels < 30, "object {}: {e}", inst.obj_id),
        }
    }
    assert!(found > 0);
    // Classes absent from the frame: too small a mask.
    let absent = (1..=7u8)
        .find(|c| s.instances.iter().all(|t| t.class != *c))
        .unwrap();
    assert!(matches!(
        poses[usize::from(absent) - 1],
        Err(NotFound::MaskTooSmall { pixels: 0, .. })
    ));
}

#[test]
fn the_loss_sums_its_weighted_terms_and_the_ablation_drops_voting() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path());
    let data = dataset(dir.path());
    let d = posekit_nn::testing::test_device();
    let net = KeypointVotingConfig::new(7)
        .with_backbone(KeypointBackbone::PvnetResNet18)
        .with_pvnet_widths([16, 16, 8, 8, 8])
        .init(&d);
    let batch = || make_batch(&data, &[0, 1], None, &mut StdRng::seed_from_u64(3), &d);
    let cfg = KeypointLossConfig::default();
    let l = keypoint_loss(&net, batch(), &cfg, 0.01, &[]);
    let v = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
    let (total, seg, vec, vot) = (v(l.total), v(l.seg), v(l.vector), v(l.voting));
    assert!(vot > 0.0 && seg > 0.0 && vec > 0.0);
    assert!((total - (seg + vec + 0.01 * vot)).abs() < 1e-4 * total.abs().max(1.0));
    let off = KeypointLossConfig {
        voting_loss: false,
        ..cfg
    };
    let l = keypoint_loss(&net, batch(), &off, 0.01, &[]);
    assert_eq!(v(l.voting), 0.0);
    // The paper's sums over the 8 keypoints (the default) against
    // clean-pvnet's means: 2·8 vector components, 8 voting terms.
    let mean = KeypointLossConfig {
        reduction: VectorLossReduction::MeanOverKeypoints,
        ..cfg
    };
    let m = keypoint_loss(&net, batch(), &mean, 0.01, &[]);
    assert!((16.0 * v(m.vector) - vec).abs() < 1e-5 * vec, "{vec}");
    assert!((8.0 * v(m.voting) - vot).abs() < 1e-5 * vot, "{vot}");
    assert!((v(m.seg) - seg).abs() < 1e-6 * seg);
    // Class weights change only the cross-entropy: uniform weights give the
    // same loss, heavier object classes a larger one.
    let ones = keypoint_loss(&net, batch(), &cfg, 0.01, &[1.0; 8]);
    assert!((v(ones.seg) - seg).abs() < 1e-5 * seg);
    let heavy = keypoint_loss(
        &net,
        batch(),
        &cfg,
        0.01,
        &[1.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0],
    );
    assert!((v(heavy.vector) - vec).abs() < 1e-6 * vec.max(1.0));
    assert!(v(heavy.seg) != seg);
    // The label maps the weights come from: each pixel's instance class.
    let maps = data.label_maps();
    let s0 = &data.samples[0];
    for (q, &c) in maps[0].iter().enumerate() {
        let slot = usize::from(s0.instance_map[q]);
        assert_eq!(
            c,
            if slot == 0 {
                0
            } else {
                s0.instances[slot - 1].class
            }
        );
    }
    // Each weighted term's gradient on the shared features: the values are
    // the loss's own, a term twice as heavy has twice the gradient, and
    // the ablation's voting term has none.
    let ad = d.clone().autodiff();
    let net_ad = net.clone().fork(&ad);
    let abatch = || make_batch(&data, &[0, 1], None, &mut StdRng::seed_from_u64(3), &ad);
    let g = loss_term_gradients(&net_ad, abatch(), &cfg, 0.01, &[]);
    let names: Vec<&str> = g.iter().map(|t| t.term).collect();
    assert_eq!(names, ["seg", "vector", "voting"]);
    // (In training mode: batch norm on the batch's statistics.)
    let l = keypoint_loss(&net_ad, abatch(), &cfg, 0.01, &[]);
    let (seg, vec, vot) = (v(l.seg), v(l.vector), v(l.voting));
    for (t, want) in g.iter().zip([seg, vec, 0.01 * vot]) {
        assert!(
            (t.value - want).abs() < 1e-4 * want.max(1e-3),
            "{t:?} vs {want}"
        );
        assert!(t.feature_grad_norm > 0.0, "{t:?}");
    }
    let heavier = KeypointLossConfig {
        lambda_seg: 2.0,
        ..cfg
    };
    let h = loss_term_gradients(&net_ad, abatch(), &heavier, 0.02, &[]);
    for k in [0, 2] {
        let ratio = h[k].feature_grad_norm / g[k].feature_grad_norm;
        assert!((ratio - 2.0).abs() < 1e-3, "{}: {ratio}", g[k].term);
    }
    let ablated = loss_term_gradients(&net_ad, abatch(), &off, 0.01, &[]);
    assert_eq!((ablated[2].value, ablated[2].feature_grad_norm), (0.0, 0.0));
    // λ₂: 1e-3, ×1.1 per epoch, capped at 1e-2 (reached after 25 epochs).
    assert!((cfg.lambda_pv(0) - 1e-3).abs() < 1e-15);
    assert!((cfg.lambda_pv(2) - 1.21e-3).abs() < 1e-12);
    assert!(cfg.lambda_pv(24) < 1e-2);
    assert_eq!(cfg.lambda_pv(30), 1e-2);
}

#[test]
fn views_a_symmetry_makes_equivalent_get_the_same_keypoint_targets() {
    use nalgebra::{Rotation3, Unit, Vector3};
    use posekit_data::synth::meshes::BuiltinObject;
    use posekit_geometry::Pose;

    // The box (half turns about its axes) and the cylinder (any turn about
    // z), each seen at a pose and at the pose turned by a symmetry.
    let generator = SyntheticGenerator::new(SynthConfig {
        objects: vec![BuiltinObject::Box, BuiltinObject::Cylinder],
        detail: 16,
        ..SynthConfig::default()
    })
    .unwrap();
    let info = generator.models_info().unwrap();
    let settings = KeypointSettings::default();
    let keypoints: Vec<Vec<Point3<f64>>> = generator
        .objects()
        .iter()
        .map(|o| settings.keypoints(&o.mesh.positions).unwrap())
        .collect();
    let symmetries = [1, 2].map(|id| info[&id].symmetries().unwrap()).to_vec();
    let targets = |pose: Pose, index: usize, canonical: bool| -> Vec<Point2<f64>> {
        let mut data = KeypointDataset {
            samples: Vec::new(),
            class_ids: vec![1, 2],
            keypoints: keypoints.clone(),
            models: Vec::new(),
            symmetries: if canonical {
                symmetries.clone()
            } else {
                Vec::new()
            },
        };
        let frame = generator.render_placed(0, 0, &[(index, pose)]).unwrap();
        data.push_frame(&frame, &input()).unwrap();
        data.samples[0].instances[0].keypoints.clone()
    };
    let view = Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(1.0, 0.4, 0.2)), 0.9);
    let at = |r: Rotation3<f64>| Pose::new(r, Vector3::new(0.0, 0.0, 0.4));
    let turn = |axis: Vector3<f64>, angle: f64| {
        Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle)
    };
    for (index, symmetry) in [
        (0, turn(Vector3::x(), std::f64::consts::PI)),
        (0, turn(Vector3::z(), std::f64::consts::PI)),
        (1, turn(Vector3::z(), 1.3)),
    ] {
        let (a, b) = (at(view), at(view * symmetry));
        let (ka, kb) = (targets(a, index, true), targets(b, index, true));
        for (p, q) in ka.iter().zip(&kb) {
            assert!((p - q).norm() < 1e-6, "object {index}: {p} vs {q}");
        }
        // The annotated poses put the same keypoints elsewhere.
        let (ra, rb) = (targets(a, index, false), targets(b, index, false));
        let moved = ra
            .iter()
            .zip(&rb)
            .map(|(p, q)| (p - q).norm())
            .fold(0.0, f64::max);
        assert!(moved > 1.0, "object {index}: {moved} px");
    }
}
