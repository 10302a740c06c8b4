//! Bad and unusual inputs replayed against the `posekit` command, one table
//! row each ([`Case`]): the exit status, and what the one `error:` line (or
//! the report on standard output) must name: the file or flag, the field,
//! and what was expected. A message that regresses fails its row; every row
//! runs, and the test lists every row that failed.
//!
//! Each row gets its own copy of one small generated dataset (`d/`: split
//! `train` of 2 frames and `test` of 3, 160×120), changed by its `setup`.

mod common;

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use common::{posekit, s, small_frames, synth};
use serde_json::Value;

/// Where a row's message is.
#[derive(Clone, Copy, Debug)]
enum Said {
    /// The one `error:` line on standard error.
    Error,
    /// Standard output (the doctor's report, a table).
    Out,
}

/// One bad (or unusual but valid) input.
struct Case {
    /// What the row tries.
    name: &'static str,
    /// Changes the row's folder (the dataset is `d/` in it).
    setup: fn(&Path),
    /// The command line; `{d}` stands for the row's folder.
    args: &'static [&'static str],
    /// The exit status.
    status: i32,
    /// Where the message is, and what it must contain.
    said: Said,
    says: &'static [&'static str],
}

fn nothing(_: &Path) {}

fn scene(dir: &Path) -> PathBuf {
    dir.join("d/test/000000")
}

fn edit_json(path: &Path, edit: impl FnOnce(&mut Value)) {
    let mut v: Value = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(path, serde_json::to_string(&v).unwrap()).unwrap();
}

fn write(dir: &Path, name: &str, text: &str) {
    std::fs::write(dir.join(name), text).unwrap();
}

/// A triangle mesh in `dir/models/obj_000001.ply`, its vertices `scale`
/// times a 50-unit triangle; `extra` header lines after `format`.
fn triangle_ply(dir: &Path, scale: f64, extra: &str, uv: bool) {
    let models = dir.join("models");
    std::fs::create_dir_all(&models).unwrap();
    let uv_props = if uv {
        "property float texture_u\nproperty float texture_v\n"
    } else {
        ""
    };
    let v = |x: f64, y: f64, u: &str| {
        format!("{} {} 0{}\n", x * scale, y * scale, if uv { u } else { "" })
    };
    let text = format!(
        "ply\nformat ascii 1.0\n{extra}element vertex 3\nproperty float x\nproperty float y\n\
         property float z\n{uv_props}element face 1\nproperty list uchar int vertex_indices\n\
         end_header\n{}{}{}3 0 1 2\n",
        v(0.0, 0.0, " 0 0"),
        v(50.0, 0.0, " 1 0"),
        v(0.0, 50.0, " 0 1")
    );
    std::fs::write(models.join("obj_000001.ply"), text).unwrap();
}

/// A results CSV with the ground truth of test image 0's first instance,
/// as another tool might write it: a byte-order mark, Windows line
/// endings, upper-case names and the columns in another order.
fn results_from_another_tool(dir: &Path) {
    let gt: Value =
        serde_json::from_str(&std::fs::read_to_string(scene(dir).join("scene_gt.json")).unwrap())
            .unwrap();
    let e = &gt["0"][0];
    let join = |k: &str| {
        e[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.to_string())
            .collect::<Vec<_>>()
            .join(" ")
    };
    let text = format!(
        "\u{feff}OBJ_ID,Scene_ID,IM_ID,Score,R,T,Time\r\n{},0,0,0.9,{},{},-1\r\n",
        e["obj_id"],
        join("cam_R_m2c"),
        join("cam_t_m2c")
    );
    write(dir, "other.csv", &text);
}

const RESULTS_HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time\n";

const CASES: &[Case] = &[
    // ---- doctor
    Case {
        name: "doctor: no such folder",
        setup: nothing,
        args: &["doctor", "{d}/nope"],
        status: 1,
        said: Said::Error,
        says: &["/nope: no such folder"],
    },
    Case {
        name: "doctor: a folder that is no dataset",
        setup: |d| std::fs::create_dir(d.join("empty")).unwrap(),
        args: &["doctor", "{d}/empty"],
        status: 1,
        said: Said::Error,
        says: &["/empty: neither a BOP dataset (models/models_info.json) nor a YCB-Video folder"],
    },
    Case {
        name: "doctor: models_info.json is not JSON",
        setup: |d| write(d, "d/models/models_info.json", "{"),
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Error,
        says: &["d/models/models_info.json: invalid JSON: EOF while parsing"],
    },
    Case {
        name: "doctor: a negative diameter",
        setup: |d| {
            edit_json(&d.join("d/models/models_info.json"), |v| {
                v["2"]["diameter"] = Value::from(-1.0);
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Error,
        says: &["d/models/models_info.json: object 2: diameter"],
    },
    Case {
        name: "doctor: no masks, so the mask checks cannot run",
        setup: |d| {
            for f in ["mask", "mask_visib"] {
                std::fs::remove_dir_all(scene(d).join(f)).unwrap();
            }
        },
        args: &["doctor", "{d}/d"],
        status: 3,
        said: Said::Error,
        says: &[
            "/d: some checks could not run on every item",
            "--allow-incomplete accepts it",
        ],
    },
    Case {
        name: "doctor: no masks, accepted with --allow-incomplete",
        setup: |d| {
            for f in ["mask", "mask_visib"] {
                std::fs::remove_dir_all(scene(d).join(f)).unwrap();
            }
        },
        args: &["doctor", "{d}/d", "--allow-incomplete"],
        status: 0,
        said: Said::Out,
        says: &[
            "**INCOMPLETE: some checks could not run (below); nothing failed**",
            "pose_consistency, 9 not checked: no mask_visib/ or mask/ file for the instance",
            "test scene 0: no mask/ or mask_visib/ folder: the mask checks cannot run",
        ],
    },
    Case {
        name: "doctor: an image missing from scene_camera.json",
        setup: |d| {
            edit_json(&scene(d).join("scene_camera.json"), |v| {
                v.as_object_mut().unwrap().remove("1");
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "**FAILED**",
            "test scene 0, image 1: scene_gt.json has image 1 (3 instances) but scene_camera.json does not",
        ],
    },
    Case {
        name: "doctor: scene folders not named as numbers",
        setup: |d| {
            for split in ["train", "test"] {
                let split = d.join("d").join(split);
                std::fs::rename(split.join("000000"), split.join("scene_a")).unwrap();
            }
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "0 frames, 0 instances — **FAILED**",
            "no frame to check: no split folder beside models/ holds a numbered scene folder",
            "test: test/ holds no numbered scene folder, only scene_a: not checked",
        ],
    },
    Case {
        name: "doctor: no split at all",
        setup: |d| {
            for split in ["train", "test"] {
                std::fs::remove_dir_all(d.join("d").join(split)).unwrap();
            }
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &["0 frames, 0 instances — **FAILED**", "no frame to check"],
    },
    Case {
        name: "doctor: a corrupt depth image, and the other frames still checked",
        setup: |d| write(&scene(d), "depth/000000.png", "not a png"),
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "## files failures",
            "test scene 0, image 0: ",
            "test/000000/depth/000000.png",
            "| depth_scale | 4 | 4 | 0 | 0 | 1 |",
        ],
    },
    Case {
        name: "doctor: scene_gt.json is not JSON",
        setup: |d| write(&scene(d), "scene_gt.json", "x"),
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "test scene 0: ",
            "test/000000/scene_gt.json: invalid JSON: expected value at line 1 column 1",
        ],
    },
    Case {
        name: "doctor: an object id that models_info.json does not define",
        setup: |d| {
            edit_json(&scene(d).join("scene_gt.json"), |v| {
                v["0"][0]["obj_id"] = Value::from(99);
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &["test/000000/scene_gt.json: unknown object id 99"],
    },
    Case {
        name: "doctor: cam_K with 8 values",
        setup: |d| {
            edit_json(&scene(d).join("scene_camera.json"), |v| {
                v["0"]["cam_K"].as_array_mut().unwrap().pop();
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "test/000000/scene_camera.json: invalid JSON: invalid length 8, expected an array of length 9",
        ],
    },
    Case {
        name: "doctor: a mesh missing",
        setup: |d| std::fs::remove_file(d.join("d/models/obj_000003.ply")).unwrap(),
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "object 3: ",
            "models/obj_000003.ply: No such file or directory",
            "object 3 has no model the doctor could read",
        ],
    },
    Case {
        name: "doctor: a mesh without vertices",
        setup: |d| {
            write(
                d,
                "d/models/obj_000002.ply",
                "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n\
                 property float z\nelement face 0\nproperty list uchar int vertex_indices\nend_header\n",
            )
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "object 2: ",
            "models/obj_000002.ply: the mesh has no vertices: an object model needs its points",
        ],
    },
    Case {
        name: "doctor: a diameter in metres beside a mesh in millimetres",
        setup: |d| {
            edit_json(&d.join("d/models/models_info.json"), |v| {
                let m = v["2"]["diameter"].as_f64().unwrap();
                v["2"]["diameter"] = Value::from(m / 1000.0);
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "## model_diameter failures",
            "object 2: ",
            "one in metres, the other in millimetres?",
        ],
    },
    Case {
        name: "doctor: scene_gt_info.json without an image of scene_gt.json",
        setup: |d| {
            edit_json(&scene(d).join("scene_gt_info.json"), |v| {
                v.as_object_mut().unwrap().remove("1");
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "## coverage failures",
            "missing: the scene_gt_info.json entry of image 1",
        ],
    },
    Case {
        name: "doctor: one visible mask deleted",
        setup: |d| std::fs::remove_file(scene(d).join("mask_visib/000001_000000.png")).unwrap(),
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &["test scene 0, image 1: missing: mask_visib/000001_000000.png"],
    },
    Case {
        name: "doctor: rotations written transposed",
        setup: |d| {
            edit_json(&scene(d).join("scene_gt.json"), |v| {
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
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "## pose_consistency failures",
            "wrong unit, axis or pose convention?",
        ],
    },
    Case {
        name: "doctor: depth declared in the wrong unit",
        setup: |d| {
            edit_json(&scene(d).join("scene_camera.json"), |v| {
                for (_, cam) in v.as_object_mut().unwrap() {
                    cam["depth_scale"] = Value::from(100.0);
                }
            })
        },
        args: &["doctor", "{d}/d"],
        status: 1,
        said: Said::Out,
        says: &[
            "## depth_scale failures",
            "wrong depth scale (0.1 m per unit)?",
        ],
    },
    Case {
        name: "doctor: JSON with a byte-order mark (valid)",
        setup: |d| {
            let p = scene(d).join("scene_gt.json");
            let text = std::fs::read_to_string(&p).unwrap();
            std::fs::write(&p, format!("\u{feff}{text}")).unwrap();
        },
        args: &["doctor", "{d}/d"],
        status: 0,
        said: Said::Out,
        says: &["5 frames, 15 instances — **PASSED"],
    },
    Case {
        name: "doctor: a scene folder that is a link (valid)",
        setup: |d| {
            let real = d.join("elsewhere");
            std::fs::rename(scene(d), &real).unwrap();
            std::os::unix::fs::symlink(&real, scene(d)).unwrap();
        },
        args: &["doctor", "{d}/d"],
        status: 0,
        said: Said::Out,
        says: &["5 frames, 15 instances — **PASSED"],
    },
    Case {
        name: "doctor: colour images named .PNG (valid)",
        setup: |d| {
            for im in 0..3 {
                let rgb = scene(d).join("rgb");
                std::fs::rename(
                    rgb.join(format!("{im:06}.png")),
                    rgb.join(format!("{im:06}.PNG")),
                )
                .unwrap();
            }
        },
        args: &["doctor", "{d}/d"],
        status: 0,
        said: Said::Out,
        says: &["5 frames, 15 instances — **PASSED"],
    },
    // ---- eval
    Case {
        name: "eval: an empty results file",
        setup: |d| write(d, "r.csv", ""),
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 3,
        said: Said::Error,
        says: &[
            "r.csv: no estimate matched a ground-truth instance of split test",
            "--allow-unmatched accepts it",
        ],
    },
    Case {
        name: "eval: a header and no rows",
        setup: |d| write(d, "r.csv", RESULTS_HEADER),
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 3,
        said: Said::Error,
        says: &["r.csv: no estimate matched"],
    },
    Case {
        name: "eval: the ids of another dataset",
        setup: |d| {
            write(
                d,
                "r.csv",
                &format!("{RESULTS_HEADER}5,0,1,1,1 0 0 0 1 0 0 0 1,0 0 500,-1\n"),
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 3,
        said: Said::Error,
        says: &["r.csv: no estimate matched", "ids of another dataset?"],
    },
    Case {
        name: "eval: a score that is no number",
        setup: |d| {
            write(
                d,
                "r.csv",
                &format!("{RESULTS_HEADER}0,0,1,x,1 0 0 0 1 0 0 0 1,0 0 500,-1\n"),
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["r.csv: line 2: score 'x' is not a number"],
    },
    Case {
        name: "eval: a rotation of 8 values",
        setup: |d| {
            write(
                d,
                "r.csv",
                &format!("{RESULTS_HEADER}0,0,1,1,1 0 0 0 1 0 0 0,0 0 500,-1\n"),
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["r.csv: line 2: R has 8 values, expected 9"],
    },
    Case {
        name: "eval: a header without obj_id",
        setup: |d| {
            write(
                d,
                "r.csv",
                "scene_id,im_id,score,R,t,time\n0,0,1,1 0 0 0 1 0 0 0 1,0 0 500,-1\n",
            )
        },
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "r.csv: line 1: the header \"scene_id,im_id,score,R,t,time\" has no column \"obj_id\"",
        ],
    },
    Case {
        name: "eval: a split the dataset does not have",
        setup: |d| write(d, "r.csv", RESULTS_HEADER),
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "nope",
            "--results",
            "{d}/r.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["/d: missing split folder `nope` (its splits: test, train)"],
    },
    Case {
        name: "eval: no results file",
        setup: nothing,
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/missing.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["missing.csv: No such file or directory"],
    },
    Case {
        name: "eval: a plot into a folder that does not exist",
        setup: results_from_another_tool,
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/other.csv",
            "--plot",
            "{d}/no/such/p.png",
        ],
        status: 1,
        said: Said::Error,
        says: &["no/such/p.png: No such file or directory (os error 2)"],
    },
    Case {
        name: "eval: another tool's CSV (valid)",
        setup: results_from_another_tool,
        args: &[
            "eval",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--results",
            "{d}/other.csv",
        ],
        status: 0,
        said: Said::Out,
        says: &[
            "estimates: 1 matched a ground-truth instance, 0 matched none; ground truth: 8 of 9 instances missed",
        ],
    },
    // ---- synth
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
    // ---- train, predict, info, convert
    Case {
        name: "train: no dataset",
        setup: nothing,
        args: &[
            "train",
            "rgbd-classifier",
            "--data",
            "{d}/nope",
            "--out",
            "{d}/run",
            "--plain",
        ],
        status: 1,
        said: Said::Error,
        says: &["nope/models/models_info.json: No such file or directory"],
    },
    Case {
        name: "train: a training split the dataset does not have",
        setup: nothing,
        args: &[
            "train",
            "rgbd-classifier",
            "--data",
            "{d}/d",
            "--out",
            "{d}/run",
            "--plain",
            "--train-split",
            "nope",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "--train-split: ",
            "/d has no split `nope` (its splits: test, train); the flag or the config's `train_split` names it",
        ],
    },
    Case {
        name: "train: a training setting of the wrong type",
        setup: |d| write(d, "c.json", r#"{"train": {"epochs": "two"}}"#),
        args: &[
            "train",
            "rgbd-classifier",
            "--data",
            "{d}/d",
            "--out",
            "{d}/run",
            "--plain",
            "--config",
            "{d}/c.json",
        ],
        status: 1,
        said: Said::Error,
        says: &["c.json: config train.epochs: invalid type: string \"two\", expected usize"],
    },
    Case {
        name: "train: an unknown device",
        setup: nothing,
        args: &[
            "train",
            "rgbd-classifier",
            "--data",
            "{d}/d",
            "--out",
            "{d}/run",
            "--plain",
            "--device",
            "nope",
        ],
        status: 1,
        said: Said::Error,
        says: &["--device: device `nope`: unknown device; expected one of flex, ndarray"],
    },
    Case {
        name: "predict: no run directory",
        setup: nothing,
        args: &[
            "predict",
            "densefusion",
            "--run",
            "{d}/nope",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--out",
            "{d}/p.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["/nope: no such run directory"],
    },
    Case {
        name: "predict: a corrupt run config",
        setup: |d| {
            std::fs::create_dir(d.join("run")).unwrap();
            write(d, "run/config.json", "{");
        },
        args: &[
            "predict",
            "densefusion",
            "--run",
            "{d}/run",
            "--data",
            "{d}/d",
            "--split",
            "test",
            "--out",
            "{d}/p.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["run/config.json: corrupt run config: EOF while parsing"],
    },
    Case {
        name: "info: a settings file that is not there",
        setup: nothing,
        args: &["info", "densefusion", "--config", "{d}/nope.json"],
        status: 1,
        said: Said::Error,
        says: &["nope.json: No such file or directory"],
    },
    Case {
        name: "estimate: a run without network.json",
        setup: |d| std::fs::create_dir(d.join("run")).unwrap(),
        args: &[
            "estimate",
            "--run",
            "{d}/run",
            "--images",
            "{d}/d/test/000000/rgb",
            "--fx",
            "500",
            "--fy",
            "500",
            "--cx",
            "80",
            "--cy",
            "60",
            "--out",
            "{d}/e.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "run/network.json: missing: which network the run holds is unknown; name it as NETWORK=",
        ],
    },
    Case {
        name: "estimate: a network name that is none",
        setup: |d| std::fs::create_dir(d.join("run")).unwrap(),
        args: &[
            "estimate",
            "--run",
            "posenet={d}/run",
            "--images",
            "{d}/d/test/000000/rgb",
            "--fx",
            "500",
            "--fy",
            "500",
            "--cx",
            "80",
            "--cy",
            "60",
            "--out",
            "{d}/e.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["--run: `posenet` is not a network; one of rgbd-classifier, densefusion"],
    },
    Case {
        name: "estimate: a run of a network that estimates no pose",
        setup: |d| {
            std::fs::create_dir(d.join("run")).unwrap();
            write(d, "run/network.json", r#"{"network": "ssd300"}"#);
        },
        args: &[
            "estimate",
            "--run",
            "{d}/run",
            "--images",
            "{d}/d/test/000000/rgb",
            "--fx",
            "500",
            "--fy",
            "500",
            "--cx",
            "80",
            "--cy",
            "60",
            "--out",
            "{d}/e.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["/run: the ssd300 network does not estimate poses; give a segmenter"],
    },
    Case {
        name: "estimate: no camera",
        setup: nothing,
        args: &[
            "estimate",
            "--run",
            "{d}/run",
            "--images",
            "{d}/d/test/000000/rgb",
            "--out",
            "{d}/e.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &["--camera: the camera is missing (a camera file, or --fx --fy --cx --cy)"],
    },
    Case {
        name: "estimate: a camera file of no known layout",
        setup: |d| write(d, "cam.json", r#"{"focal": 500}"#),
        args: &[
            "estimate",
            "--run",
            "{d}/run",
            "--images",
            "{d}/d/test/000000/rgb",
            "--camera",
            "{d}/cam.json",
            "--out",
            "{d}/e.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "cam.json: neither a camera.json (fx, fy, cx, cy) nor a scene_camera.json (cam_K per image id)",
        ],
    },
    Case {
        name: "estimate: a folder without images",
        setup: |d| std::fs::create_dir(d.join("none")).unwrap(),
        args: &[
            "estimate",
            "--run",
            "{d}/run",
            "--images",
            "{d}/none",
            "--fx",
            "500",
            "--fy",
            "500",
            "--cx",
            "80",
            "--cy",
            "60",
            "--out",
            "{d}/e.csv",
        ],
        status: 1,
        said: Said::Error,
        says: &[
            "--images ",
            "/none: no PNG, JPEG or TIFF image in the folder",
        ],
    },
    Case {
        name: "convert: a YCB-Video folder without its image set",
        setup: |d| std::fs::create_dir_all(d.join("ycb/data")).unwrap(),
        args: &["convert", "ycbv", "--data", "{d}/ycb", "--out", "{d}/bop"],
        status: 1,
        said: Said::Error,
        says: &["ycb/image_sets/keyframe.txt: No such file or directory"],
    },
    Case {
        name: "convert: a LINEMOD folder without its models",
        setup: |d| std::fs::create_dir(d.join("lm")).unwrap(),
        args: &["convert", "linemod", "--data", "{d}/lm", "--out", "{d}/bop"],
        status: 1,
        said: Said::Error,
        says: &["lm/models/models_info.yml: No such file or directory"],
    },
];

/// The dataset every row copies, generated once.
fn fixture() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let cfg = small_frames(dir.path());
        let data = dir.path().join("d");
        synth(&data, "train", "1", "2", "1", &["--config", s(&cfg)]);
        synth(&data, "test", "1", "3", "2", &["--config", s(&cfg)]);
        dir
    })
    .path()
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), &target).unwrap();
        }
    }
}

/// What went wrong with one row, if anything.
fn replay(case: &Case) -> Option<String> {
    let dir = tempfile::tempdir().unwrap();
    copy_dir(&fixture().join("d"), &dir.path().join("d"));
    (case.setup)(dir.path());
    let args: Vec<String> = case
        .args
        .iter()
        .map(|a| a.replace("{d}", s(dir.path())))
        .collect();
    let out = posekit(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let (stdout, stderr) = (
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr),
    );
    let mut wrong = Vec::new();
    if out.status.code() != Some(case.status) {
        wrong.push(format!(
            "status {:?}, expected {}",
            out.status.code(),
            case.status
        ));
    }
    if stderr.contains("panicked") {
        wrong.push("it panicked".into());
    }
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    let text = match case.said {
        Said::Error if errors.len() != 1 => {
            wrong.push(format!("{} error lines, expected 1", errors.len()));
            stderr.to_string()
        }
        Said::Error => errors[0].to_string(),
        Said::Out => stdout.to_string(),
    };
    for want in case.says {
        if !text.contains(want) {
            wrong.push(format!("{:?} does not say {want:?}", case.said));
        }
    }
    (!wrong.is_empty()).then(|| {
        format!(
            "{}: {}\n  stderr: {}\n  stdout: {}",
            case.name,
            wrong.join("; "),
            stderr.trim(),
            &stdout[..stdout.len().min(1500)]
        )
    })
}

#[test]
fn every_bad_input_gets_its_exact_outcome() {
    assert!(CASES.len() >= 40, "{} rows", CASES.len());
    let failed: Vec<String> = CASES.iter().filter_map(replay).collect();
    assert!(
        failed.is_empty(),
        "{} of {} rows:\n{}",
        failed.len(),
        CASES.len(),
        failed.join("\n\n")
    );
}
