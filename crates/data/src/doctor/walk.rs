//! Walking a dataset: which frames there are, whether their files agree
//! with each other, and the checks on each.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use rand::{SeedableRng, rngs::StdRng};

use super::checks::Place;
use super::{Check, DoctorConfig, DoctorModel, DoctorReport, Status, check_frame};
use crate::bop::{BopDataset, BopScene};
use crate::error::{DatasetError, Result};
use crate::ycbv::{YcbFrame, YcbSpec, read_points_xyz};

/// Picks at most `max` items spread evenly.
fn spread<T: Clone>(items: Vec<T>, max: Option<usize>) -> Vec<T> {
    match max {
        Some(m) if m < items.len() && m > 0 => {
            (0..m).map(|i| items[i * items.len() / m].clone()).collect()
        }
        _ => items,
    }
}

/// Records an unreadable file as a `files` failure (the error names it)
/// and says whether the doctor may go on.
fn file_error(
    report: &mut DoctorReport,
    place: &Place,
    error: &DatasetError,
    config: &DoctorConfig,
) -> bool {
    report.add(place.finding(Check::Files, Status::Fail, None, None, error.to_string()));
    if report.file_errors() >= config.max_errors {
        report.stopped_early = Some(format!(
            "{} files could not be read (`max_errors`); the frames after the last were not checked",
            report.file_errors()
        ));
        return false;
    }
    true
}

/// The `frames` check: a dataset with no frame fails.
fn count_frames(report: &mut DoctorReport, what: &str, nothing: &str) {
    let (status, message) = if report.frames == 0 {
        (Status::Fail, format!("no frame to check: {nothing}"))
    } else {
        (Status::Pass, format!("{} frames {what}", report.frames))
    };
    report.add(Place::default().finding(Check::Frames, status, None, None, message));
}

/// The meshes' evaluation points, and the `files` and `model_diameter`
/// findings for them.
fn bop_models(
    ds: &BopDataset,
    config: &DoctorConfig,
    report: &mut DoctorReport,
) -> BTreeMap<u32, DoctorModel> {
    let mut models = BTreeMap::new();
    let mut rng = StdRng::seed_from_u64(0);
    let info_path = ds.root().join("models/models_info.json");
    for (&obj, info) in ds.models_info() {
        let at = Place::default();
        let model = ds.load_model(obj).and_then(|mesh| {
            let pts: Vec<Point3<f64>> = mesh
                .surface_points(config.surface_spacing_m * 1000.0, 300_000, &mut rng)
                .iter()
                .map(|p| p * 1e-3)
                .collect();
            DoctorModel::new(&pts).map_err(|e| DatasetError::geometry(ds.model_path(obj), e))
        });
        let model = match model {
            Ok(m) => m,
            Err(e) => {
                report.add(at.object_finding(obj, Check::Files, Status::Fail, None, e.to_string()));
                continue;
            }
        };
        let mesh_mm = model.diameter_m() * 1000.0;
        let off = (info.diameter - mesh_mm).abs() / mesh_mm;
        let status = if off > 5.0 * config.diameter_tolerance {
            Status::Fail
        } else if off > config.diameter_tolerance {
            Status::Warn
        } else {
            Status::Pass
        };
        let mut message = format!(
            "{} says {:.1} mm, {} measures {mesh_mm:.1} mm",
            info_path.display(),
            info.diameter,
            ds.model_path(obj).display()
        );
        if status != Status::Pass {
            let ratio = info.diameter / mesh_mm;
            let hint = if (ratio.log10().abs() - 3.0).abs() < 0.05 {
                ": one in metres, the other in millimetres? BOP writes both in millimetres"
            } else {
                ": the wrong mesh, or a diameter from another version of it?"
            };
            message.push_str(&format!(" ({:.1} % apart){hint}", off * 100.0));
        }
        report.add(at.object_finding(obj, Check::ModelDiameter, status, Some(off), message));
        models.insert(obj, model);
    }
    models
}

/// The files of one scene's frames: what `coverage` needs to know about
/// the scene.
struct SceneFiles<'a> {
    scene: &'a BopScene,
    masks: bool,
    visible_masks: bool,
}

impl SceneFiles<'_> {
    /// What image `im` of the scene lacks: its colour and depth images
    /// (`true` when either is missing), then every missing file or record.
    fn missing(&self, im: u32) -> (bool, Vec<String>) {
        let dir = &self.scene.dir;
        let mut missing = Vec::new();
        if self.scene.image_path("rgb", im).is_none() {
            missing.push(format!("rgb/{im:06}.png"));
        }
        if !dir.join(format!("depth/{im:06}.png")).is_file() {
            missing.push(format!("depth/{im:06}.png"));
        }
        let images = !missing.is_empty();
        let instances = self.scene.gt.get(&im).map_or(0, Vec::len);
        for k in 0..instances {
            for (folder, present) in [("mask", self.masks), ("mask_visib", self.visible_masks)] {
                let name = format!("{folder}/{im:06}_{k:06}.png");
                if present && !dir.join(&name).is_file() {
                    missing.push(name);
                }
            }
        }
        if let Some(info) = &self.scene.gt_info {
            match info.get(&im).map(Vec::len) {
                None => missing.push(format!("the scene_gt_info.json entry of image {im}")),
                Some(n) if n != instances => missing.push(format!(
                    "scene_gt_info.json records {n} instances of image {im}, scene_gt.json {instances}"
                )),
                Some(_) => {}
            }
        }
        (images, missing)
    }
}

/// One-line list of at most five items.
fn listed(items: &[String]) -> String {
    let mut s = items.iter().take(5).cloned().collect::<Vec<_>>().join(", ");
    if items.len() > 5 {
        s.push_str(&format!(" and {} more", items.len() - 5));
    }
    s
}

/// The `coverage` findings of one scene, and the images whose colour and
/// depth images are there to load.
fn scene_coverage(split: &str, scene: &BopScene, report: &mut DoctorReport) -> Vec<u32> {
    let at = Place {
        split: Some(split.to_string()),
        scene_id: Some(scene.scene_id),
        im_id: None,
    };
    let files = SceneFiles {
        scene,
        masks: scene.dir.join("mask").is_dir(),
        visible_masks: scene.dir.join("mask_visib").is_dir(),
    };
    let warn = |report: &mut DoctorReport, message: String| {
        report.add(at.finding(Check::Coverage, Status::Warn, None, None, message));
    };
    if scene.gt_info.is_none() {
        warn(
            report,
            "no scene_gt_info.json: `degenerate_box` has no boxes to check".into(),
        );
    }
    if !files.masks && !files.visible_masks {
        warn(
            report,
            "no mask/ or mask_visib/ folder: the mask checks cannot run".into(),
        );
    }
    let ids: BTreeSet<u32> = scene
        .gt
        .keys()
        .chain(scene.camera.keys())
        .copied()
        .collect();
    let mut loadable = Vec::new();
    for im in ids {
        let frame = Place::frame(Some(split), scene.scene_id, im);
        let objects: Vec<u32> = scene
            .gt
            .get(&im)
            .map(|v| v.iter().map(|e| e.obj_id).collect())
            .unwrap_or_default();
        let has_info = scene.gt_info.is_some();
        if !scene.gt.contains_key(&im) {
            report.add(frame.finding(
                Check::Coverage,
                Status::Warn,
                None,
                None,
                format!("scene_camera.json has image {im} but scene_gt.json does not: not checked"),
            ));
            continue;
        }
        if !scene.camera.contains_key(&im) {
            report.add(frame.finding(
                Check::Coverage,
                Status::Fail,
                None,
                None,
                format!(
                    "scene_gt.json has image {im} ({} instances) but scene_camera.json does not",
                    objects.len()
                ),
            ));
            frame.unchecked_frame(&objects, has_info, "no scene_camera.json entry", report);
            continue;
        }
        let (images, missing) = files.missing(im);
        let (status, message) = if missing.is_empty() {
            (
                Status::Pass,
                format!("camera, images and {} instances' files", objects.len()),
            )
        } else {
            (Status::Fail, format!("missing: {}", listed(&missing)))
        };
        report.add(frame.finding(Check::Coverage, status, None, None, message));
        if images {
            frame.unchecked_frame(
                &objects,
                has_info,
                "its colour or depth image is missing (see `coverage`)",
                report,
            );
        } else {
            loadable.push(im);
        }
    }
    loadable
}

/// Checks a BOP dataset (every split and scene). Only a dataset without a
/// readable `models/models_info.json` or root folder is an error; every
/// other problem is a finding.
pub fn doctor_bop(root: &Path, config: &DoctorConfig) -> Result<DoctorReport> {
    let ds = BopDataset::open(root)?;
    let mut report = DoctorReport::new(root, "bop");
    let models = bop_models(&ds, config, &mut report);
    let splits = ds.splits()?;
    let mut frames: Vec<(String, u32, u32)> = Vec::new();
    'splits: for split in &splits {
        let at = Place {
            split: Some(split.clone()),
            ..Place::default()
        };
        let scene_ids = match ds.scene_ids(split) {
            Ok(ids) => ids,
            Err(e) => {
                if !file_error(&mut report, &at, &e, config) {
                    break;
                }
                continue;
            }
        };
        let others = not_scenes(&root.join(split));
        if scene_ids.is_empty() {
            report.add(at.finding(
                Check::Coverage,
                Status::Warn,
                None,
                None,
                if others.is_empty() {
                    format!("{split}/ holds no numbered scene folder: not a split?")
                } else {
                    format!(
                        "{split}/ holds no numbered scene folder, only {}: not checked",
                        listed(&others)
                    )
                },
            ));
        } else if !others.is_empty() {
            report.add(at.finding(
                Check::Coverage,
                Status::Warn,
                None,
                None,
                format!(
                    "not numbered scene folders, not checked: {}",
                    listed(&others)
                ),
            ));
        }
        for scene_id in scene_ids {
            let scene = match ds.scene(split, scene_id) {
                Ok(s) => s,
                Err(e) => {
                    let at = Place {
                        scene_id: Some(scene_id),
                        ..at.clone()
                    };
                    if !file_error(&mut report, &at, &e, config) {
                        break 'splits;
                    }
                    continue;
                }
            };
            for im in scene_coverage(split, &scene, &mut report) {
                frames.push((split.clone(), scene_id, im));
            }
        }
    }
    let mut scene_cache: Option<(String, u32, BopScene)> = None;
    for (split, scene_id, im) in spread(frames, config.max_frames) {
        if report.stopped_early.is_some() {
            break;
        }
        let at = Place::frame(Some(&split), scene_id, im);
        if scene_cache
            .as_ref()
            .is_none_or(|(s, id, _)| *s != split || *id != scene_id)
        {
            // Read once already by the coverage pass.
            scene_cache = ds
                .scene(&split, scene_id)
                .ok()
                .map(|s| (split.clone(), scene_id, s));
        }
        let Some((_, _, scene)) = &scene_cache else {
            continue;
        };
        match scene.load_frame(im) {
            Ok(frame) => check_frame(&frame, Some(&split), &models, config, &mut report),
            Err(e) => {
                let objects: Vec<u32> = scene.gt[&im].iter().map(|e| e.obj_id).collect();
                let has_info = scene.gt_info.is_some();
                if !file_error(&mut report, &at, &e, config) {
                    break;
                }
                at.unchecked_frame(
                    &objects,
                    has_info,
                    "the frame does not load (see `files`)",
                    &mut report,
                );
            }
        }
    }
    count_frames(
        &mut report,
        &format!("in {} splits ({})", splits.len(), splits.join(", ")),
        "no split folder beside models/ holds a numbered scene folder with scene_gt.json",
    );
    Ok(report.finish())
}

/// The sub-folders of a split that are not numbered scenes.
fn not_scenes(split: &Path) -> Vec<String> {
    let Ok(entries) = std::fs::read_dir(split) else {
        return Vec::new();
    };
    let mut out: Vec<String> = entries
        .filter_map(|e| e.ok())
        .filter(|e| e.file_type().is_ok_and(|t| t.is_dir()))
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.parse::<u32>().is_err())
        .collect();
    out.sort();
    out
}

/// Finds the frame prefixes (`…/000001` for `000001-meta.mat`) under a
/// YCB-Video `data/` folder (one level of scene folders, or flat).
pub fn ycbv_frame_prefixes(data_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut dirs = vec![data_dir.to_path_buf()];
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| DatasetError::Io { path: p, source }
    };
    for entry in std::fs::read_dir(data_dir).map_err(io(data_dir))? {
        let entry = entry.map_err(io(data_dir))?;
        if entry.file_type().map_err(io(data_dir))?.is_dir() {
            dirs.push(entry.path());
        }
    }
    for dir in dirs {
        for entry in std::fs::read_dir(&dir).map_err(io(&dir))? {
            let path = entry.map_err(io(&dir))?.path();
            if let Some(stem) = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix("-meta.mat"))
            {
                out.push(dir.join(stem));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Checks a native YCB-Video folder (`data/` and `models/`).
pub fn doctor_ycbv(root: &Path, config: &DoctorConfig) -> Result<DoctorReport> {
    let spec = YcbSpec::builtin()?;
    let mut report = DoctorReport::new(root, "ycbv");
    let mut models = BTreeMap::new();
    for class in &spec.classes {
        let path = root.join("models").join(&class.name).join("points.xyz");
        if !path.exists() {
            continue;
        }
        let model = read_points_xyz(&path)
            .and_then(|pts| DoctorModel::new(&pts).map_err(|e| DatasetError::geometry(&path, e)));
        match model {
            Ok(m) => {
                models.insert(class.id, m);
            }
            Err(e) => {
                if !file_error(&mut report, &Place::default(), &e, config) {
                    return Ok(report.finish());
                }
            }
        }
    }
    let prefixes = spread(ycbv_frame_prefixes(&root.join("data"))?, config.max_frames);
    for (i, prefix) in prefixes.iter().enumerate() {
        let im_id = prefix
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.parse().ok())
            .unwrap_or(i as u32);
        let scene_id = prefix
            .parent()
            .and_then(|p| p.file_name())
            .and_then(|n| n.to_str())
            .and_then(|n| n.parse().ok())
            .unwrap_or(0);
        let at = Place::frame(None, scene_id, im_id);
        match YcbFrame::read(prefix).and_then(|f| f.to_frame(scene_id, im_id)) {
            Ok(frame) => check_frame(&frame, None, &models, config, &mut report),
            Err(e) => {
                if !file_error(&mut report, &at, &e, config) {
                    break;
                }
                at.unchecked_frame(
                    &[],
                    false,
                    "the frame does not load (see `files`)",
                    &mut report,
                );
            }
        }
    }
    count_frames(
        &mut report,
        "under data/",
        "data/ holds no *-meta.mat frame (in scene folders or flat)",
    );
    Ok(report.finish())
}

/// Detects the format of `root` (BOP: `models/models_info.json`; YCB-Video
/// native: `data/` with `*-meta.mat` files) and checks it.
pub fn doctor(root: &Path, config: &DoctorConfig) -> Result<DoctorReport> {
    if !root.is_dir() {
        return Err(DatasetError::Io {
            path: root.to_path_buf(),
            source: std::io::Error::new(
                std::io::ErrorKind::NotFound,
                if root.exists() {
                    "not a folder"
                } else {
                    "no such folder"
                },
            ),
        });
    }
    if root.join("models/models_info.json").exists() {
        doctor_bop(root, config)
    } else if root.join("data").is_dir() && root.join("models").is_dir() {
        doctor_ycbv(root, config)
    } else {
        Err(DatasetError::format(
            root,
            "neither a BOP dataset (models/models_info.json) nor a YCB-Video folder (data/, models/)",
        ))
    }
}
