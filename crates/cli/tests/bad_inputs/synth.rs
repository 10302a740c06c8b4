//! The rows of `posekit synth`.

use super::*;

pub const CASES: &[Case] = &[
    Case {
        name: "synth: a split that leaves the dataset",
        setup: nothing,
        args: &[
            "synth", "--out", "{d}/d", "--split", "../x", "--scenes", "1",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "invalid split: \"../x\" is not a folder name: a split is one folder inside the dataset",
        ],
    },
    Case {
        name: "synth: no scenes",
        setup: nothing,
        args: &["synth", "--out", "{d}/new", "--split", "t", "--scenes", "0"],
        status: 1,
        said: Said::Error,
        says: &["invalid scenes: 0 scenes of"],
    },
    Case {
        name: "synth: a split that already holds files",
        setup: nothing,
        args: &[
            "synth", "--out", "{d}/d", "--split", "test", "--scenes", "1",
        ],
        status: 1,
        said: Said::Error,
        says: &["d/test: the split already holds files; --overwrite replaces it"],
    },
    Case {
        name: "synth: a misspelt setting",
        setup: |d| write(d, "c.toml", "widht = 3\n"),
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--config",
            "{d}/c.toml",
        ],
        status: 1,
        said: Said::Error,
        says: &["c.toml: config widht: unknown setting; known here: depth_hole_fraction"],
    },
    Case {
        name: "synth: a setting of the wrong type",
        setup: |d| write(d, "c.toml", "width = \"wide\"\n"),
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--config",
            "{d}/c.toml",
        ],
        status: 1,
        said: Said::Error,
        says: &["c.toml: config width: invalid type: string \"wide\", expected usize"],
    },
    Case {
        name: "synth: a nested setting of the wrong type in JSON",
        setup: |d| write(d, "c.json", r#"{"intrinsics": {"fx": "big"}}"#),
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--config",
            "{d}/c.json",
        ],
        status: 1,
        said: Said::Error,
        says: &["c.json: config intrinsics.fx: invalid type: string \"big\""],
    },
    Case {
        name: "synth: an unknown object",
        setup: nothing,
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--objects",
            "box,nope",
        ],
        status: 1,
        said: Said::Error,
        says: &["--objects: unknown object `nope`; known: box, cylinder"],
    },
    Case {
        name: "synth: a linemod target that is not drawn",
        setup: nothing,
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--preset",
            "linemod",
            "--object",
            "drill",
            "--objects",
            "box,cone",
        ],
        status: 1,
        said: Said::Error,
        says: &["--object: `drill` is not among the objects drawn (box, cone)"],
    },
    Case {
        name: "synth: a target object without the linemod preset",
        setup: nothing,
        args: &[
            "synth", "--out", "{d}/new", "--split", "t", "--object", "drill",
        ],
        status: 1,
        said: Said::Error,
        says: &["--object: only --preset linemod has a target object"],
    },
    Case {
        name: "synth: a mesh without vertices",
        setup: |d| {
            let models = d.join("models");
            std::fs::create_dir(&models).unwrap();
            write(
                &models,
                "obj_000001.ply",
                "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
                 property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n",
            );
        },
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--models",
            "{d}/models",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "models/obj_000001.ply: no faces: the generator renders triangle meshes, not point clouds",
        ],
    },
    Case {
        name: "synth: a mesh in metres",
        setup: |d| triangle_ply(d, 0.001, "", false),
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--models",
            "{d}/models",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "models/obj_000001.ply: ",
            "is it in metres? scale it by 1000",
        ],
    },
    Case {
        name: "synth: a texture that is not there",
        setup: |d| triangle_ply(d, 1.0, "comment TextureFile tex.png\n", true),
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--models",
            "{d}/models",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "models/obj_000001.ply: its texture ",
            "models/tex.png is missing: put it beside the mesh",
        ],
    },
    Case {
        name: "synth: a mesh with Windows line endings (valid)",
        setup: |d| {
            triangle_ply(d, 1.0, "", false);
            let p = d.join("models/obj_000001.ply");
            let text = std::fs::read_to_string(&p).unwrap().replace('\n', "\r\n");
            std::fs::write(&p, text).unwrap();
        },
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--models",
            "{d}/models",
            "--scenes",
            "1",
            "--frames-per-scene",
            "1",
        ],
        status: 0,
        said: Said::Out,
        says: &["/new/t: 1 scenes, 1 frames"],
    },
    Case {
        name: "synth: a models folder without meshes",
        setup: |d| std::fs::create_dir(d.join("models")).unwrap(),
        args: &[
            "synth",
            "--out",
            "{d}/new",
            "--split",
            "t",
            "--models",
            "{d}/models",
        ],
        status: 1,
        said: Said::Error,
        says: &["/models: missing obj_NNNNNN.ply meshes"],
    },
];
