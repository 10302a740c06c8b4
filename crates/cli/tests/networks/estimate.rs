//! `posekit estimate` beside `posekit predict`: the helpers the networks'
//! rows use to run a trained run on a user's copy of their frames.

use std::path::{Path, PathBuf};

use super::common::{fails_with, ok, s};

/// What a user has of scene 0 of split `split` of `data`: its colour and
/// depth images and its camera, copied to `to` (no ground truth, no
/// masks). The folders of colour and depth images and the camera file.
pub fn stripped(data: &Path, split: &str, to: &Path) -> [PathBuf; 3] {
    let scene = data.join(split).join("000000");
    for folder in ["rgb", "depth"] {
        std::fs::create_dir_all(to.join(folder)).unwrap();
        for f in std::fs::read_dir(scene.join(folder)).unwrap() {
            let f = f.unwrap();
            std::fs::copy(f.path(), to.join(folder).join(f.file_name())).unwrap();
        }
    }
    std::fs::copy(scene.join("scene_camera.json"), to.join("camera.json")).unwrap();
    [to.join("rgb"), to.join("depth"), to.join("camera.json")]
}

/// `posekit estimate` of the runs `runs` on the stripped frames `frames`
/// into `out`; its standard output.
pub fn estimate(runs: &[&Path], frames: &[PathBuf; 3], out: &Path, extra: &[&str]) -> String {
    let mut args = vec!["estimate"];
    for r in runs {
        args.extend(["--run", s(r)]);
    }
    args.extend([
        "--images",
        s(&frames[0]),
        "--depth",
        s(&frames[1]),
        "--camera",
        s(&frames[2]),
        "--out",
        s(out),
    ]);
    args.extend_from_slice(extra);
    ok(&args)
}

/// The two results files hold the same estimates (times aside).
pub fn same_rows(a: &Path, b: &Path) {
    let (a, b) = (
        posekit_data::bop::read_results_csv(a).unwrap(),
        posekit_data::bop::read_results_csv(b).unwrap(),
    );
    assert!(!a.is_empty());
    assert_eq!(a.len(), b.len());
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(
            (x.scene_id, x.im_id, x.obj_id),
            (y.scene_id, y.im_id, y.obj_id)
        );
        assert!((x.score - y.score).abs() < 1e-6, "{} {}", x.score, y.score);
        assert!(x.pose.translation_error_m(&y.pose) < 1e-6);
        // A batch of frames and one frame at a time sum in another order.
        assert!(x.pose.rotation_error_deg(&y.pose) < 0.01, "{x:?}\n{y:?}");
    }
}

/// `posekit eval` of `results` against split `split` of `data`, with the
/// results file's name taken out.
pub fn eval_split(data: &Path, split: &str, results: &Path) -> String {
    ok(&[
        "eval",
        "--data",
        s(data),
        "--split",
        split,
        "--results",
        s(results),
    ])
    .replace(s(results), "RESULTS")
}

/// One picture per frame, each the frame's size; around the projected
/// centre of every estimate in front of the camera and inside the image
/// the picture is drawn on (the axes start there), and a frame without
/// such an estimate is left as it was. And a contact sheet.
pub fn overlays_show_the_estimates(frames: &Path, pictures: &Path, results: &Path) {
    let rows = posekit_data::bop::read_results_csv(results).unwrap();
    let cameras: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(frames.parent().unwrap().join("camera.json")).unwrap(),
    )
    .unwrap();
    let mut shown = 0;
    for f in std::fs::read_dir(frames).unwrap() {
        let f = f.unwrap().path();
        let frame = image::open(&f).unwrap().to_rgb8();
        let picture = image::open(pictures.join(f.file_name().unwrap()))
            .unwrap()
            .to_rgb8();
        assert_eq!(picture.dimensions(), frame.dimensions());
        let (w, h) = (frame.width() as i64, frame.height() as i64);
        let im: u32 = f.file_stem().unwrap().to_str().unwrap().parse().unwrap();
        let k: Vec<f64> = cameras[im.to_string()]["cam_K"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        let mut visible = 0;
        for r in rows.iter().filter(|r| r.im_id == im) {
            let t = r.pose.translation;
            let (u, v) = (k[0] * t.x / t.z + k[2], k[4] * t.y / t.z + k[5]);
            if !(0.05..10.0).contains(&t.z) || u < 0.0 || v < 0.0 || u >= w as f64 || v >= h as f64
            {
                continue;
            }
            visible += 1;
            let changed = (-20..=20)
                .flat_map(|dy| (-20..=20).map(move |dx| (u as i64 + dx, v as i64 + dy)))
                .filter(|&(x, y)| x >= 0 && y >= 0 && x < w && y < h)
                .filter(|&(x, y)| {
                    frame.get_pixel(x as u32, y as u32) != picture.get_pixel(x as u32, y as u32)
                })
                .count();
            assert!(
                changed > 5,
                "image {im}, object {}: {changed} pixels drawn around ({u:.0}, {v:.0})",
                r.obj_id
            );
        }
        if visible == 0 && rows.iter().all(|r| r.im_id != im) {
            assert!(frame == picture, "image {im}: drawn on, with nothing found");
        }
        shown += visible;
    }
    assert!(
        shown > 0,
        "no estimate in front of the camera: nothing checked"
    );
    assert!(pictures.join("contact_sheet.png").is_file());
}

/// `posekit estimate`'s one-line errors on inputs it cannot use, with the
/// segmentation and pose runs `seg` and `pose` (both need depth) and the
/// stripped frames `frames`; scratch files go to `dir`.
pub fn estimate_refuses_what_it_cannot_use(
    seg: &Path,
    pose: &Path,
    frames: &[PathBuf; 3],
    dir: &Path,
) {
    let out = dir.join("refused.csv");
    let base = |images: &Path, depth: Option<&Path>, camera: &Path| {
        let mut args = vec![
            "estimate".to_string(),
            "--run".into(),
            s(seg).into(),
            "--run".into(),
            s(pose).into(),
            "--images".into(),
            s(images).into(),
            "--camera".into(),
            s(camera).into(),
            "--out".into(),
            s(&out).into(),
        ];
        if let Some(d) = depth {
            args.extend(["--depth".into(), s(d).into()]);
        }
        args
    };
    let refused = |args: Vec<String>, needle: &str| {
        fails_with(&args.iter().map(String::as_str).collect::<Vec<_>>(), needle)
    };
    // Depth is needed and not given.
    refused(
        base(&frames[0], None, &frames[2]),
        "--depth: the three-stream-seg and three-stream-pose runs need depth images",
    );
    // An 8-bit depth image.
    let depth8 = dir.join("depth8");
    std::fs::create_dir_all(&depth8).unwrap();
    for f in std::fs::read_dir(&frames[1]).unwrap() {
        let f = f.unwrap();
        image::GrayImage::new(640, 480)
            .save(depth8.join(f.file_name()))
            .unwrap();
    }
    refused(
        base(&frames[0], Some(&depth8), &frames[2]),
        "expected a 16-bit single-channel depth image",
    );
    // A camera for frames of another size.
    let camera = dir.join("small_camera.json");
    std::fs::write(
        &camera,
        r#"{"fx": 500, "fy": 500, "cx": 160, "cy": 120, "width": 320, "height": 240, "depth_scale": 0.1}"#,
    )
    .unwrap();
    refused(
        base(&frames[0], Some(&frames[1]), &camera),
        "640×480 pixels, and the camera's images are 320×240",
    );
    // Models without one of the objects the pose run estimates.
    let models = dir.join("few_models");
    std::fs::create_dir_all(&models).unwrap();
    std::fs::write(
        models.join("models_info.json"),
        r#"{"1": {"diameter": 100, "min_x": -50, "min_y": -50, "min_z": -50, "size_x": 100, "size_y": 100, "size_z": 100}}"#,
    )
    .unwrap();
    let mut args = base(&frames[0], Some(&frames[1]), &frames[2]);
    args.extend(["--models".into(), s(&models).into()]);
    refused(
        args,
        "no model of object 2, 3, 4, 5, 6, 7 that the pose run estimates",
    );
    // Two pose runs, or a mask-based pose run alone.
    let mut args = base(&frames[0], Some(&frames[1]), &frames[2]);
    args.extend(["--run".into(), s(pose).into()]);
    refused(args, "a second pose run");
    refused(
        vec![
            "estimate".into(),
            "--run".into(),
            s(pose).into(),
            "--images".into(),
            s(&frames[0]).into(),
            "--depth".into(),
            s(&frames[1]).into(),
            "--camera".into(),
            s(&frames[2]).into(),
            "--out".into(),
            s(&out).into(),
        ],
        "a three-stream-pose run estimates from masks: add a segmentation run",
    );
}
