//! YCB-Video in its native layout (Xiang et al., PoseCNN, RSS 2018,
//! <https://rse-lab.cs.washington.edu/projects/posecnn/>), read, and
//! converted to BOP. Field-by-field documentation: `datasets-spec/ycbv.md`;
//! class names, symmetry flags, cameras and `factor_depth` are data in
//! `datasets-spec/ycbv.json`.
//!
//! ```text
//! data/SCENE/FRAME-color.png   8-bit RGB
//! data/SCENE/FRAME-depth.png   16-bit, metres = value / factor_depth
//! data/SCENE/FRAME-label.png   8-bit class id per pixel (0 = background)
//! data/SCENE/FRAME-meta.mat    MAT-file v5 (read by [`crate::mat`]): cls_indexes, poses (3×4×n), intrinsic_matrix, factor_depth, center
//! models/CLASS/points.xyz      2621 "x y z" lines, metres
//! image_sets/*.txt             "SCENE/FRAME" per line
//! ```

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point3, Vector3};
use posekit_geometry::{DepthScale, Intrinsics, LengthUnit, Pose};
use serde::Deserialize;

use crate::bop::{BopWriter, Frame, Instance, ModelInfo, ModelsInfo};
use crate::error::{DatasetError, Result, read_bytes, read_text};
use crate::image_io::{
    DepthImage, Mask, RgbImage, check_frame_size, read_depth, read_labels, read_rgb,
};
use crate::ply::Mesh;

/// `datasets-spec/ycbv.json`, compiled in.
pub const YCBV_SPEC_JSON: &str = include_str!("../../../datasets-spec/ycbv.json");

/// One class of the YCB-Video spec.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct YcbClass {
    /// 1-based class id (label value, `cls_indexes` entry, BOP obj_id).
    pub id: u32,
    /// Folder name under `models/`.
    pub name: String,
    /// Whether ADD-S applies (PoseCNN's symmetric set).
    pub symmetric: bool,
}

/// The dataset facts of `datasets-spec/ycbv.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct YcbSpec {
    /// Raw depth per metre.
    pub factor_depth: f64,
    /// The 21 classes in id order.
    pub classes: Vec<YcbClass>,
}

impl YcbSpec {
    /// The compiled-in spec.
    pub fn builtin() -> Result<Self> {
        serde_json::from_str(YCBV_SPEC_JSON).map_err(|e| {
            DatasetError::format("datasets-spec/ycbv.json", format!("invalid spec: {e}"))
        })
    }

    /// The class with this id.
    pub fn class(&self, id: u32) -> Option<&YcbClass> {
        self.classes.iter().find(|c| c.id == id)
    }
}

/// The contents of a `-meta.mat` file that posekit uses.
#[derive(Debug, Clone, PartialEq)]
pub struct YcbMeta {
    /// Class ids (1-based) of the annotated instances.
    pub class_ids: Vec<u32>,
    /// Object→camera poses (metres), one per class id.
    pub poses: Vec<Pose>,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Raw depth per metre (10000).
    pub factor_depth: f64,
    /// Projected object centres `(x, y)`, pixels, one per class id.
    pub centers: Vec<[f64; 2]>,
}

/// Parses a YCB-Video `-meta.mat` (MAT-file level 5, compressed elements
/// included). Fails on missing variables, wrong shapes, non-finite values
/// and poses that are not rigid.
pub fn parse_meta(bytes: &[u8], path: &Path) -> Result<YcbMeta> {
    let mat = crate::mat::parse_mat(bytes)
        .map_err(|r| DatasetError::format(path, format!("not a readable MAT-file: {r}")))?;
    let get = |name: &str| -> Result<(Vec<usize>, Vec<f64>)> {
        let a = mat
            .get(name)
            .ok_or_else(|| DatasetError::missing(path, format!("variable {name}")))?;
        if let Some(i) = a.values.iter().position(|x| !x.is_finite()) {
            return Err(DatasetError::format(
                path,
                format!("{name}[{i}] is not finite"),
            ));
        }
        Ok((a.dims.clone(), a.values.clone()))
    };
    let (_, cls) = get("cls_indexes")?;
    let class_ids: Vec<u32> = cls
        .iter()
        .map(|&c| {
            if c >= 1.0 && c.fract() == 0.0 && c <= 255.0 {
                Ok(c as u32)
            } else {
                Err(DatasetError::format(
                    path,
                    format!("cls_indexes holds {c}, not a class id"),
                ))
            }
        })
        .collect::<Result<_>>()?;
    let n = class_ids.len();
    let (psize, poses_raw) = get("poses")?;
    // MATLAB stores 3 × 4 × n column-major: element (r, c, k) at r + 3c + 12k.
    let shape_ok =
        psize.first() == Some(&3) && psize.get(1) == Some(&4) && poses_raw.len() == 12 * n;
    if !shape_ok {
        return Err(DatasetError::format(
            path,
            format!("poses has shape {psize:?}, expected [3, 4, {n}] for {n} classes"),
        ));
    }
    let poses = (0..n)
        .map(|k| {
            let at = |r: usize, c: usize| poses_raw[r + 3 * c + 12 * k];
            let rot = Matrix3::from_fn(at);
            Pose::from_rotation_translation_in(
                &rot,
                &Vector3::new(at(0, 3), at(1, 3), at(2, 3)),
                LengthUnit::Metre,
            )
            .map_err(|e| DatasetError::format(path, format!("pose {k}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    let (ksize, k) = get("intrinsic_matrix")?;
    if ksize != [3, 3] {
        return Err(DatasetError::format(
            path,
            format!("intrinsic_matrix has shape {ksize:?}, expected [3, 3]"),
        ));
    }
    let kmat = Matrix3::from_column_slice(&k);
    let intrinsics = Intrinsics::from_matrix(&kmat).map_err(|e| DatasetError::geometry(path, e))?;
    let (_, fd) = get("factor_depth")?;
    let factor_depth = *fd
        .first()
        .ok_or_else(|| DatasetError::missing(path, "factor_depth value"))?;
    if factor_depth <= 0.0 {
        return Err(DatasetError::format(
            path,
            format!("factor_depth is {factor_depth}"),
        ));
    }
    let centers = match mat.get("center") {
        None => Vec::new(),
        Some(_) => {
            let (csize, c) = get("center")?;
            if c.len() != 2 * n {
                return Err(DatasetError::format(
                    path,
                    format!("center has shape {csize:?}, expected [{n}, 2]"),
                ));
            }
            // n × 2 column-major: (k, j) at k + n·j.
            (0..n).map(|k| [c[k], c[k + n]]).collect()
        }
    };
    Ok(YcbMeta {
        class_ids,
        poses,
        intrinsics,
        factor_depth,
        centers,
    })
}

/// Reads a `-meta.mat` file.
pub fn read_meta(path: &Path) -> Result<YcbMeta> {
    parse_meta(&read_bytes(path)?, path)
}

/// One native YCB-Video frame.
#[derive(Debug, Clone, PartialEq)]
pub struct YcbFrame {
    /// The path prefix (`…/data/0000/000001`).
    pub prefix: PathBuf,
    /// Colour.
    pub rgb: RgbImage,
    /// Raw depth.
    pub depth: DepthImage,
    /// Per-pixel class ids, row-major.
    pub labels: Vec<u8>,
    /// The meta file.
    pub meta: YcbMeta,
}

impl YcbFrame {
    /// Reads `PREFIX-color.png`, `-depth.png`, `-label.png` and `-meta.mat`,
    /// checking that the images agree in size.
    pub fn read(prefix: impl AsRef<Path>) -> Result<Self> {
        let prefix = prefix.as_ref().to_path_buf();
        let file = |suffix: &str| {
            let mut s = prefix.clone().into_os_string();
            s.push(suffix);
            PathBuf::from(s)
        };
        let rgb = read_rgb(&file("-color.png"))?;
        let depth_path = file("-depth.png");
        let depth = read_depth(&depth_path)?;
        let label_path = file("-label.png");
        let (lw, lh, labels) = read_labels(&label_path)?;
        let colour = (rgb.width() as usize, rgb.height() as usize);
        check_frame_size(&depth_path, "depth", (depth.width, depth.height), colour)?;
        check_frame_size(&label_path, "label image", (lw, lh), colour)?;
        let meta = read_meta(&file("-meta.mat"))?;
        Ok(Self {
            prefix,
            rgb,
            depth,
            labels,
            meta,
        })
    }

    /// The visible mask of a class (label == id).
    pub fn mask(&self, class_id: u32) -> Mask {
        Mask {
            width: self.depth.width,
            height: self.depth.height,
            data: self.labels.iter().map(|&l| l as u32 == class_id).collect(),
        }
    }

    /// Raw depth → metres.
    pub fn depth_scale(&self) -> Result<DepthScale> {
        DepthScale::from_factor_depth(self.meta.factor_depth)
            .map_err(|e| DatasetError::geometry(&self.prefix, e))
    }

    /// The frame in posekit's common form (visible masks from the labels,
    /// no full masks, no `scene_gt_info`).
    pub fn to_frame(&self, scene_id: u32, im_id: u32) -> Result<Frame> {
        let instances = self
            .meta
            .class_ids
            .iter()
            .zip(&self.meta.poses)
            .map(|(&obj_id, pose)| Instance {
                obj_id,
                pose: *pose,
                mask: None,
                mask_visib: Some(self.mask(obj_id)),
                info: None,
            })
            .collect();
        Ok(Frame {
            scene_id,
            im_id,
            rgb: self.rgb.clone(),
            depth: self.depth.clone(),
            depth_scale: self.depth_scale()?,
            intrinsics: self.meta.intrinsics,
            instances,
        })
    }
}

/// Reads `models/CLASS/points.xyz` (metres).
pub fn read_points_xyz(path: &Path) -> Result<Vec<Point3<f64>>> {
    let text = read_text(path)?;
    let mut points = Vec::new();
    for (i, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let v: Vec<f64> = line
            .split_whitespace()
            .map(|t| {
                t.parse::<f64>().map_err(|_| {
                    DatasetError::format(path, format!("line {}: '{t}' is not a number", i + 1))
                })
            })
            .collect::<Result<_>>()?;
        if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
            return Err(DatasetError::format(
                path,
                format!("line {}: expected three finite numbers", i + 1),
            ));
        }
        points.push(Point3::new(v[0], v[1], v[2]));
    }
    if points.is_empty() {
        return Err(DatasetError::format(path, "no points"));
    }
    Ok(points)
}

/// Reads an image-set list (`SCENE/FRAME` per line, blank lines skipped).
pub fn read_image_set(path: &Path) -> Result<Vec<String>> {
    Ok(read_text(path)?
        .lines()
        .map(str::trim)
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect())
}

/// Converts native YCB-Video frames to a BOP dataset: the models as
/// point-cloud PLYs in mm with `models_info.json` (diameters computed from
/// the points), and each frame as `SPLIT/SCENE/…` with visible masks from
/// the label map. `frames` are `(scene_id, im_id, prefix)`.
///
/// **NOTE:** native YCB-Video has neither full (unoccluded) masks nor
/// symmetry transforms: `mask/` is not written, and the symmetric classes
/// of `datasets-spec/ycbv.json` carry posekit's explicit `"symmetric": true`
/// in `models_info.json` instead of invented transforms.
pub fn convert_to_bop(
    models_dir: &Path,
    frames: &[(u32, u32, PathBuf)],
    out: &Path,
    split: &str,
) -> Result<()> {
    let spec = YcbSpec::builtin()?;
    let writer = BopWriter::new(out);
    let mut info = ModelsInfo::new();
    for class in &spec.classes {
        let path = models_dir.join(&class.name).join("points.xyz");
        if !path.exists() {
            continue;
        }
        let pts = read_points_xyz(&path)?;
        let mm: Vec<Point3<f64>> = pts.iter().map(|p| p * 1000.0).collect();
        info.insert(
            class.id,
            model_info_of(&mm, class.symmetric).map_err(|e| DatasetError::geometry(&path, e))?,
        );
        writer.write_model(
            class.id,
            &Mesh {
                positions: mm,
                ..Mesh::default()
            },
        )?;
    }
    writer.write_models_info(&info)?;
    let mut scenes: std::collections::BTreeMap<u32, Vec<(u32, &PathBuf)>> = Default::default();
    for (scene, im, prefix) in frames {
        scenes.entry(*scene).or_default().push((*im, prefix));
    }
    for (scene, items) in scenes {
        let mut sw = writer.scene(split, scene);
        for (im, prefix) in items {
            let frame = YcbFrame::read(prefix)?.to_frame(scene, im)?;
            if let Some(inst) = frame
                .instances
                .iter()
                .find(|i| !info.contains_key(&i.obj_id))
            {
                return Err(DatasetError::UnknownObject {
                    path: prefix.clone(),
                    obj_id: inst.obj_id,
                });
            }
            sw.add_frame(&frame)?;
        }
        sw.finish()?;
    }
    Ok(())
}

/// `models_info.json` entry of a point set in mm.
pub(crate) fn model_info_of(
    points_mm: &[Point3<f64>],
    symmetric: bool,
) -> std::result::Result<ModelInfo, posekit_geometry::GeometryError> {
    let bb = posekit_geometry::points::Aabb::from_points(points_mm)?;
    let e = bb.extent();
    Ok(ModelInfo {
        diameter: posekit_geometry::points::diameter(points_mm)?,
        min_x: bb.min.x,
        min_y: bb.min.y,
        min_z: bb.min.z,
        size_x: e.x,
        size_y: e.y,
        size_z: e.z,
        symmetries_discrete: Vec::new(),
        symmetries_continuous: Vec::new(),
        symmetric: Some(symmetric),
    })
}
