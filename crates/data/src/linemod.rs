//! LINEMOD as distributed by DenseFusion's preprocessing
//! (`Linemod_preprocessed`; Hinterstoisser et al., ACCV 2012; reader logic
//! after DenseFusion `datasets/linemod/dataset.py`), read, and converted to
//! BOP. Field-by-field documentation: `datasets-spec/linemod.md`; object
//! names and symmetry flags are data in `datasets-spec/linemod.json`.
//!
//! ```text
//! data/OBJ/gt.yml          {frame: [{cam_R_m2c (row-major), cam_t_m2c (mm), obj_bb [x, y, w, h], obj_id}]}
//! data/OBJ/info.yml        {frame: {cam_K (row-major), depth_scale}}
//! data/OBJ/rgb/FRAME.png   colour (FRAME = 4 digits)
//! data/OBJ/depth/FRAME.png 16-bit depth, mm · depth_scale
//! data/OBJ/mask/FRAME.png  mask of object OBJ (non-zero = object)
//! data/OBJ/train.txt, test.txt   frame indices
//! models/obj_OBJ.ply, models_info.yml   meshes and diameters in mm
//! ```

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Vector3};
use posekit_geometry::{DepthScale, Intrinsics, LengthUnit, Pose};
use serde::Deserialize;

use crate::bop::{BopWriter, Frame, Instance, ModelInfo, ModelsInfo};
use crate::error::{DatasetError, Result, read_text};
use crate::image_io::{check_frame_size, read_depth, read_mask, read_rgb};
use crate::ply::read_ply;

/// `datasets-spec/linemod.json`, compiled in.
pub const LINEMOD_SPEC_JSON: &str = include_str!("../../../datasets-spec/linemod.json");

/// One object of the LINEMOD spec.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct LinemodObject {
    /// Object id (folder `data/OBJ`, `obj_id`).
    pub id: u32,
    /// Name.
    pub name: String,
    /// Whether ADD-S applies (eggbox, glue).
    pub symmetric: bool,
}

/// The dataset facts of `datasets-spec/linemod.json`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
pub struct LinemodSpec {
    /// The 13 evaluated objects.
    pub objects: Vec<LinemodObject>,
}

impl LinemodSpec {
    /// The compiled-in spec.
    pub fn builtin() -> Result<Self> {
        serde_json::from_str(LINEMOD_SPEC_JSON).map_err(|e| {
            DatasetError::format("datasets-spec/linemod.json", format!("invalid spec: {e}"))
        })
    }
}

#[derive(Debug, Clone, Deserialize)]
#[allow(non_snake_case)]
struct GtEntry {
    cam_R_m2c: Vec<f64>,
    cam_t_m2c: Vec<f64>,
    #[serde(default)]
    obj_bb: Vec<f64>,
    obj_id: u32,
}

#[derive(Debug, Clone, Deserialize)]
#[allow(non_snake_case)]
struct InfoEntry {
    cam_K: Vec<f64>,
    #[serde(default = "one")]
    depth_scale: f64,
}

fn one() -> f64 {
    1.0
}

#[derive(Debug, Clone, Deserialize)]
struct YmlModelInfo {
    diameter: f64,
    min_x: f64,
    min_y: f64,
    min_z: f64,
    size_x: f64,
    size_y: f64,
    size_z: f64,
}

fn read_yaml<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    serde_yaml_ng::from_str(&read_text(path)?)
        .map_err(|e| DatasetError::format(path, format!("invalid YAML: {e}")))
}

/// One object folder of `Linemod_preprocessed/data`.
#[derive(Debug, Clone)]
pub struct LinemodSequence {
    /// The object id.
    pub obj_id: u32,
    dir: PathBuf,
    gt: BTreeMap<u32, Vec<GtEntry>>,
    info: BTreeMap<u32, InfoEntry>,
}

impl LinemodSequence {
    /// Opens `ROOT/data/OBJ` (two-digit folder name).
    pub fn open(root: &Path, obj_id: u32) -> Result<Self> {
        let dir = root.join("data").join(format!("{obj_id:02}"));
        let gt = read_yaml(&dir.join("gt.yml"))?;
        let info = read_yaml(&dir.join("info.yml"))?;
        Ok(Self {
            obj_id,
            dir,
            gt,
            info,
        })
    }

    /// Frame indices of `train.txt` or `test.txt` (`split` = "train" / "test"),
    /// or every annotated frame for any other value.
    pub fn frames(&self, split: &str) -> Result<Vec<u32>> {
        let list = self.dir.join(format!("{split}.txt"));
        if !list.exists() {
            return Ok(self.gt.keys().copied().collect());
        }
        read_text(&list)?
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty())
            .map(|l| {
                l.parse::<u32>()
                    .map_err(|_| DatasetError::format(&list, format!("'{l}' is not a frame index")))
            })
            .collect()
    }

    /// Loads a frame: the sequence's object with its mask, and the other
    /// annotated objects (benchvise's frames list several) without masks.
    pub fn load_frame(&self, index: u32) -> Result<Frame> {
        let gt_path = self.dir.join("gt.yml");
        let info_path = self.dir.join("info.yml");
        let info = self
            .info
            .get(&index)
            .ok_or_else(|| DatasetError::missing(&info_path, format!("frame {index}")))?;
        if info.cam_K.len() != 9 {
            return Err(DatasetError::format(
                &info_path,
                format!(
                    "frame {index}: cam_K has {} values, expected 9",
                    info.cam_K.len()
                ),
            ));
        }
        let intrinsics = Intrinsics::from_matrix(&Matrix3::from_row_slice(&info.cam_K))
            .map_err(|e| DatasetError::geometry(&info_path, e))?;
        let depth_scale = DepthScale::from_bop_depth_scale(info.depth_scale)
            .map_err(|e| DatasetError::geometry(&info_path, e))?;
        let entries = self
            .gt
            .get(&index)
            .ok_or_else(|| DatasetError::missing(&gt_path, format!("frame {index}")))?;
        let rgb = read_rgb(&self.dir.join(format!("rgb/{index:04}.png")))?;
        let depth_path = self.dir.join(format!("depth/{index:04}.png"));
        let depth = read_depth(&depth_path)?;
        let colour = (rgb.width() as usize, rgb.height() as usize);
        check_frame_size(&depth_path, "depth", (depth.width, depth.height), colour)?;
        let mask_path = self.dir.join(format!("mask/{index:04}.png"));
        let mut instances = Vec::new();
        for (k, e) in entries.iter().enumerate() {
            if e.cam_R_m2c.len() != 9 || e.cam_t_m2c.len() != 3 {
                return Err(DatasetError::format(
                    &gt_path,
                    format!("frame {index}, entry {k}: cam_R_m2c needs 9 and cam_t_m2c 3 values"),
                ));
            }
            let pose = Pose::from_rotation_translation_in(
                &Matrix3::from_row_slice(&e.cam_R_m2c),
                &Vector3::from_row_slice(&e.cam_t_m2c),
                LengthUnit::Millimetre,
            )
            .map_err(|err| {
                DatasetError::format(&gt_path, format!("frame {index}, entry {k}: {err}"))
            })?;
            let mask = if e.obj_id == self.obj_id {
                let m = read_mask(&mask_path)?;
                check_frame_size(&mask_path, "mask", (m.width, m.height), colour)?;
                Some(m)
            } else {
                None
            };
            instances.push(Instance {
                obj_id: e.obj_id,
                pose,
                mask: None,
                mask_visib: mask,
                info: None,
            });
        }
        if !instances.iter().any(|i| i.obj_id == self.obj_id) {
            return Err(DatasetError::format(
                &gt_path,
                format!("frame {index} has no entry for object {}", self.obj_id),
            ));
        }
        Ok(Frame {
            scene_id: self.obj_id,
            im_id: index,
            rgb,
            depth,
            depth_scale,
            intrinsics,
            instances,
        })
    }

    /// The DenseFusion `obj_bb` of the sequence's object, `[x, y, w, h]`.
    pub fn object_box(&self, index: u32) -> Option<[f64; 4]> {
        let e = self
            .gt
            .get(&index)?
            .iter()
            .find(|e| e.obj_id == self.obj_id)?;
        (e.obj_bb.len() == 4).then(|| [e.obj_bb[0], e.obj_bb[1], e.obj_bb[2], e.obj_bb[3]])
    }
}

/// Reads `models/models_info.yml` into BOP's form, with the symmetry flags
/// of `datasets-spec/linemod.json`.
pub fn read_models_info(root: &Path) -> Result<ModelsInfo> {
    let path = root.join("models/models_info.yml");
    let raw: BTreeMap<u32, YmlModelInfo> = read_yaml(&path)?;
    let spec = LinemodSpec::builtin()?;
    let mut out = ModelsInfo::new();
    for (id, m) in raw {
        if !(m.diameter.is_finite() && m.diameter > 0.0) {
            return Err(DatasetError::format(
                &path,
                format!("object {id}: diameter {} is not positive", m.diameter),
            ));
        }
        let symmetric = spec
            .objects
            .iter()
            .find(|o| o.id == id)
            .map(|o| o.symmetric);
        out.insert(
            id,
            ModelInfo {
                diameter: m.diameter,
                min_x: m.min_x,
                min_y: m.min_y,
                min_z: m.min_z,
                size_x: m.size_x,
                size_y: m.size_y,
                size_z: m.size_z,
                symmetries_discrete: Vec::new(),
                symmetries_continuous: Vec::new(),
                symmetric: Some(symmetric.unwrap_or(false)),
            },
        );
    }
    Ok(out)
}

/// Converts the given object sequences (all frames of `split`) to BOP: one
/// BOP scene per object (scene id = object id), meshes and models_info
/// copied.
///
/// **NOTE:** the DenseFusion preprocessing keeps only the sequence object's
/// mask, as a visible mask; `mask/` and `scene_gt_info.json` are not written.
pub fn convert_to_bop(
    root: &Path,
    objects: &[u32],
    split: &str,
    out: &Path,
    out_split: &str,
) -> Result<()> {
    let writer = BopWriter::new(out);
    let info = read_models_info(root)?;
    for (&id, _) in info.iter() {
        let mesh = read_ply(&root.join(format!("models/obj_{id:02}.ply")))?;
        writer.write_model(id, &mesh)?;
    }
    writer.write_models_info(&info)?;
    for &obj in objects {
        let seq = LinemodSequence::open(root, obj)?;
        let mut sw = writer.scene(out_split, obj);
        for index in seq.frames(split)? {
            let frame = seq.load_frame(index)?;
            if let Some(inst) = frame
                .instances
                .iter()
                .find(|i| !info.contains_key(&i.obj_id))
            {
                return Err(DatasetError::UnknownObject {
                    path: root.join(format!("data/{obj:02}/gt.yml")),
                    obj_id: inst.obj_id,
                });
            }
            sw.add_frame(&frame)?;
        }
        sw.finish()?;
    }
    Ok(())
}
