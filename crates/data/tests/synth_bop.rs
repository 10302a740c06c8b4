//! The synthetic generator writes a BOP dataset that the BOP reader loads
//! back identically; generation is deterministic by seed.

use posekit_data::bop::BopDataset;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};

fn small_config(seed: u64) -> SynthConfig {
    SynthConfig {
        width: 320,
        height: 240,
        intrinsics: posekit_geometry::Intrinsics::new(286.0, 286.0, 160.0, 120.0).unwrap(),
        scenes: 2,
        frames_per_scene: 3,
        seed,
        ..SynthConfig::default()
    }
}

#[test]
fn bop_write_then_read_is_identical() {
    let dir = tempfile::tempdir().unwrap();
    let generator = SyntheticGenerator::new(small_config(7)).unwrap();
    let summary = generator.write_bop(dir.path(), "train").unwrap();
    assert_eq!((summary.scenes, summary.frames), (2, 6));
    let ds = BopDataset::open(dir.path()).unwrap();
    assert_eq!(ds.models_info(), &generator.models_info().unwrap());
    assert_eq!(ds.splits().unwrap(), vec!["train".to_string()]);
    assert_eq!(ds.scene_ids("train").unwrap(), vec![0, 1]);
    for scene_id in [0, 1] {
        let scene = ds.scene("train", scene_id).unwrap();
        assert_eq!(scene.image_ids(), vec![0, 1, 2]);
        for im in scene.image_ids() {
            let loaded = scene.load_frame(im).unwrap();
            let rendered = generator.render_frame(scene_id, im);
            assert_eq!(loaded.rgb, rendered.rgb);
            assert_eq!(loaded.depth, rendered.depth);
            assert_eq!(loaded.intrinsics, rendered.intrinsics);
            assert!(
                (loaded.depth_scale.metres_per_unit - rendered.depth_scale.metres_per_unit).abs()
                    < 1e-18
            );
            assert_eq!(loaded.instances.len(), rendered.instances.len());
            for (a, b) in loaded.instances.iter().zip(&rendered.instances) {
                assert_eq!(a.obj_id, b.obj_id);
                assert_eq!(a.mask, b.mask);
                assert_eq!(a.mask_visib, b.mask_visib);
                assert_eq!(a.info, b.info);
                // R and t survive exactly (serde_json float_roundtrip); the
                // m → mm → m conversion costs at most an ulp or two.
                assert!(a.pose.rotation_error_deg(&b.pose) < 1e-9);
                assert!(a.pose.translation_error_m(&b.pose) < 1e-12);
            }
        }
    }
    // Every built-in mesh is written in mm and reads back.
    let mesh = ds.load_model(1).unwrap();
    assert_eq!(mesh.faces.len(), generator.objects()[0].mesh.faces.len());
    let x_max = mesh.positions.iter().map(|p| p.x).fold(f64::MIN, f64::max);
    assert!(
        (x_max - 50.0).abs() < 1e-3,
        "box half-length 5 cm = 50 mm, got {x_max}"
    );
}

#[test]
fn the_catalog_names_objects_and_the_mug_cup_pair() {
    use posekit_data::bop::{CATALOG_FILE, LookAlike};
    use posekit_data::synth::meshes::BuiltinObject;
    let dir = tempfile::tempdir().unwrap();
    let generator = SyntheticGenerator::new(small_config(7)).unwrap();
    generator.write_bop(dir.path(), "train").unwrap();
    let ds = BopDataset::open(dir.path()).unwrap();
    let catalog = ds
        .catalog()
        .unwrap()
        .expect("the generator writes a catalog");
    assert_eq!(catalog.names.len(), 7);
    assert_eq!(catalog.names[&6], "mug");
    assert_eq!(catalog.names[&7], "cup");
    assert_eq!((catalog.id("cup"), catalog.id("duck")), (Some(7), None));
    assert_eq!(catalog.look_alikes, vec![LookAlike { object: 6, twin: 7 }]);

    // Without the cup there is no pair; with the order swapped the ids follow.
    let only_mug = SynthConfig {
        objects: vec![BuiltinObject::Box, BuiltinObject::Mug],
        ..small_config(7)
    };
    assert!(
        SyntheticGenerator::new(only_mug)
            .unwrap()
            .look_alikes()
            .is_empty()
    );
    let swapped = SynthConfig {
        objects: vec![BuiltinObject::Cup, BuiltinObject::Mug],
        ..small_config(7)
    };
    assert_eq!(
        SyntheticGenerator::new(swapped).unwrap().look_alikes(),
        &[LookAlike { object: 2, twin: 1 }]
    );

    // A catalog naming an object the dataset lacks is an error naming the file.
    let path = dir.path().join(CATALOG_FILE);
    std::fs::write(&path, r#"{"names": {"99": "ghost"}}"#).unwrap();
    let e = ds.catalog().unwrap_err().to_string();
    assert!(e.contains(CATALOG_FILE) && e.contains("99"), "{e}");
    std::fs::write(&path, "{not json").unwrap();
    assert!(ds.catalog().unwrap_err().to_string().contains(CATALOG_FILE));
    std::fs::remove_file(&path).unwrap();
    assert_eq!(ds.catalog().unwrap(), None);
}

#[test]
fn generation_is_deterministic_by_seed() {
    let a = SyntheticGenerator::new(small_config(3)).unwrap();
    let b = SyntheticGenerator::new(small_config(3)).unwrap();
    let c = SyntheticGenerator::new(small_config(4)).unwrap();
    assert_eq!(a.render_frame(1, 2), b.render_frame(1, 2));
    assert_ne!(a.render_frame(1, 2).rgb, c.render_frame(1, 2).rgb);
    // A frame does not depend on which frames were rendered before it.
    let _ = a.render_frame(0, 0);
    assert_eq!(a.render_frame(1, 2), b.render_frame(1, 2));
}

#[test]
fn scene_gt_info_matches_the_masks() {
    let g = SyntheticGenerator::new(small_config(11)).unwrap();
    let f = g.render_frame(0, 0);
    assert!(f.instances.len() >= 2);
    let mut visible_total = 0;
    for inst in &f.instances {
        let info = inst.info.as_ref().unwrap();
        let full = inst.mask.as_ref().unwrap();
        let visib = inst.mask_visib.as_ref().unwrap();
        assert_eq!(info.px_count_all as usize, full.count());
        assert_eq!(info.px_count_visib as usize, visib.count());
        // Without holes every silhouette pixel has depth.
        assert_eq!(info.px_count_valid, info.px_count_all);
        assert!(
            visib.data.iter().zip(&full.data).all(|(v, f)| !v || *f),
            "visible ⊆ full"
        );
        assert!((0.0..=1.0).contains(&info.visib_fract));
        visible_total += visib.count();
    }
    // Visible masks are disjoint.
    let union = (0..f.depth.data.len())
        .filter(|&i| {
            f.instances
                .iter()
                .any(|inst| inst.mask_visib.as_ref().unwrap().data[i])
        })
        .count();
    assert_eq!(union, visible_total);
}

#[test]
fn invalid_configs_are_errors() {
    for bad in [
        SynthConfig {
            width: 0,
            ..SynthConfig::default()
        },
        SynthConfig {
            min_objects_per_frame: 3,
            max_objects_per_frame: 2,
            ..SynthConfig::default()
        },
        SynthConfig {
            distance_m: (0.01, 0.5),
            ..SynthConfig::default()
        },
        SynthConfig {
            depth_hole_fraction: 1.5,
            ..SynthConfig::default()
        },
        SynthConfig {
            depth_noise_mm: f64::NAN,
            ..SynthConfig::default()
        },
        SynthConfig {
            depth_scale_mm: 0.01,
            ..SynthConfig::default()
        },
    ] {
        assert!(SyntheticGenerator::new(bad).is_err());
    }
}

#[test]
fn depth_noise_and_holes_are_applied_as_configured() {
    let clean = SyntheticGenerator::new(small_config(9))
        .unwrap()
        .render_frame(0, 0);
    let noisy = SyntheticGenerator::new(SynthConfig {
        depth_noise_mm: 2.0,
        depth_hole_fraction: 0.25,
        ..small_config(9)
    })
    .unwrap()
    .render_frame(0, 0);
    // Same scene and colours; only depth changes.
    assert_eq!(noisy.rgb, clean.rgb);
    let n = clean.depth.data.len() as f64;
    let holes = noisy.depth.data.iter().filter(|&&d| d == 0).count() as f64 / n;
    assert!((holes - 0.25).abs() < 0.01, "hole share {holes}");
    // Noise: σ = 2 mm = 20 raw units at 0.1 mm per unit.
    let diffs: Vec<f64> = clean
        .depth
        .data
        .iter()
        .zip(&noisy.depth.data)
        .filter(|(_, b)| **b > 0)
        .map(|(a, b)| *b as f64 - *a as f64)
        .collect();
    let mean = diffs.iter().sum::<f64>() / diffs.len() as f64;
    let std = (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / diffs.len() as f64).sqrt();
    assert!(
        mean.abs() < 0.5 && (std - 20.0).abs() < 0.5,
        "mean {mean}, std {std}"
    );
    // scene_gt_info counts the holes: valid < all.
    let info = noisy.instances[0].info.as_ref().unwrap();
    assert!(info.px_count_valid < info.px_count_all);
}

#[test]
fn frames_before_a_backdrop_share_it_and_keep_object_depths() {
    use nalgebra::{Rotation3, Vector3};
    use posekit_geometry::Pose;
    let generator = SyntheticGenerator::new(SynthConfig {
        width: 64,
        height: 48,
        intrinsics: posekit_geometry::Intrinsics::new(57.0, 57.0, 32.0, 24.0).unwrap(),
        depth_scale_mm: 1.0,
        ..small_config(5)
    })
    .unwrap();
    let k = generator.config().intrinsics;
    let at = |z: f64| Pose::new(Rotation3::identity(), Vector3::new(0.0, 0.0, z));
    let render = |frame, z: f64| {
        generator
            .render_placed_before(3, frame, &[(0, at(z))], z + 0.3)
            .unwrap()
    };
    let (near, far) = (render(0, 1.0), render(1, 4.0));
    let centre = (k.cy.round() as usize) * 64 + k.cx.round() as usize;
    // The box (10 × 7 × 5 cm) faces the camera 2.5 cm before its centre.
    for (f, z) in [(&near, 1.0), (&far, 4.0)] {
        let d = f.depth.data[centre] as f64 * 1e-3;
        assert!((d - (z - 0.025)).abs() < 2e-3, "{d} m at {z} m");
        // The backdrop lies 0.6–1.1 m behind the object (0.3 + 0.3–0.8).
        let corner = f.depth.data[0] as f64 * 1e-3;
        assert!(corner > z + 0.5 && corner < z + 1.3, "{corner} m");
    }
    // One scene, one backdrop: a corner pixel has the same colour at both
    // distances up to the plane's pattern; another scene's differs.
    let other = generator
        .render_placed_before(4, 0, &[(0, at(1.0))], 1.3)
        .unwrap();
    let corner = |f: &posekit_data::bop::Frame| f.rgb.get_pixel(0, 0).0;
    let (a, b) = (render(2, 1.0), render(3, 1.0));
    assert_eq!(corner(&a), corner(&b));
    assert_ne!(corner(&a), corner(&other));
    assert!(
        generator
            .render_placed_before(0, 0, &[(0, at(1.0))], f64::NAN)
            .is_err()
    );
}
