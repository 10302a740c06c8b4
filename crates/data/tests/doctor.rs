//! The dataset doctor on generated data (passes, sub-millimetre pose
//! consistency) and on fixtures that each fail one check.

use std::path::Path;

use posekit_data::doctor::{Check, DoctorConfig, Status, Verdict, doctor};
use posekit_data::image_io::{DepthImage, Mask, write_depth, write_mask};
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use serde_json::Value;

fn generate(dir: &Path) {
    let config = SynthConfig {
        width: 320,
        height: 240,
        intrinsics: posekit_geometry::Intrinsics::new(286.0, 286.0, 160.0, 120.0).unwrap(),
        scenes: 1,
        frames_per_scene: 3,
        min_objects_per_frame: 3,
        max_objects_per_frame: 3,
        seed: 21,
        ..SynthConfig::default()
    };
    SyntheticGenerator::new(config)
        .unwrap()
        .write_bop(dir, "train")
        .unwrap();
}

fn scene_dir(dir: &Path) -> std::path::PathBuf {
    dir.join("train/000000")
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, serde_json::to_string(&v).unwrap()).unwrap();
}

fn fails(dir: &Path, check: Check) -> usize {
    doctor(dir, &DoctorConfig::default())
        .unwrap()
        .findings_of(check, Status::Fail)
        .count()
}

#[test]
fn generated_data_passes_with_sub_millimetre_pose_consistency() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
    assert!(report.passed(), "{}", report.to_markdown());
    assert_eq!((report.frames, report.instances), (3, 9));
    let checked: Vec<f64> = report
        .findings_of(Check::PoseConsistency, Status::Pass)
        .filter_map(|f| f.value)
        .collect();
    assert!(checked.len() >= 7, "{}", checked.len());
    for m in checked {
        assert!(m < 0.001, "{m} m");
    }
    let json: Value = serde_json::from_str(&report.to_json()).unwrap();
    assert_eq!(json["summary"]["pose_consistency"]["fail"], 0);
}

#[test]
fn wrong_depth_scale_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    // 0.1 mm per unit declared as 10 mm: depths become 100× too large.
    edit_json(&scene_dir(dir.path()).join("scene_camera.json"), |v| {
        for (_, cam) in v.as_object_mut().unwrap() {
            cam["depth_scale"] = Value::from(10.0);
        }
    });
    assert_eq!(fails(dir.path(), Check::DepthScale), 3);
    assert!(fails(dir.path(), Check::PoseConsistency) > 0);
}

#[test]
fn principal_point_outside_the_image_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    edit_json(&scene_dir(dir.path()).join("scene_camera.json"), |v| {
        v["1"]["cam_K"][2] = Value::from(5000.0);
    });
    assert_eq!(fails(dir.path(), Check::Intrinsics), 1);
}

#[test]
fn translation_in_the_wrong_unit_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    // Metres written where BOP expects millimetres.
    edit_json(&scene_dir(dir.path()).join("scene_gt.json"), |v| {
        for t in v["0"][0]["cam_t_m2c"].as_array_mut().unwrap() {
            *t = Value::from(t.as_f64().unwrap() / 1000.0);
        }
    });
    let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
    let f: Vec<_> = report
        .findings_of(Check::TranslationUnits, Status::Fail)
        .collect();
    assert_eq!(f.len(), 1);
    assert!(
        f[0].message.contains("metres read as millimetres"),
        "{}",
        f[0].message
    );
    assert_eq!((f[0].im_id, f[0].instance), (Some(0), Some(0)));
}

#[test]
fn empty_mask_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    let path = scene_dir(dir.path()).join("mask_visib/000002_000001.png");
    let (w, h) = (320, 240);
    write_mask(&Mask::new(w, h), &path).unwrap();
    let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
    let f: Vec<_> = report.findings_of(Check::EmptyMask, Status::Fail).collect();
    assert_eq!(f.len(), 1, "{}", report.to_markdown());
    assert_eq!((f[0].im_id, f[0].instance), (Some(2), Some(1)));
}

#[test]
fn degenerate_box_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    edit_json(&scene_dir(dir.path()).join("scene_gt_info.json"), |v| {
        v["1"][2]["bbox_visib"][2] = Value::from(0);
    });
    assert_eq!(fails(dir.path(), Check::DegenerateBox), 1);
}

#[test]
fn missing_depth_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    let path = scene_dir(dir.path()).join("depth/000000.png");
    write_depth(
        &DepthImage {
            width: 320,
            height: 240,
            data: vec![0; 320 * 240],
        },
        &path,
    )
    .unwrap();
    let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
    let zero: Vec<_> = report.findings_of(Check::ZeroDepth, Status::Fail).collect();
    assert!(zero.iter().all(|f| f.im_id == Some(0)) && !zero.is_empty());
    assert_eq!(
        report.findings_of(Check::DepthScale, Status::Fail).count(),
        1
    );
}

/// Rotations written column-major instead of row-major (transposed).
fn transpose_rotations(dir: &Path) {
    edit_json(&scene_dir(dir).join("scene_gt.json"), |v| {
        for (_, insts) in v.as_object_mut().unwrap() {
            for inst in insts.as_array_mut().unwrap() {
                let r: Vec<f64> = inst["cam_R_m2c"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|x| x.as_f64().unwrap())
                    .collect();
                let t = [r[0], r[3], r[6], r[1], r[4], r[7], r[2], r[5], r[8]];
                inst["cam_R_m2c"] = Value::from(t.to_vec());
            }
        }
    });
}

#[test]
fn wrong_pose_convention_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    transpose_rotations(dir.path());
    let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
    // Symmetric objects may survive a transposed rotation; most do not.
    let failed = report
        .findings_of(Check::PoseConsistency, Status::Fail)
        .count();
    assert!(failed >= 5, "{failed} of 9\n{}", report.to_markdown());
}

/// The generated dataset: 3 frames (ids 0–2) of 3 instances each.
fn generated() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    dir
}

fn check(dir: &Path) -> posekit_data::doctor::DoctorReport {
    doctor(dir, &DoctorConfig::default()).unwrap()
}

#[test]
fn without_masks_the_mask_checks_do_not_run_and_the_verdict_is_not_passed() {
    let dir = generated();
    transpose_rotations(dir.path());
    for folder in ["mask", "mask_visib"] {
        std::fs::remove_dir_all(scene_dir(dir.path()).join(folder)).unwrap();
    }
    let report = check(dir.path());
    assert_eq!(
        report.verdict,
        Verdict::Incomplete,
        "{}",
        report.to_markdown()
    );
    for c in [Check::EmptyMask, Check::ZeroDepth, Check::PoseConsistency] {
        let counts = report.counts(c);
        assert_eq!((counts.checked(), counts.unchecked), (0, 9), "{c:?}");
        assert_eq!(
            counts.unchecked_why.keys().collect::<Vec<_>>(),
            ["no mask_visib/ or mask/ file for the instance"]
        );
    }
    // The checks that need no mask still ran.
    assert_eq!(report.counts(Check::TranslationUnits).pass, 9);
    let md = report.to_markdown();
    assert!(!md.contains("PASSED") && md.contains("INCOMPLETE"), "{md}");
    assert!(
        md.contains("## Not checked") && md.contains("pose_consistency, 9 not checked"),
        "{md}"
    );
    assert!(md.contains("no mask/ or mask_visib/ folder"), "{md}");
    let json: Value = serde_json::from_str(&report.to_json()).unwrap();
    assert_eq!(json["verdict"], "incomplete");
    assert_eq!(json["summary"]["pose_consistency"]["unchecked"], 9);
    assert_eq!(
        json["summary"]["pose_consistency"]["unchecked_why"]["no mask_visib/ or mask/ file for the instance"],
        9
    );
}

#[test]
fn a_frame_missing_from_scene_camera_fails_and_its_instances_are_counted() {
    let dir = generated();
    edit_json(&scene_dir(dir.path()).join("scene_camera.json"), |v| {
        v.as_object_mut().unwrap().remove("1");
    });
    let report = check(dir.path());
    assert_eq!(report.verdict, Verdict::Failed);
    assert_eq!((report.frames, report.instances), (3, 9));
    let f: Vec<_> = report.findings_of(Check::Coverage, Status::Fail).collect();
    assert_eq!(f.len(), 1, "{}", report.to_markdown());
    assert_eq!(f[0].im_id, Some(1));
    assert!(
        f[0].message.contains("scene_camera.json does not"),
        "{}",
        f[0].message
    );
    assert_eq!(report.counts(Check::PoseConsistency).unchecked, 3);
    assert_eq!(
        report
            .counts(Check::PoseConsistency)
            .unchecked_why
            .keys()
            .next()
            .unwrap(),
        "no scene_camera.json entry"
    );
}

#[test]
fn a_deleted_mask_fails_coverage_and_its_instance_is_not_checked() {
    let dir = generated();
    std::fs::remove_file(scene_dir(dir.path()).join("mask_visib/000001_000002.png")).unwrap();
    let report = check(dir.path());
    assert_eq!(report.verdict, Verdict::Failed);
    let f: Vec<_> = report.findings_of(Check::Coverage, Status::Fail).collect();
    assert_eq!(f.len(), 1);
    assert_eq!(f[0].message, "missing: mask_visib/000001_000002.png");
    // The full mask is still there, so the instance's mask checks use it.
    assert_eq!(report.counts(Check::PoseConsistency).unchecked, 0);
    std::fs::remove_file(scene_dir(dir.path()).join("mask/000001_000002.png")).unwrap();
    let report = check(dir.path());
    assert_eq!(report.counts(Check::PoseConsistency).unchecked, 1);
    let f: Vec<_> = report.findings_of(Check::Coverage, Status::Fail).collect();
    assert_eq!(
        f[0].message,
        "missing: mask/000001_000002.png, mask_visib/000001_000002.png"
    );
}

#[test]
fn scene_gt_info_must_cover_scene_gt() {
    let dir = generated();
    edit_json(&scene_dir(dir.path()).join("scene_gt_info.json"), |v| {
        v["2"].as_array_mut().unwrap().pop();
        v.as_object_mut().unwrap().remove("0");
    });
    let report = check(dir.path());
    let mut f: Vec<_> = report
        .findings_of(Check::Coverage, Status::Fail)
        .map(|f| (f.im_id, f.message.clone()))
        .collect();
    f.sort();
    assert_eq!(
        f,
        [
            (
                Some(0),
                "missing: the scene_gt_info.json entry of image 0".to_string()
            ),
            (
                Some(2),
                "missing: scene_gt_info.json records 2 instances of image 2, scene_gt.json 3"
                    .to_string()
            ),
        ]
    );
}

#[test]
fn every_unreadable_file_is_a_finding_and_the_other_frames_are_checked() {
    let dir = generated();
    let scene = scene_dir(dir.path());
    std::fs::write(scene.join("depth/000000.png"), b"not a png").unwrap();
    std::fs::write(scene.join("rgb/000002.png"), b"").unwrap();
    let report = check(dir.path());
    assert_eq!(report.verdict, Verdict::Failed);
    let f: Vec<_> = report.findings_of(Check::Files, Status::Fail).collect();
    assert_eq!(f.len(), 2, "{}", report.to_markdown());
    assert!(
        f[0].message.contains("depth/000000.png"),
        "{}",
        f[0].message
    );
    assert!(f[1].message.contains("rgb/000002.png"), "{}", f[1].message);
    // Frame 1 is checked in full; frames 0 and 2 are counted as not checked.
    assert_eq!(report.counts(Check::DepthScale).pass, 1);
    assert_eq!(report.counts(Check::DepthScale).unchecked, 2);
    assert_eq!((report.frames, report.instances), (3, 9));
    // With a limit of one error the doctor stops at the first.
    let config = DoctorConfig {
        max_errors: 1,
        ..DoctorConfig::default()
    };
    let report = doctor(dir.path(), &config).unwrap();
    assert_eq!(report.findings_of(Check::Files, Status::Fail).count(), 1);
    assert!(report.stopped_early.is_some() && report.verdict == Verdict::Failed);
    assert!(report.to_markdown().contains("Stopped early"));
}

#[test]
fn a_dataset_with_nothing_to_check_fails() {
    let dir = generated();
    // The scene folder not named as a number: no scene, no frame.
    std::fs::rename(scene_dir(dir.path()), dir.path().join("train/scene_a")).unwrap();
    let report = check(dir.path());
    assert_eq!(report.verdict, Verdict::Failed);
    assert_eq!(report.frames, 0);
    let f: Vec<_> = report.findings_of(Check::Frames, Status::Fail).collect();
    assert_eq!(f.len(), 1);
    assert!(
        f[0].message.starts_with("no frame to check"),
        "{}",
        f[0].message
    );
    let w: Vec<_> = report.findings_of(Check::Coverage, Status::Warn).collect();
    assert!(
        w[0].message.contains("no numbered scene folder"),
        "{}",
        w[0].message
    );
    // No split at all.
    std::fs::remove_dir_all(dir.path().join("train")).unwrap();
    let report = check(dir.path());
    assert_eq!(report.findings_of(Check::Frames, Status::Fail).count(), 1);
}

#[test]
fn a_diameter_in_another_unit_than_the_mesh_fails() {
    let dir = generated();
    edit_json(&dir.path().join("models/models_info.json"), |v| {
        let d = v["2"]["diameter"].as_f64().unwrap();
        v["2"]["diameter"] = Value::from(d * 1000.0);
    });
    let report = check(dir.path());
    let f: Vec<_> = report
        .findings_of(Check::ModelDiameter, Status::Fail)
        .collect();
    assert_eq!(f.len(), 1, "{}", report.to_markdown());
    assert_eq!(f[0].obj_id, Some(2));
    assert!(
        f[0].message
            .contains("one in metres, the other in millimetres?"),
        "{}",
        f[0].message
    );
    assert_eq!(report.counts(Check::ModelDiameter).pass, 6);
}
