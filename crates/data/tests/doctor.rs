//! The dataset doctor on generated data (passes, sub-millimetre pose
//! consistency) and on fixtures that each fail one check.

use std::path::Path;

use posekit_data::doctor::{Check, DoctorConfig, Status, doctor};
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
    assert_eq!((f[0].im_id, f[0].instance), (0, Some(0)));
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
    assert_eq!((f[0].im_id, f[0].instance), (2, Some(1)));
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
    assert!(zero.iter().all(|f| f.im_id == 0) && !zero.is_empty());
    assert_eq!(
        report.findings_of(Check::DepthScale, Status::Fail).count(),
        1
    );
}

#[test]
fn wrong_pose_convention_fails() {
    let dir = tempfile::tempdir().unwrap();
    generate(dir.path());
    // Rotations written column-major instead of row-major (transposed).
    edit_json(&scene_dir(dir.path()).join("scene_gt.json"), |v| {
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
    let report = doctor(dir.path(), &DoctorConfig::default()).unwrap();
    // Symmetric objects may survive a transposed rotation; most do not.
    let failed = report
        .findings_of(Check::PoseConsistency, Status::Fail)
        .count();
    assert!(failed >= 5, "{failed} of 9\n{}", report.to_markdown());
}
