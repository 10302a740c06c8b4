use posekit_data::bop::Frame;
use posekit_geometry::Intrinsics;

use super::*;
use posekit_models::rgbd_classifier::input::surface_normals;
use posekit_models::rgbd_classifier::{ClassifierSample, DEPTH_FAR, crop_instance};

#[test]
fn normals_of_a_tilted_plane_are_its_unit_normal_facing_the_camera() {
    // The plane z = 1 + 0.5·X (metres, camera frame) seen through
    // fx = fy = 100, c = (8, 8): a pixel (u, v) looks along
    // ((u − 8)/100, (v − 8)/100, 1), so its depth is
    // z = 1 / (1 − 0.5·(u − 8)/100). The plane's normal is
    // (0.5, 0, −1)/√1.25 = (0.447, 0, −0.894) toward the camera.
    let k = Intrinsics::new(100.0, 100.0, 8.0, 8.0).unwrap();
    let s = 16;
    let mut metres: Vec<f64> = (0..s * s)
        .map(|i| 1.0 / (1.0 - 0.5 * ((i % s) as f64 - 8.0) / 100.0))
        .collect();
    // A hole: no normal there; its neighbours fall back to one-sided
    // differences and stay exact (the surface is planar).
    metres[5 * s + 5] = 0.0;
    let n = surface_normals(&metres, &k, s);
    let want = [0.5 / 1.25f32.sqrt(), 0.0, -1.0 / 1.25f32.sqrt()];
    for (i, v) in n.iter().enumerate() {
        if i == 5 * s + 5 {
            assert_eq!(*v, [0.0; 3]);
            continue;
        }
        for c in 0..3 {
            assert!((v[c] - want[c]).abs() < 1e-4, "pixel {i}: {v:?}");
        }
    }
}

#[test]
fn an_occluder_reads_as_in_front_and_the_background_as_far() {
    use posekit_data::bop::Instance;
    use posekit_data::image_io::{DepthImage, Mask};
    use posekit_geometry::Pose;
    // 32×32 frame, depth in mm: background plane at 2 m, the object a
    // square at 1 m (columns 4..28, rows 4..28), an occluder at 0.9 m
    // over its right part (columns 20..32). The visible mask is the
    // object's unoccluded part.
    let n = 32;
    let mut depth = vec![2000u16; n * n];
    let mut visible = vec![false; n * n];
    for y in 4..28 {
        for x in 4..28 {
            depth[y * n + x] = 1000;
            visible[y * n + x] = true;
        }
    }
    for y in 0..n {
        for x in 20..n {
            depth[y * n + x] = 900;
            visible[y * n + x] = false;
        }
    }
    let frame = Frame {
        scene_id: 0,
        im_id: 0,
        rgb: image::RgbImage::new(n as u32, n as u32),
        depth: DepthImage {
            width: n,
            height: n,
            data: depth,
        },
        depth_scale: posekit_geometry::DepthScale::new(1e-3).unwrap(),
        intrinsics: Intrinsics::new(50.0, 50.0, 16.0, 16.0).unwrap(),
        instances: vec![Instance {
            obj_id: 1,
            pose: Pose::identity(),
            mask: None,
            mask_visib: Some(Mask {
                width: n,
                height: n,
                data: visible,
            }),
            info: None,
        }],
    };
    // The visible box is 16 × 24 px; with context 1 the crop is its
    // 24 × 24 square, resampled 1:1 (crop_size 24): columns 0..24 of
    // the crop are frame columns 0..24, rows 4..28.
    let config = CropConfig {
        crop_size: 24,
        context: 1.0,
        min_visible_pixels: 10,
        look_alikes: Some(Vec::new()),
        ..CropConfig::default()
    };
    assert!(config.show_occluders);
    let at = |sample: &ClassifierSample, x: usize, y: usize| sample.depth[y * 24 + x];
    let shown = crop_instance(&frame, 0, 0, &config).unwrap().unwrap();
    // Object pixels sit at the median, 0; the background left of it
    // (crop column 1 = frame column 1, 2 m) is far; the occluder
    // (column 22 = frame column 22, 0.9 m) is 0.1 m = 2 units in front.
    assert!(at(&shown, 10, 10).abs() < 1e-6);
    assert_eq!(at(&shown, 1, 10), DEPTH_FAR);
    assert!(
        (at(&shown, 22, 10) + 2.0).abs() < 1e-4,
        "{}",
        at(&shown, 22, 10)
    );
    let hidden = crop_instance(
        &frame,
        0,
        0,
        &CropConfig {
            show_occluders: false,
            ..config
        },
    )
    .unwrap()
    .unwrap();
    assert_eq!(at(&hidden, 22, 10), DEPTH_FAR);
    assert_eq!(at(&hidden, 1, 10), DEPTH_FAR);
    // Runs saved before the field existed keep their crops.
    let old: CropConfig = serde_json::from_str(r#"{"crop_size": 64}"#).unwrap();
    assert!(!old.show_occluders);
}

#[test]
fn architecture_fields_are_checked() {
    let crop = CropConfig::default();
    assert!(ClassifierArch::default().validate(&crop).is_ok());
    let arch: ClassifierArch = serde_json::from_str(r#"{"widths": [8, 8, 8, 8]}"#).unwrap();
    assert_eq!(arch.convs_per_stage, 1, "runs saved before the field");
    for bad in [
        ClassifierArch {
            convs_per_stage: 0,
            ..ClassifierArch::default()
        },
        ClassifierArch {
            widths: [8, 0, 8, 8],
            ..ClassifierArch::default()
        },
    ] {
        let e = bad.validate(&crop).unwrap_err().to_string();
        assert!(e.contains("model") && e.contains("at least 1"), "{e}");
    }
}

#[test]
fn epoch_draws_repeat_the_look_alike_objects_crops() {
    let sample = |obj_id| ClassifierSample {
        color: Vec::new(),
        depth: Vec::new(),
        label: 0,
        source: (0, 0, 0),
        obj_id,
    };
    let data = ClassifierDataset {
        samples: [1, 6, 2, 7, 6].map(sample).to_vec(),
        crop_size: 16,
        relabelled: 0,
    };
    assert_eq!(
        epoch_draws(&data, &[6, 7], 3),
        [0, 1, 1, 1, 2, 3, 3, 3, 4, 4, 4]
    );
    assert_eq!(epoch_draws(&data, &[6, 7], 1), [0, 1, 2, 3, 4]);
    assert_eq!(epoch_draws(&data, &[], 3), [0, 1, 2, 3, 4]);
    let task = RgbdClassifierTask {
        train: data.clone(),
        valid: ClassifierDataset::default(),
        num_classes: 7,
        augment: None,
        epoch_draws: epoch_draws(&data, &[7], 2),
    };
    assert_eq!(task.train_len(), 6);
    assert_eq!(
        (0..6).map(|i| task.draw(i)).collect::<Vec<_>>(),
        [0, 1, 2, 3, 3, 4]
    );
}

#[test]
fn normal_channels_follow_the_mirror_and_the_shift() {
    // One 16×16 sample whose normal x channel is +1 on the left half:
    // mirrored, the right half holds −1 (the x axis turned over).
    let s = 16;
    let mut depth = vec![0.0f32; 4 * s * s];
    for i in 0..s * s {
        if i % s < 8 {
            depth[s * s + i] = 1.0;
        }
    }
    let sample = ClassifierSample {
        color: vec![0.0; 3 * s * s],
        depth,
        label: 0,
        source: (0, 0, 0),
        obj_id: 1,
    };
    let data = ClassifierDataset {
        samples: vec![sample],
        crop_size: s,
        relabelled: 0,
    };
    let augment = ClassifierAugment {
        flip: true,
        max_shift: 0,
        brightness: 0.0,
    };
    let d = posekit_nn::testing::test_device();
    // Draw until a mirrored batch comes (probability ½ each).
    for seed in 0..64 {
        let mut rng = <StdRng as rand::SeedableRng>::seed_from_u64(seed);
        let batch = make_batch(&data, &[0], Some((&augment, &mut rng)), &d);
        assert_eq!(batch.depth.dims(), [1, 4, s, s]);
        let v: Vec<f32> = batch.depth.into_data().try_into_vec().unwrap();
        let nx = &v[s * s..2 * s * s];
        if nx[0] == 1.0 {
            continue; // not mirrored
        }
        assert!(
            nx.iter()
                .enumerate()
                .all(|(i, &x)| if i % s < 8 { x == 0.0 } else { x == -1.0 })
        );
        return;
    }
    panic!("no mirrored batch in 64 draws");
}
