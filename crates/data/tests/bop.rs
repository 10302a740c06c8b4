//! BOP reading and writing beyond the generator round trip: results CSV,
//! user meshes in the generator, and bad input.

use std::path::Path;

use nalgebra::Vector3;
use posekit_data::DatasetError;
use posekit_data::bop::{
    BopDataset, BopResult, parse_results_csv, read_results_csv, write_results_csv,
};
use posekit_data::ply::{PlyEncoding, read_ply, write_ply};
use posekit_data::synth::meshes::{BuiltinObject, ProceduralObject};
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::{LengthUnit, Pose};
use rand::{SeedableRng, rngs::StdRng};

fn small() -> SynthConfig {
    SynthConfig {
        width: 160,
        height: 120,
        intrinsics: posekit_geometry::Intrinsics::new(143.0, 143.0, 80.0, 60.0).unwrap(),
        scenes: 1,
        frames_per_scene: 2,
        ..SynthConfig::default()
    }
}

#[test]
fn results_csv_round_trips_in_millimetres() {
    let mut rng = StdRng::seed_from_u64(1);
    let rows: Vec<BopResult> = (0..20)
        .map(|i| BopResult {
            scene_id: 48 + i % 3,
            im_id: i,
            obj_id: 1 + i % 21,
            score: 0.5 + i as f64 / 100.0,
            pose: Pose::new(
                random_rotation(&mut rng),
                Vector3::new(0.01 * i as f64, -0.02, 0.9),
            ),
            time_s: if i % 2 == 0 { 0.125 } else { -1.0 },
        })
        .collect();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("posekit_ycbv-test.csv");
    write_results_csv(&rows, &path).unwrap();
    let text = std::fs::read_to_string(&path).unwrap();
    assert!(text.starts_with("scene_id,im_id,obj_id,score,R,t,time\n"));
    // t is written in millimetres: 0.9 m → 900.
    assert!(
        text.lines().nth(1).unwrap().contains(" 9e2,"),
        "{}",
        text.lines().nth(1).unwrap()
    );
    let back = read_results_csv(&path).unwrap();
    assert_eq!(back.len(), rows.len());
    for (a, b) in back.iter().zip(&rows) {
        assert_eq!(
            (a.scene_id, a.im_id, a.obj_id, a.score, a.time_s),
            (b.scene_id, b.im_id, b.obj_id, b.score, b.time_s)
        );
        assert!(
            a.pose.rotation_error_deg(&b.pose) < 1e-9
                && a.pose.translation_error_m(&b.pose) < 1e-12
        );
    }
    // A BOP toolkit-style line (spaces, plain decimals).
    let line =
        "scene_id,im_id,obj_id,score,R,t,time\n48,1,1,0.9,1 0 0 0 1 0 0 0 1,10.5 -20 800,0.1\n";
    let r = parse_results_csv(line, Path::new("x.csv")).unwrap();
    assert!((r[0].pose.translation.z - 0.8).abs() < 1e-15);
}

#[test]
fn bad_results_csv_lines_name_the_file_and_line() {
    let p = Path::new("results/method_ycbv-test.csv");
    for (text, needle) in [
        ("1,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 500\n", "7 columns"),
        ("1,2,3,0.5,1 0 0 0 1 0 0 0,0 0 500,1\n", "R has 8 values"),
        ("1,2,3,0.5,2 0 0 0 1 0 0 0 1,0 0 500,1\n", "not a rotation"),
        (
            "1,2,3,NaN,1 0 0 0 1 0 0 0 1,0 0 500,1\n",
            "score is not finite",
        ),
        ("x,2,3,0.5,1 0 0 0 1 0 0 0 1,0 0 500,1\n", "scene_id 'x'"),
    ] {
        let e = parse_results_csv(text, p).unwrap_err().to_string();
        assert!(
            e.starts_with("results/method_ycbv-test.csv: line 1: ") && e.contains(needle),
            "{e}"
        );
    }
}

#[test]
fn user_ply_meshes_render_through_the_generator() {
    let dir = tempfile::tempdir().unwrap();
    // A user's object as an ASCII PLY in millimetres (here: the torus).
    let torus = BuiltinObject::Torus.build(16);
    let mm = posekit_data::ply::Mesh {
        positions: torus.mesh.positions.iter().map(|p| p * 1000.0).collect(),
        ..torus.mesh.clone()
    };
    let ply = dir.path().join("my_part.ply");
    write_ply(&mm, &ply, PlyEncoding::Ascii).unwrap();
    let obj =
        ProceduralObject::from_mesh("my_part", &read_ply(&ply).unwrap(), LengthUnit::Millimetre);
    let g = SyntheticGenerator::with_objects(small(), vec![obj]).unwrap();
    g.write_bop(&dir.path().join("bop"), "train").unwrap();
    let ds = BopDataset::open(dir.path().join("bop")).unwrap();
    // Diameter of the torus: 2·(40 + 12) mm = 104 mm (PLY stores float32).
    let d = ds.models_info()[&1].diameter;
    assert!((d - 104.0).abs() < 1e-3, "{d}");
    let f = ds.scene("train", 0).unwrap().load_frame(0).unwrap();
    assert!(f.instances.iter().all(|i| i.obj_id == 1));
}

fn written() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    SyntheticGenerator::new(small())
        .unwrap()
        .write_bop(dir.path(), "train")
        .unwrap();
    dir
}

#[test]
fn bad_bop_files_are_typed_errors_naming_the_file() {
    let dir = written();
    let scene = dir.path().join("train/000000");
    // NaN in JSON (not valid JSON at all).
    let gt = scene.join("scene_gt.json");
    let text = std::fs::read_to_string(&gt).unwrap();
    std::fs::write(
        &gt,
        text.replacen("\"cam_t_m2c\": [", "\"cam_t_m2c\": [NaN, ", 1),
    )
    .unwrap();
    let ds = BopDataset::open(dir.path()).unwrap();
    let e = ds.scene("train", 0).unwrap_err();
    assert!(
        matches!(&e, DatasetError::Format { path, .. } if path == &gt),
        "{e}"
    );
    std::fs::write(&gt, &text).unwrap();
    // Unknown object id.
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["1"][0]["obj_id"] = serde_json::Value::from(99);
    std::fs::write(&gt, v.to_string()).unwrap();
    let e = ds.scene("train", 0).unwrap_err();
    assert!(
        matches!(e, DatasetError::UnknownObject { obj_id: 99, ref path } if path == &gt),
        "{e}"
    );
    std::fs::write(&gt, &text).unwrap();
    // Colour and depth of different sizes.
    let rgb = posekit_data::image_io::RgbImage::new(10, 10);
    posekit_data::image_io::write_rgb(&rgb, &scene.join("rgb/000001.png")).unwrap();
    let e = ds
        .scene("train", 0)
        .unwrap()
        .load_frame(1)
        .unwrap_err()
        .to_string();
    assert!(e.contains("depth/000001.png") && e.contains("10×10"), "{e}");
    // 8-bit depth.
    std::fs::copy(
        scene.join("mask/000000_000000.png"),
        scene.join("depth/000000.png"),
    )
    .unwrap();
    let e = ds
        .scene("train", 0)
        .unwrap()
        .load_frame(0)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("depth/000000.png") && e.contains("16-bit"),
        "{e}"
    );
    // Truncated PLY.
    let model = dir.path().join("models/obj_000001.ply");
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
    let e = ds.load_model(1).unwrap_err().to_string();
    assert!(
        e.contains("obj_000001.ply") && e.contains("truncated"),
        "{e}"
    );
    // models_info with a negative diameter.
    let info = dir.path().join("models/models_info.json");
    let t = std::fs::read_to_string(&info).unwrap();
    std::fs::write(&info, t.replacen("\"diameter\": ", "\"diameter\": -", 1)).unwrap();
    let e = BopDataset::open(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("models_info.json") && e.contains("diameter"),
        "{e}"
    );
    // Missing folder.
    assert!(matches!(
        BopDataset::open(dir.path().join("nope")),
        Err(DatasetError::Io { .. })
    ));
}

#[test]
fn results_columns_are_read_by_their_header_names() {
    use posekit_data::bop::parse_results_csv;
    let path = std::path::Path::new("results.csv");
    let row = "1,2,3,0.5,1 0 0 0 1 0 0 0 1,10 20 300,-1";
    let plain = parse_results_csv(
        &format!("scene_id,im_id,obj_id,score,R,t,time\n{row}\n"),
        path,
    )
    .unwrap();
    let bare = parse_results_csv(&format!("{row}\n"), path).unwrap();
    let named = parse_results_csv(
        "\u{feff}Score,OBJ_ID,t,time,im_id,R,scene_id\n0.5,3,10 20 300,-1,2,1 0 0 0 1 0 0 0 1,1\n",
        path,
    )
    .unwrap();
    assert_eq!(plain, bare);
    assert_eq!(plain, named);
    assert_eq!(
        (plain[0].scene_id, plain[0].im_id, plain[0].obj_id),
        (1, 2, 3)
    );
    let err = parse_results_csv("scene_id,im_id,obj_id,score,R,t,duration\n", path)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("results.csv") && err.contains("\"time\""),
        "{err}"
    );
}
