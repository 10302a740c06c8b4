//! Users' own objects for the generator: the meshes of a BOP `models/`
//! folder, as BOP ships them (PLY in millimetres, with vertex colours or a
//! texture image and per-vertex texture coordinates), with the symmetries
//! their `models_info.json` declares.

use std::path::{Path, PathBuf};

use posekit_geometry::LengthUnit;

use super::meshes::{ProceduralObject, Symmetry};
use crate::bop::read_models_info;
use crate::error::{DatasetError, Result};
use crate::image_io::read_rgb;
use crate::ply::read_ply;

/// The objects of the BOP models folder `dir` (or of `dir/models` when
/// `dir` is a dataset root): every `obj_NNNNNN.ply`, in id order, named by
/// its file stem. The generator numbers them 1, 2, … in that order. Each
/// object's symmetries are read from the folder's `models_info.json` when
/// it has one (unchanged in the dataset written); the diameters are always
/// measured from the meshes.
///
/// # Errors
/// A folder without meshes; a mesh that cannot be read, has no faces or a
/// non-finite vertex, or whose size says it is not in millimetres; a
/// texture image (`comment TextureFile NAME`, beside the mesh) that is
/// missing, or without per-vertex texture coordinates (per-face
/// `texcoord` ones are not read); a `models_info.json` that cannot be read or whose
/// diameter disagrees with the mesh.
pub fn load_bop_models(dir: &Path) -> Result<Vec<ProceduralObject>> {
    let dir = if dir.join("models").is_dir() {
        dir.join("models")
    } else {
        dir.to_path_buf()
    };
    let listing = std::fs::read_dir(&dir).map_err(|source| DatasetError::Io {
        path: dir.clone(),
        source,
    })?;
    let mut files: Vec<(u32, PathBuf)> = listing
        .filter_map(|entry| {
            let path = entry.ok()?.path();
            let stem = path.file_stem()?.to_str()?;
            let id = stem.strip_prefix("obj_")?.parse().ok()?;
            path.extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("ply"))
                .then_some((id, path))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DatasetError::missing(&dir, "obj_NNNNNN.ply meshes"));
    }
    let info_path = dir.join("models_info.json");
    let info = if info_path.is_file() {
        Some(read_models_info(&info_path)?)
    } else {
        None
    };
    files
        .into_iter()
        .map(|(id, path)| {
            let bad = |reason: String| DatasetError::format(&path, reason);
            let mesh = read_ply(&path)?;
            let image = match &mesh.texture_file {
                None => None,
                Some(name) => {
                    if mesh.uvs.is_none() {
                        return Err(bad(format!(
                            "names the texture {name} but its vertices have no texture_u and \
                             texture_v (per-face texcoord is not rendered: MeshLab converts \
                             wedge to vertex texture coordinates)"
                        )));
                    }
                    let file = path.parent().unwrap_or(Path::new(".")).join(name);
                    if !file.is_file() {
                        return Err(bad(format!(
                            "its texture {} is missing: put it beside the mesh",
                            file.display()
                        )));
                    }
                    Some(std::sync::Arc::new(read_rgb(&file)?))
                }
            };
            if mesh.faces.is_empty() {
                return Err(bad(
                    "no faces: the generator renders triangle meshes, not point clouds".into(),
                ));
            }
            let diameter_mm = posekit_geometry::points::diameter(&mesh.positions)
                .map_err(|e| bad(e.to_string()))?;
            if !(5.0..=5000.0).contains(&diameter_mm) {
                return Err(bad(format!(
                    "{diameter_mm} units across: BOP models are in millimetres \
                     (5 mm to 5 m); {}",
                    if diameter_mm < 5.0 {
                        "is it in metres? scale it by 1000"
                    } else {
                        "is it in micrometres? scale it by 0.001"
                    }
                )));
            }
            let name = path
                .file_stem()
                .and_then(|s| s.to_str())
                .unwrap_or("object")
                .to_string();
            let mut object = ProceduralObject::from_mesh(&name, &mesh, LengthUnit::Millimetre);
            if image.is_some() {
                // The texture carries the colour: white vertices under it
                // unless the file gives them their own.
                if mesh.colors.is_none() {
                    object.mesh.colors = Some(vec![[255; 3]; mesh.positions.len()]);
                }
                object.image = image;
            }
            if let Some(entry) = info.as_ref().and_then(|i| i.get(&id)) {
                if (entry.diameter - diameter_mm).abs() > 0.1 * diameter_mm {
                    return Err(DatasetError::format(
                        &info_path,
                        format!(
                            "object {id}: diameter {} mm, but {} measures {diameter_mm:.1}: \
                             a mesh or models_info.json in another unit?",
                            entry.diameter,
                            path.display()
                        ),
                    ));
                }
                if !entry.symmetries_discrete.is_empty() || !entry.symmetries_continuous.is_empty()
                {
                    object.symmetry = Symmetry::Bop {
                        discrete: entry.symmetries_discrete.clone(),
                        continuous: entry.symmetries_continuous.clone(),
                    };
                }
            }
            Ok(object)
        })
        .collect()
}
