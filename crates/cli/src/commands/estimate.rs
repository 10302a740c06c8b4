//! `posekit estimate`: poses for a user's own frames.

use std::collections::BTreeMap;
use std::io::{IsTerminal, Write};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::ValueEnum;
use posekit_data::bop::{BopDataset, BopResult, read_models_info, write_results_csv};
use posekit_data::image_io::{find_image, is_image_path, read_depth, read_rgb};
use posekit_data::ply::read_ply;
use posekit_geometry::{DepthScale, Intrinsics};
use posekit_pipeline::estimate::{Estimator, Network, UserFrame, parse_run, write_network};
use posekit_pipeline::overlay::{OverlayModel, contact_sheet, draw_overlay, save_png};
use serde_json::Value;

use super::{Failure, Message, fail, parse_device};
use crate::out::{say, warn_line};
use crate::{EstimateArgs, Model};

/// Frames drawn on the contact sheet.
const SHEET_FRAMES: usize = 12;

/// Records the network of a run `posekit train` just wrote, so that
/// `posekit estimate --run DIR` knows it.
pub fn record_network(model: Model, run: &Path) -> Result<(), Failure> {
    let name = model
        .to_possible_value()
        .map(|v| v.get_name().to_string())
        .unwrap_or_default();
    let network = Network::from_name(&name)
        .ok_or_else(|| Message(format!("{name}: no network of that name")))?;
    Ok(write_network(run, network)?)
}

/// The image files of `path` (a folder, in name order, or one file).
fn image_files(path: &Path, flag: &str) -> Result<Vec<PathBuf>, Failure> {
    if path.is_file() {
        return Ok(vec![path.to_path_buf()]);
    }
    let entries =
        std::fs::read_dir(path).map_err(|e| Message(format!("{flag} {}: {e}", path.display())))?;
    let mut files: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.is_file() && is_image_path(p))
        .collect();
    files.sort();
    if files.is_empty() {
        return fail(format!(
            "{flag} {}: no PNG, JPEG or TIFF image in the folder",
            path.display()
        ));
    }
    Ok(files)
}

/// The camera of each frame: one for all, or one per image id.
enum Camera {
    One {
        intrinsics: Intrinsics,
        size: Option<(u32, u32)>,
        depth_scale_mm: Option<f64>,
    },
    PerImage {
        path: PathBuf,
        cameras: BTreeMap<u32, (Intrinsics, f64)>,
    },
}

impl Camera {
    fn read(path: &Path) -> Result<Camera, Failure> {
        let bad = |reason: String| Message(format!("{}: {reason}", path.display()));
        let text = std::fs::read_to_string(path).map_err(|e| bad(e.to_string()))?;
        let v: Value = serde_json::from_str(text.trim_start_matches('\u{feff}'))
            .map_err(|e| bad(format!("invalid JSON: {e}")))?;
        let number = |o: &Value, k: &str| o.get(k).and_then(Value::as_f64);
        if let (Some(fx), Some(fy), Some(cx), Some(cy)) = (
            number(&v, "fx"),
            number(&v, "fy"),
            number(&v, "cx"),
            number(&v, "cy"),
        ) {
            let size = match (number(&v, "width"), number(&v, "height")) {
                (Some(w), Some(h)) => Some((w as u32, h as u32)),
                _ => None,
            };
            return Ok(Camera::One {
                intrinsics: Intrinsics::new(fx, fy, cx, cy).map_err(|e| bad(e.to_string()))?,
                size,
                depth_scale_mm: number(&v, "depth_scale"),
            });
        }
        let per_image: BTreeMap<u32, posekit_data::bop::SceneCamera> = serde_json::from_value(v)
            .map_err(|e| {
                bad(format!(
                    "neither a camera.json (fx, fy, cx, cy) nor a scene_camera.json (cam_K per \
                     image id): {e}"
                ))
            })?;
        let cameras = per_image
            .into_iter()
            .map(|(id, c)| {
                let k = c
                    .intrinsics()
                    .map_err(|e| bad(format!("image {id}: {e}")))?;
                Ok((id, (k, c.depth_scale)))
            })
            .collect::<Result<_, Message>>()?;
        Ok(Camera::PerImage {
            path: path.to_path_buf(),
            cameras,
        })
    }

    /// The intrinsics and BOP depth scale (mm per unit) of image `im_id`
    /// of size `size`.
    fn of(
        &self,
        im_id: u32,
        size: (u32, u32),
        image: &Path,
        depth_scale: Option<f64>,
    ) -> Result<(Intrinsics, f64), Failure> {
        match self {
            Camera::One {
                intrinsics,
                size: expected,
                depth_scale_mm,
            } => {
                if let Some(e) = expected
                    && *e != size
                {
                    return fail(format!(
                        "{}: {}×{} pixels, and the camera's images are {}×{}",
                        image.display(),
                        size.0,
                        size.1,
                        e.0,
                        e.1
                    ));
                }
                Ok((*intrinsics, depth_scale.or(*depth_scale_mm).unwrap_or(1.0)))
            }
            Camera::PerImage { path, cameras } => {
                let (k, s) = cameras.get(&im_id).ok_or_else(|| {
                    Message(format!(
                        "{}: no camera for image {im_id} ({})",
                        path.display(),
                        image.display()
                    ))
                })?;
                Ok((*k, depth_scale.unwrap_or(*s)))
            }
        }
    }
}

/// The image id of a frame file: its stem as a number, else its place.
fn image_id(path: &Path, index: usize) -> u32 {
    path.file_stem()
        .and_then(|s| s.to_str())
        .and_then(|s| s.parse().ok())
        .unwrap_or(index as u32)
}

/// The depth file beside colour image `rgb` in `depth` (a folder with the
/// same stem, any image extension; or the one file given).
fn depth_file(depth: &Path, rgb: &Path, single: bool) -> Result<PathBuf, Failure> {
    if single {
        return Ok(depth.to_path_buf());
    }
    let stem = rgb.file_stem().unwrap_or_default().to_string_lossy();
    find_image(depth, &stem).ok_or_else(|| {
        Box::new(Message(format!(
            "--depth {}: no depth image {stem}.png for {}",
            depth.display(),
            rgb.display()
        ))) as Failure
    })
}

/// The objects' models for the pictures, by id: the meshes (mm) of the
/// BOP models folder `dir` (or of a dataset root's `models/`), named by the
/// dataset's catalogue where it has one. Every object of `needed` must be
/// there.
fn overlay_models(dir: &Path, needed: &[u32]) -> Result<BTreeMap<u32, OverlayModel>, Failure> {
    let models_dir = if dir.join("models_info.json").is_file() {
        dir.to_path_buf()
    } else if dir.join("models/models_info.json").is_file() {
        dir.join("models")
    } else {
        return fail(format!(
            "--models {}: no models_info.json there or in its models/ folder",
            dir.display()
        ));
    };
    let info = read_models_info(&models_dir.join("models_info.json"))?;
    let missing: Vec<String> = needed
        .iter()
        .filter(|id| !info.contains_key(id))
        .map(u32::to_string)
        .collect();
    if !missing.is_empty() {
        return fail(format!(
            "--models {}: no model of object {} that the pose run estimates",
            dir.display(),
            missing.join(", ")
        ));
    }
    let names = match models_dir.parent() {
        Some(root) if models_dir.file_name().is_some_and(|n| n == "models") => {
            BopDataset::open(root)?
                .catalog()?
                .map(|c| c.names)
                .unwrap_or_default()
        }
        _ => BTreeMap::new(),
    };
    info.keys()
        .map(|&id| {
            let name = names
                .get(&id)
                .cloned()
                .unwrap_or_else(|| format!("obj_{id:06}"));
            let mesh = read_ply(&models_dir.join(format!("obj_{id:06}.ply")))?;
            Ok((id, OverlayModel::from_mm(name, mesh)))
        })
        .collect()
}

pub fn estimate(args: EstimateArgs) -> Result<ExitCode, Failure> {
    let device = parse_device(&args.device)?;
    let camera = match (&args.camera, args.fx, args.fy, args.cx, args.cy) {
        (Some(path), ..) => Camera::read(path)?,
        (None, Some(fx), Some(fy), Some(cx), Some(cy)) => Camera::One {
            intrinsics: Intrinsics::new(fx, fy, cx, cy)
                .map_err(|e| Message(format!("--fx: {e}")))?,
            size: None,
            depth_scale_mm: None,
        },
        _ => {
            return fail("--camera: the camera is missing (a camera file, or --fx --fy --cx --cy)");
        }
    };
    let images = image_files(&args.images, "--images")?;
    let single_depth = args.depth.as_deref().is_some_and(Path::is_file);
    if single_depth && images.len() > 1 {
        return fail("--depth: one depth file for a folder of colour images; give a folder");
    }
    let runs = args
        .runs
        .iter()
        .map(|r| parse_run(r))
        .collect::<Result<Vec<_>, _>>()?;
    let estimator = Estimator::from_named_runs(&runs, &device)?;
    let models = args
        .models
        .as_deref()
        .map(|dir| overlay_models(dir, estimator.object_ids()))
        .transpose()?;
    if args.depth.is_none() && estimator.needs_depth() {
        return fail(format!(
            "--depth: the {} runs need depth images",
            estimator
                .networks()
                .iter()
                .filter(|n| n.needs_depth())
                .map(|n| n.name())
                .collect::<Vec<_>>()
                .join(" and ")
        ));
    }
    if let Some(dir) = &args.overlay {
        std::fs::create_dir_all(dir)
            .map_err(|e| Message(format!("--overlay {}: {e}", dir.display())))?;
    }
    let terminal = std::io::stderr().is_terminal();
    let (mut rows, mut sheet) = (Vec::new(), Vec::new());
    let (mut seg_s, mut pose_s, mut found) = (0.0, 0.0, 0usize);
    let start = Instant::now();
    for (i, path) in images.iter().enumerate() {
        let im_id = image_id(path, i);
        let rgb = read_rgb(path)?;
        let size = (rgb.width(), rgb.height());
        let (intrinsics, scale_mm) = camera.of(im_id, size, path, args.depth_scale)?;
        let depth = match &args.depth {
            Some(d) => Some(read_depth(&depth_file(d, path, single_depth)?)?),
            None => None,
        };
        let frame = UserFrame {
            rgb,
            depth,
            intrinsics,
            depth_scale: DepthScale::from_bop_depth_scale(scale_mm)
                .map_err(|e| Message(format!("--depth-scale: {e}")))?,
        };
        let result = estimator
            .estimate(&frame, im_id, &device)
            .map_err(|e| Message(format!("{}: {e}", path.display())))?;
        seg_s += result.segmentation_s;
        pose_s += result.pose_s;
        found += result.estimates.len();
        let time_s = result.segmentation_s + result.pose_s;
        rows.extend(result.estimates.iter().map(|e| BopResult {
            scene_id: 0,
            im_id,
            obj_id: e.obj_id,
            score: e.score,
            pose: e.pose,
            time_s,
        }));
        if let (Some(dir), Some(models)) = (&args.overlay, &models) {
            let picture = draw_overlay(&frame.rgb, &result.estimates, &intrinsics, models)?;
            let name = path.file_stem().unwrap_or_default().to_string_lossy();
            save_png(&picture, &dir.join(format!("{name}.png")))?;
            if sheet.len() < SHEET_FRAMES {
                sheet.push(picture);
            }
        }
        let line = format!(
            "frame {}/{} {}: {} objects",
            i + 1,
            images.len(),
            path.file_name().unwrap_or_default().to_string_lossy(),
            result.estimates.len()
        );
        if terminal {
            let mut err = std::io::stderr().lock();
            let _ = write!(err, "\r\x1b[2K{line}");
            let _ = err.flush();
        } else {
            warn_line!("{line}");
        }
    }
    if terminal {
        warn_line!("");
    }
    write_results_csv(&rows, &args.out)?;
    if let Some(dir) = &args.overlay {
        save_png(
            &contact_sheet(&sheet, 4, 320),
            &dir.join("contact_sheet.png"),
        )?;
    }
    let n = images.len() as f64;
    let stages = estimator.networks();
    say!(
        "{} frames, {found} objects found; per frame: {}pose ({}) {:.0} ms; {:.1} s in all; \
         results in {}",
        images.len(),
        match stages.first() {
            Some(seg) if stages.len() > 1 =>
                format!("segmentation ({}) {:.0} ms, ", seg.name(), 1e3 * seg_s / n),
            _ => String::new(),
        },
        stages.last().map_or("", |p| p.name()),
        1e3 * pose_s / n,
        start.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_network_the_command_trains_is_a_network_a_run_can_name() {
        for model in Model::value_variants() {
            let name = model.to_possible_value().unwrap().get_name().to_string();
            let network = Network::from_name(&name);
            assert_eq!(network.map(Network::name), Some(name.as_str()));
        }
        assert_eq!(Model::value_variants().len(), Network::ALL.len());
    }
}
