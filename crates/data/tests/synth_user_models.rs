//! `posekit_data::synth::user::load_bop_models`: a BOP models folder as the
//! generator's objects, in every placement, and the typed error of each
//! kind of mesh it cannot render.

use std::path::Path;

use posekit_data::doctor::{DoctorConfig, doctor};
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::user::load_bop_models;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};

/// A BOP dataset whose `models/` holds the box, the L-bracket and the
/// cylinder (PLY, mm, vertex colours; `models_info.json` with the box's
/// and the cylinder's symmetries).
fn models_dataset(dir: &Path) {
    dataset_of(
        dir,
        vec![
            BuiltinObject::Box,
            BuiltinObject::LBracket,
            BuiltinObject::Cylinder,
        ],
    );
}

/// A one-frame BOP dataset of `objects`, for its `models/`.
fn dataset_of(dir: &Path, objects: Vec<BuiltinObject>) {
    let config = SynthConfig {
        objects,
        detail: 12,
        scenes: 1,
        frames_per_scene: 1,
        ..SynthConfig::default()
    };
    SyntheticGenerator::new(config)
        .unwrap()
        .write_bop(dir, "train")
        .unwrap();
}

#[test]
fn a_models_folder_renders_in_every_preset_and_keeps_its_symmetries() {
    let dir = tempfile::tempdir().unwrap();
    models_dataset(&dir.path().join("src"));
    let objects = load_bop_models(&dir.path().join("src")).unwrap();
    let names: Vec<&str> = objects.iter().map(|o| o.name.as_str()).collect();
    assert_eq!(names, ["obj_000001", "obj_000002", "obj_000003"]);
    for (name, config) in [
        ("classic", SynthConfig::default()),
        ("linemod", SynthConfig::linemod("obj_000002")),
        ("occlusion", SynthConfig::occlusion()),
        ("ycbv", SynthConfig::ycbv()),
    ] {
        let out = dir.path().join(name);
        let config = SynthConfig {
            scenes: 1,
            frames_per_scene: 4,
            seed: 3,
            ..config
        };
        let generator = SyntheticGenerator::with_objects(config, objects.clone()).unwrap();
        generator.write_bop(&out, "train").unwrap();
        let report = doctor(&out, &DoctorConfig::default()).unwrap();
        assert!(report.passed(), "{name}: {}", report.to_markdown());
        for (obj, median) in &report.pose_consistency_by_object_m {
            assert!(*median < 1e-3, "{name}: object {obj}: {median} m");
        }
        // The symmetries come through as the source declared them.
        let source =
            posekit_data::bop::read_models_info(&dir.path().join("src/models/models_info.json"))
                .unwrap();
        let written =
            posekit_data::bop::read_models_info(&out.join("models/models_info.json")).unwrap();
        for id in 1..=3 {
            assert_eq!(
                source[&id].symmetries_discrete, written[&id].symmetries_discrete,
                "{name}: object {id}"
            );
            assert_eq!(
                source[&id].symmetries_continuous, written[&id].symmetries_continuous,
                "{name}: object {id}"
            );
        }
        assert!(!written[&1].symmetries_discrete.is_empty());
        assert!(!written[&3].symmetries_continuous.is_empty());
    }
}

/// Writes an ASCII PLY: `vertices` (x y z r g b) and `faces`, with
/// `comment` lines in the header.
fn ascii_ply(path: &Path, comments: &[&str], vertices: &[[f64; 3]], faces: &[[u32; 3]]) {
    textured_ply(path, comments, vertices, None, faces);
}

/// [`ascii_ply`] with per-vertex texture coordinates (x y z texture_u
/// texture_v, no colours) when `uvs` are given.
fn textured_ply(
    path: &Path,
    comments: &[&str],
    vertices: &[[f64; 3]],
    uvs: Option<&[[f64; 2]]>,
    faces: &[[u32; 3]],
) {
    let mut text = String::from("ply\nformat ascii 1.0\n");
    for c in comments {
        text.push_str(&format!("comment {c}\n"));
    }
    let per_vertex = if uvs.is_some() {
        "property float texture_u\nproperty float texture_v\n"
    } else {
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
    };
    text.push_str(&format!(
        "element vertex {}\nproperty float x\nproperty float y\nproperty float z\n{per_vertex}\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        vertices.len(),
        faces.len()
    ));
    for (i, v) in vertices.iter().enumerate() {
        match uvs {
            Some(uv) => text.push_str(&format!(
                "{} {} {} {} {}\n",
                v[0], v[1], v[2], uv[i][0], uv[i][1]
            )),
            None => text.push_str(&format!("{} {} {} 200 100 50\n", v[0], v[1], v[2])),
        }
    }
    for f in faces {
        text.push_str(&format!("3 {} {} {}\n", f[0], f[1], f[2]));
    }
    std::fs::write(path, text).unwrap();
}

/// Writes one bad mesh to the path it is given.
type WritePly = Box<dyn Fn(&Path)>;

const TETRA_UVS: [[f64; 2]; 4] = [[0.1, 0.5], [0.9, 0.5], [0.1, 0.9], [0.9, 0.9]];

/// An 8×8 texture, red on its left half, blue on its right.
fn two_colour_texture(path: &Path) {
    image::RgbImage::from_fn(8, 8, |x, _| {
        if x < 4 {
            image::Rgb([230, 20, 20])
        } else {
            image::Rgb([20, 20, 230])
        }
    })
    .save(path)
    .unwrap();
}

const TETRA_FACES: [[u32; 3]; 4] = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]];

fn tetra(scale: f64) -> [[f64; 3]; 4] {
    [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, 0.0, 1.0],
    ]
    .map(|v| v.map(|c| c * scale))
}

#[test]
fn meshes_it_cannot_render_are_errors_naming_the_file_with_a_hint() {
    let dir = tempfile::tempdir().unwrap();
    let cases: [(&str, WritePly, &str); 6] = [
        (
            "metres",
            Box::new(|p: &Path| ascii_ply(p, &[], &tetra(0.05), &TETRA_FACES)),
            "is it in metres",
        ),
        (
            "points",
            Box::new(|p: &Path| ascii_ply(p, &[], &tetra(50.0), &[])),
            "no faces",
        ),
        (
            "texture missing",
            Box::new(|p: &Path| {
                textured_ply(
                    p,
                    &["TextureFile obj_000001.png"],
                    &tetra(50.0),
                    Some(&TETRA_UVS),
                    &TETRA_FACES,
                )
            }),
            "is missing",
        ),
        (
            "texture without coordinates",
            Box::new(|p: &Path| {
                ascii_ply(p, &["TextureFile t.png"], &tetra(50.0), &TETRA_FACES);
                two_colour_texture(&p.with_file_name("t.png"));
            }),
            "no texture_u",
        ),
        (
            "per-face texture coordinates",
            Box::new(|p: &Path| {
                let text = "ply\nformat ascii 1.0\ncomment TextureFile t.png\n\
                    element vertex 3\nproperty float x\nproperty float y\nproperty float z\n\
                    element face 1\nproperty list uchar int vertex_indices\n\
                    property list uchar float texcoord\nend_header\n\
                    0 0 0\n50 0 0\n0 50 0\n3 0 1 2 6 0 0 1 0 0 1\n";
                std::fs::write(p, text).unwrap();
            }),
            "texcoord",
        ),
        (
            "nan",
            Box::new(|p: &Path| {
                let mut v = tetra(50.0);
                v[2][1] = f64::NAN;
                ascii_ply(p, &[], &v, &TETRA_FACES)
            }),
            "non-finite",
        ),
    ];
    for (name, write, hint) in cases {
        let models = dir.path().join(name);
        std::fs::create_dir_all(&models).unwrap();
        write(&models.join("obj_000001.ply"));
        let err = load_bop_models(&models).unwrap_err().to_string();
        assert!(
            err.contains("obj_000001.ply") && err.contains(hint),
            "{name}: {err}"
        );
    }
    let empty = dir.path().join("empty");
    std::fs::create_dir_all(&empty).unwrap();
    let err = load_bop_models(&empty).unwrap_err().to_string();
    assert!(err.contains("obj_NNNNNN.ply"), "{err}");
    // A models_info.json in another unit than its meshes.
    let src = dir.path().join("src");
    models_dataset(&src);
    let info_path = src.join("models/models_info.json");
    let text = std::fs::read_to_string(&info_path).unwrap();
    let mut info: serde_json::Value = serde_json::from_str(&text).unwrap();
    let d = info["1"]["diameter"].as_f64().unwrap();
    info["1"]["diameter"] = serde_json::json!(d / 1000.0);
    std::fs::write(&info_path, info.to_string()).unwrap();
    let err = load_bop_models(&src).unwrap_err().to_string();
    assert!(
        err.contains("models_info.json") && err.contains("another unit"),
        "{err}"
    );
}

#[test]
fn a_textured_mesh_is_drawn_with_its_image_and_joins_two_coloured_ones() {
    let dir = tempfile::tempdir().unwrap();
    // Two meshes with vertex colours (the generator's box and L-bracket)
    // and a textured tetrahedron whose texture is red on the left, blue on
    // the right.
    let src = dir.path().join("src");
    dataset_of(&src, vec![BuiltinObject::Box, BuiltinObject::LBracket]);
    let models = src.join("models");
    std::fs::remove_file(models.join("models_info.json")).unwrap();
    textured_ply(
        &models.join("obj_000003.ply"),
        &["TextureFile obj_000003.png"],
        &tetra(80.0),
        Some(&TETRA_UVS),
        &TETRA_FACES,
    );
    two_colour_texture(&models.join("obj_000003.png"));
    let objects = load_bop_models(&models).unwrap();
    assert_eq!(objects.len(), 3);
    assert!(objects[2].image.is_some() && objects[0].image.is_none());
    // Seen from the front, the tetrahedron shows both of its texture's
    // colours.
    let g = SyntheticGenerator::with_objects(SynthConfig::default(), objects.clone()).unwrap();
    let pose = posekit_geometry::Pose::new(
        nalgebra::Rotation3::from_euler_angles(0.3, -0.4, 0.2),
        nalgebra::Vector3::new(-0.02, -0.02, 0.35),
    );
    let frame = g.render_placed(0, 0, &[(2, pose)]).unwrap();
    let mask = frame.instances[0].mask_visib.as_ref().unwrap();
    let (mut red, mut blue) = (0, 0);
    for (i, _) in mask.data.iter().enumerate().filter(|(_, m)| **m) {
        let p = &frame.rgb.as_raw()[3 * i..3 * i + 3];
        red += usize::from(p[0] > p[2] + 30);
        blue += usize::from(p[2] > p[0] + 30);
    }
    assert!(red > 50 && blue > 50, "{red} red and {blue} blue pixels");
    // The three render in a preset and pass the doctor.
    let out = dir.path().join("out");
    let config = SynthConfig {
        scenes: 1,
        frames_per_scene: 4,
        seed: 1,
        ..SynthConfig::occlusion()
    };
    SyntheticGenerator::with_objects(config, objects)
        .unwrap()
        .write_bop(&out, "train")
        .unwrap();
    let report = doctor(&out, &DoctorConfig::default()).unwrap();
    assert!(report.passed(), "{}", report.to_markdown());
    for (obj, median) in &report.pose_consistency_by_object_m {
        assert!(*median < 1e-3, "object {obj}: {median} m");
    }
}
