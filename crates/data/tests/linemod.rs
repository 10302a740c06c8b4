//! LINEMOD (DenseFusion layout) on a fixture written by the test itself from
//! a generated frame: reading, the converter to BOP, and bad input.

use std::fmt::Write as _;
use std::path::Path;

use posekit_data::bop::BopDataset;
use posekit_data::doctor::{DoctorConfig, doctor};
use posekit_data::image_io::{DepthImage, write_depth, write_mask, write_rgb};
use posekit_data::linemod::{LinemodSequence, convert_to_bop, read_models_info};
use posekit_data::ply::{PlyEncoding, write_ply};
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::LengthUnit;

/// Writes `Linemod_preprocessed` with object 1 (the built-in box) and two
/// frames; returns the rendered frames.
fn write_fixture(root: &Path) -> Vec<posekit_data::bop::Frame> {
    let config = SynthConfig {
        objects: vec![BuiltinObject::Box],
        min_objects_per_frame: 1,
        max_objects_per_frame: 1,
        seed: 5,
        ..SynthConfig::default()
    };
    let g = SyntheticGenerator::new(config).unwrap();
    let dir = root.join("data/01");
    let (mut gt, mut info) = (String::new(), String::new());
    let mut frames = Vec::new();
    for i in 0..2u32 {
        let f = g.render_frame(0, i);
        let inst = &f.instances[0];
        let r = inst.pose.rotation.matrix();
        let t = inst.pose.translation_in(LengthUnit::Millimetre);
        let rows: Vec<String> = (0..3)
            .flat_map(|a| (0..3).map(move |b| (a, b)))
            .map(|(a, b)| format!("{:e}", r[(a, b)]))
            .collect();
        let b = inst.info.as_ref().unwrap().bbox_visib;
        let _ = write!(
            gt,
            "{i}:\n- cam_R_m2c: [{}]\n  cam_t_m2c: [{:e}, {:e}, {:e}]\n  obj_bb: [{}, {}, {}, {}]\n  obj_id: 1\n",
            rows.join(", "),
            t.x,
            t.y,
            t.z,
            b[0],
            b[1],
            b[2],
            b[3]
        );
        let k = f.intrinsics;
        let _ = write!(
            info,
            "{i}:\n  cam_K: [{}, 0.0, {}, 0.0, {}, {}, 0.0, 0.0, 1.0]\n  depth_scale: 1.0\n",
            k.fx, k.cx, k.fy, k.cy
        );
        write_rgb(&f.rgb, &dir.join(format!("rgb/{i:04}.png"))).unwrap();
        // LINEMOD depth is in mm; the generator's is in 0.1 mm.
        let mm = DepthImage {
            data: f
                .depth
                .data
                .iter()
                .map(|&d| ((d as f64) / 10.0).round() as u16)
                .collect(),
            ..f.depth.clone()
        };
        write_depth(&mm, &dir.join(format!("depth/{i:04}.png"))).unwrap();
        write_mask(
            inst.mask_visib.as_ref().unwrap(),
            &dir.join(format!("mask/{i:04}.png")),
        )
        .unwrap();
        frames.push(f);
    }
    std::fs::write(dir.join("gt.yml"), gt).unwrap();
    std::fs::write(dir.join("info.yml"), info).unwrap();
    std::fs::write(dir.join("test.txt"), "0\n1\n").unwrap();
    let mm_mesh = {
        let m = &g.objects()[0].mesh;
        posekit_data::ply::Mesh {
            positions: m.positions.iter().map(|p| p * 1000.0).collect(),
            ..m.clone()
        }
    };
    write_ply(
        &mm_mesh,
        &root.join("models/obj_01.ply"),
        PlyEncoding::Ascii,
    )
    .unwrap();
    let d = g.models_info().unwrap()[&1].clone();
    std::fs::write(
        root.join("models/models_info.yml"),
        format!("1: {{diameter: {}, min_x: {}, min_y: {}, min_z: {}, size_x: {}, size_y: {}, size_z: {}}}\n", d.diameter, d.min_x, d.min_y, d.min_z, d.size_x, d.size_y, d.size_z),
    )
    .unwrap();
    frames
}

#[test]
fn linemod_frames_read_back_with_their_poses_and_masks() {
    let root = tempfile::tempdir().unwrap();
    let rendered = write_fixture(root.path());
    let seq = LinemodSequence::open(root.path(), 1).unwrap();
    assert_eq!(seq.frames("test").unwrap(), vec![0, 1]);
    for (i, r) in rendered.iter().enumerate() {
        let f = seq.load_frame(i as u32).unwrap();
        assert_eq!(f.rgb, r.rgb);
        assert_eq!(f.intrinsics, r.intrinsics);
        assert!((f.depth_scale.metres_per_unit - 1e-3).abs() < 1e-18);
        let (a, b) = (&f.instances[0], &r.instances[0]);
        assert_eq!(a.mask_visib, b.mask_visib);
        assert!(
            a.pose.rotation_error_deg(&b.pose) < 1e-9
                && a.pose.translation_error_m(&b.pose) < 1e-12
        );
        let bb = seq.object_box(i as u32).unwrap();
        assert_eq!(bb.map(|v| v as i64), b.info.as_ref().unwrap().bbox_visib);
    }
    let info = read_models_info(root.path()).unwrap();
    assert!(!info[&1].is_symmetric());
}

#[test]
fn linemod_to_bop_passes_the_doctor() {
    let root = tempfile::tempdir().unwrap();
    write_fixture(root.path());
    let out = tempfile::tempdir().unwrap();
    convert_to_bop(root.path(), &[1], "test", out.path(), "test").unwrap();
    let ds = BopDataset::open(out.path()).unwrap();
    assert_eq!(ds.scene_ids("test").unwrap(), vec![1]);
    let seq = LinemodSequence::open(root.path(), 1).unwrap();
    let bop = ds.scene("test", 1).unwrap().load_frame(1).unwrap();
    let native = seq.load_frame(1).unwrap();
    assert!(
        bop.rgb == native.rgb && bop.depth == native.depth && bop.intrinsics == native.intrinsics
    );
    assert_eq!(bop.instances.len(), 1);
    let (a, b) = (&bop.instances[0], &native.instances[0]);
    assert!(a.mask_visib == b.mask_visib && a.obj_id == b.obj_id);
    assert!(
        a.pose.rotation_error_deg(&b.pose) < 1e-9 && a.pose.translation_error_m(&b.pose) < 1e-12
    );
    let report = doctor(out.path(), &DoctorConfig::default()).unwrap();
    // Depth rounded to whole millimetres: still well under the 5 mm limit.
    assert!(report.passed(), "{}", report.to_markdown());
    assert!(report.pose_consistency_by_object_m[&1] < 0.001);
}

#[test]
fn bad_linemod_files_are_typed_errors() {
    let root = tempfile::tempdir().unwrap();
    write_fixture(root.path());
    let gt = root.path().join("data/01/gt.yml");
    std::fs::write(
        &gt,
        "0:\n- cam_R_m2c: [1, 0]\n  cam_t_m2c: [0, 0, 500]\n  obj_id: 1\n",
    )
    .unwrap();
    let e = LinemodSequence::open(root.path(), 1)
        .unwrap()
        .load_frame(0)
        .unwrap_err();
    assert!(
        e.to_string().contains("gt.yml") && e.to_string().contains("cam_R_m2c"),
        "{e}"
    );
    std::fs::write(&gt, "0: [unclosed").unwrap();
    let e = LinemodSequence::open(root.path(), 1).unwrap_err();
    assert!(
        e.to_string().contains("gt.yml") && e.to_string().contains("YAML"),
        "{e}"
    );
    std::fs::write(
        &gt,
        "0:\n- cam_R_m2c: [.nan, 0, 0, 0, 1, 0, 0, 0, 1]\n  cam_t_m2c: [0, 0, 500]\n  obj_id: 1\n",
    )
    .unwrap();
    let e = LinemodSequence::open(root.path(), 1)
        .unwrap()
        .load_frame(0)
        .unwrap_err();
    assert!(e.to_string().contains("gt.yml"), "{e}");
    assert!(
        LinemodSequence::open(root.path(), 2).is_err(),
        "missing folder"
    );
}
