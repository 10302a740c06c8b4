//! The generator's placements: `linemod`'s one target per frame in its view
//! range, with distinct distractors, checked on the rendered frames, and
//! the doctor's verdict on a written `linemod` dataset.

use nalgebra::Vector3;
use posekit_data::doctor::{DoctorConfig, doctor};
use posekit_data::synth::placement::view_rotation;
use posekit_data::synth::{LinemodPlacement, Placement, SynthConfig, SyntheticGenerator};

fn linemod(target: &str, seed: u64) -> SynthConfig {
    SynthConfig {
        seed,
        detail: 12,
        ..SynthConfig::linemod(target)
    }
}

#[test]
fn every_linemod_frame_shows_its_target_once_in_the_view_range() {
    for (target, seed) in [("l_bracket", 1), ("mug", 2), ("torus", 3)] {
        let config = linemod(target, seed);
        let Placement::Linemod(p) = config.placement.clone() else {
            unreachable!("the linemod preset")
        };
        let generator = SyntheticGenerator::new(config.clone()).unwrap();
        let id = generator
            .objects()
            .iter()
            .position(|o| o.name == target)
            .unwrap() as u32
            + 1;
        let diameter_m = posekit_geometry::points::diameter(
            &generator.objects()[id as usize - 1].mesh.positions,
        )
        .unwrap();
        let mut distractors = Vec::new();
        for frame in 0..40 {
            let f = generator.render_frame(0, frame);
            // The target first and once; no object twice.
            assert_eq!(f.instances[0].obj_id, id, "{target} frame {frame}");
            let mut ids: Vec<u32> = f.instances.iter().map(|i| i.obj_id).collect();
            ids.sort_unstable();
            ids.dedup();
            assert_eq!(
                ids.len(),
                f.instances.len(),
                "{target} frame {frame}: {ids:?}"
            );
            let n = f.instances.len() - 1;
            assert!((p.distractors.0..=p.distractors.1).contains(&n));
            distractors.push(n);
            // The camera in the target's frame: its elevation is in the band.
            let pose = &f.instances[0].pose;
            let t = pose.translation;
            let camera = -(pose.rotation.inverse() * t);
            let elevation = (camera.z / camera.norm()).asin().to_degrees();
            assert!(
                p.elevation_deg.0 - 1e-9 <= elevation && elevation <= p.elevation_deg.1 + 1e-9,
                "{target} frame {frame}: elevation {elevation}"
            );
            // The target's +z is upright in the image within the in-plane
            // limit: the angle between its image direction (the rotated z
            // without its part along the line of sight) and camera −y.
            let sight = t.normalize();
            let up_object = pose.rotation * Vector3::z();
            let a = (up_object - sight * up_object.dot(&sight)).normalize();
            let b = (-Vector3::y() + sight * sight.y).normalize();
            let turn = a.dot(&b).clamp(-1.0, 1.0).acos().to_degrees();
            assert!(
                turn <= p.in_plane_deg + 1e-6,
                "{target} frame {frame}: {turn}°"
            );
            // It spans the chosen share of the image width.
            let span = config.intrinsics.fx * diameter_m / t.z / config.width as f64;
            assert!(
                p.target_span.0 - 1e-9 <= span && span <= p.target_span.1 + 1e-9,
                "{target} frame {frame}: span {span}"
            );
            // Distractors lie at its depth or behind it.
            for inst in &f.instances[1..] {
                assert!(inst.pose.translation.z >= t.z - 1e-9);
            }
            // The target shows (the distractors are behind it).
            let visible = f.instances[0].mask_visib.as_ref().unwrap().count();
            assert!(visible > 200, "{target} frame {frame}: {visible} px");
        }
        // Every distractor count of the range occurs.
        for n in p.distractors.0..=p.distractors.1 {
            assert!(distractors.contains(&n), "{target}: {distractors:?}");
        }
    }
}

#[test]
fn view_rotation_puts_the_object_up_and_faces_the_camera_from_its_elevation() {
    // Straight ahead at 30° elevation and no in-plane turn: the object's z
    // points up in the image (camera −y, tilted towards the camera), and
    // the camera sits at 30° above the object's x–y plane.
    let t = Vector3::new(0.0, 0.0, 0.6);
    for azimuth in [0.0, 1.0, 2.5, 4.0] {
        let r = view_rotation(30f64.to_radians(), azimuth, 0.0, &t);
        assert!((r.matrix().determinant() - 1.0).abs() < 1e-12);
        let up = r * Vector3::z();
        assert!(up.x.abs() < 1e-12 && up.y < 0.0, "{up:?}");
        let camera = -(r.inverse() * t);
        let elevation = (camera.z / camera.norm()).asin().to_degrees();
        assert!((elevation - 30.0).abs() < 1e-9, "{elevation}");
        let seen_from = camera.y.atan2(camera.x);
        let d = (seen_from - azimuth).rem_euclid(std::f64::consts::TAU);
        assert!(
            d < 1e-9 || (std::f64::consts::TAU - d) < 1e-9,
            "{seen_from}"
        );
    }
    // A quarter turn in-plane: the object's z points along camera ±x.
    let r = view_rotation(30f64.to_radians(), 0.0, std::f64::consts::FRAC_PI_2, &t);
    let up = r * Vector3::z();
    assert!(up.y.abs() < 1e-12 && up.x.abs() > 0.5, "{up:?}");
}

#[test]
fn a_written_linemod_dataset_passes_the_doctor() {
    let dir = tempfile::tempdir().unwrap();
    let config = SynthConfig {
        scenes: 2,
        frames_per_scene: 5,
        ..linemod("l_bracket", 4)
    };
    SyntheticGenerator::new(config)
        .unwrap()
        .write_bop(dir.path(), "train")
        .unwrap();
    let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
    assert!(report.passed(), "{}", report.to_markdown());
    assert_eq!(report.frames, 10);
    for (obj, median) in &report.pose_consistency_by_object_m {
        assert!(*median < 1e-3, "object {obj}: {median} m");
    }
    // The target (object 5) is in every frame, 10–30 % of 640 px across
    // (its box's larger side is at most its diameter's projection), and
    // hardly hidden.
    let target = report.instances_by_object[&5];
    assert_eq!(target.instances, 10);
    let [lo, median, hi] = target.size_px;
    assert!(
        30.0 < lo && lo <= median && median <= hi && hi < 0.3 * 640.0,
        "{target:?}"
    );
    assert!(target.visible_fraction[1] > 0.9, "{target:?}");
    assert!(report.to_markdown().contains("under 90 % visible"));
}

#[test]
fn bad_linemod_settings_are_errors_naming_the_field() {
    let err = SyntheticGenerator::new(linemod("teapot", 0))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("placement.target") && err.contains("teapot"),
        "{err}"
    );
    for (placement, field) in [
        (
            LinemodPlacement {
                elevation_deg: (20.0, 90.0),
                ..LinemodPlacement::default()
            },
            "placement.elevation_deg",
        ),
        (
            LinemodPlacement {
                distractors: (3, 1),
                ..LinemodPlacement::default()
            },
            "placement.distractors",
        ),
        (
            LinemodPlacement {
                target_span: (0.0, 0.3),
                ..LinemodPlacement::default()
            },
            "placement.target_span",
        ),
        (
            LinemodPlacement {
                in_plane_deg: 200.0,
                ..LinemodPlacement::default()
            },
            "placement.in_plane_deg",
        ),
    ] {
        let config = SynthConfig {
            placement: Placement::Linemod(placement),
            ..SynthConfig::default()
        };
        let err = SyntheticGenerator::new(config).unwrap_err().to_string();
        assert!(err.contains(field), "{err}");
    }
}

#[test]
fn occlusion_frames_crowd_distinct_objects_that_hide_one_another() {
    let config = SynthConfig {
        detail: 12,
        seed: 5,
        ..SynthConfig::occlusion()
    };
    let Placement::Occlusion(p) = config.placement.clone() else {
        unreachable!("the occlusion preset")
    };
    let generator = SyntheticGenerator::new(config).unwrap();
    let (mut occluded, mut all) = (0, 0);
    for frame in 0..30 {
        let f = generator.render_frame(0, frame);
        let mut ids: Vec<u32> = f.instances.iter().map(|i| i.obj_id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), f.instances.len(), "frame {frame}: {ids:?}");
        assert!((p.objects.0..=p.objects.1).contains(&f.instances.len()));
        for inst in &f.instances {
            let full = inst.mask.as_ref().unwrap().count();
            let visible = inst.mask_visib.as_ref().unwrap().count();
            all += 1;
            if (visible as f64) < 0.9 * full as f64 {
                occluded += 1;
            }
        }
    }
    // Crowded: a good share of the instances lose a tenth of themselves to
    // another object.
    assert!(occluded * 4 > all, "{occluded} of {all} instances occluded");
}

#[test]
fn ycbv_objects_stand_upright_on_the_table_the_background_shows() {
    let config = SynthConfig {
        detail: 12,
        seed: 6,
        ..SynthConfig::ycbv()
    };
    let k = config.intrinsics;
    let generator = SyntheticGenerator::new(config).unwrap();
    for frame in 0..20 {
        let f = generator.render_frame(0, frame);
        let mut ids: Vec<u32> = f.instances.iter().map(|i| i.obj_id).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), f.instances.len(), "frame {frame}");
        assert!(f.instances.len() >= 3, "frame {frame}");
        // Every object's +z is the table's normal, pointing up in the image.
        let up = f.instances[0].pose.rotation * Vector3::z();
        assert!(up.y < 0.0 && up.z < 0.0, "{up:?}");
        // The bottoms of their boxes lie on one plane.
        let mut offsets = Vec::new();
        for inst in &f.instances {
            assert!((inst.pose.rotation * Vector3::z() - up).norm() < 1e-9);
            let s = &generator.objects()[inst.obj_id as usize - 1].mesh.positions;
            let lowest = s.iter().map(|p| p.z).fold(f64::INFINITY, f64::min);
            let bottom =
                inst.pose.rotation * Vector3::new(0.0, 0.0, lowest) + inst.pose.translation;
            offsets.push(up.dot(&bottom));
        }
        let c = offsets[0];
        assert!(offsets.iter().all(|o| (o - c).abs() < 1e-9), "{offsets:?}");
        // The background is that plane: its pixels back-project onto it.
        let shown: Vec<bool> = (0..f.width() * f.height())
            .map(|i| {
                f.instances
                    .iter()
                    .any(|inst| inst.mask.as_ref().unwrap().data[i])
            })
            .collect();
        let m = f.depth_scale.metres_per_unit;
        let mut checked = 0;
        for i in (0..shown.len()).step_by(997).filter(|&i| !shown[i]) {
            let z = f.depth.data[i] as f64 * m;
            let (x, y) = ((i % f.width()) as f64, (i / f.width()) as f64);
            let p = k.back_project(&nalgebra::Point2::new(x, y), z);
            assert!((up.dot(&p.coords) - c).abs() < 2e-3, "pixel {i}");
            checked += 1;
        }
        assert!(checked > 50);
    }
}

#[test]
fn written_occlusion_and_ycbv_datasets_pass_the_doctor() {
    for config in [SynthConfig::occlusion(), SynthConfig::ycbv()] {
        let dir = tempfile::tempdir().unwrap();
        let config = SynthConfig {
            scenes: 1,
            frames_per_scene: 5,
            seed: 7,
            ..config
        };
        SyntheticGenerator::new(config)
            .unwrap()
            .write_bop(dir.path(), "train")
            .unwrap();
        let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
        assert!(report.passed(), "{}", report.to_markdown());
        for (obj, median) in &report.pose_consistency_by_object_m {
            assert!(*median < 1e-3, "object {obj}: {median} m");
        }
        // Several objects a frame, each at most once.
        let instances: usize = report
            .instances_by_object
            .values()
            .map(|s| s.instances)
            .sum();
        assert_eq!(instances, report.instances);
        assert!(instances >= 15, "{instances} instances in 5 frames");
        assert!(
            report
                .instances_by_object
                .values()
                .all(|s| s.instances <= 5)
        );
    }
}
