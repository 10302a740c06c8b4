//! The rows of `posekit doctor`.

use serde_json::Value;

use super::*;

pub const CASES: &[Case] = &[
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
];
