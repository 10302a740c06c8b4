//! The BOP format (Hodaň et al., <https://bop.felk.cvut.cz/datasets/>, and
//! `bop_toolkit_lib/inout.py`), read and written. Field-by-field
//! documentation with units: `datasets-spec/bop.md`.
//!
//! ```text
//! ROOT/models/models_info.json          {obj_id: ModelInfo}, lengths in mm
//! ROOT/models/obj_OBJID.ply             meshes in mm
//! ROOT/SPLIT/SCENE/scene_camera.json    {im_id: {cam_K, depth_scale, …}}
//! ROOT/SPLIT/SCENE/scene_gt.json        {im_id: [{obj_id, cam_R_m2c, cam_t_m2c (mm)}]}
//! ROOT/SPLIT/SCENE/scene_gt_info.json   {im_id: [{bbox_obj, bbox_visib, px_count_*, visib_fract}]}
//! ROOT/SPLIT/SCENE/rgb/IMID.png|jpg     colour
//! ROOT/SPLIT/SCENE/depth/IMID.png       16-bit depth, mm = value · depth_scale
//! ROOT/SPLIT/SCENE/mask[_visib]/IMID_GTIDX.png
//! ```
//! Ids are zero-padded to six digits. Poses are converted to posekit's
//! metres on reading and back to millimetres on writing.

mod results;
mod writer;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point3, Unit, Vector3};
use posekit_geometry::boxes::BBox;
use posekit_geometry::symmetry::ContinuousSymmetry as GeometrySymmetry;
use posekit_geometry::{DepthScale, Intrinsics, LengthUnit, Pose, Symmetries};
pub use results::{BopResult, parse_results_csv, read_results_csv, write_results_csv};
use serde::{Deserialize, Serialize};
pub use writer::{BopWriter, SceneWriter};

use crate::error::{DatasetError, Result, read_bytes, write_atomic};
use crate::image_io::{
    DepthImage, Mask, RgbImage, check_frame_size, read_depth, read_mask, read_rgb,
};
use crate::ply::{Mesh, read_ply};

/// A continuous symmetry: rotation about `axis` through `offset` (mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ContinuousSymmetry {
    /// Rotation axis (unit vector) in the model frame.
    pub axis: [f64; 3],
    /// A point on the axis, mm.
    pub offset: [f64; 3],
}

/// One entry of `models_info.json`. Lengths in millimetres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelInfo {
    /// Largest distance between two model vertices, mm.
    pub diameter: f64,
    /// Bounding-box minimum x, mm.
    pub min_x: f64,
    /// Bounding-box minimum y, mm.
    pub min_y: f64,
    /// Bounding-box minimum z, mm.
    pub min_z: f64,
    /// Bounding-box extent along x, mm.
    pub size_x: f64,
    /// Bounding-box extent along y, mm.
    pub size_y: f64,
    /// Bounding-box extent along z, mm.
    pub size_z: f64,
    /// Discrete symmetries as row-major 4×4 matrices (translation in mm),
    /// identity excluded.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub symmetries_discrete: Vec<Vec<f64>>,
    /// Continuous symmetries.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub symmetries_continuous: Vec<ContinuousSymmetry>,
    /// posekit extension: an explicit symmetry flag for datasets that know
    /// an object is symmetric but not its symmetry transforms (YCB-Video's
    /// ADD-S classes). BOP tools ignore it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub symmetric: Option<bool>,
}

impl ModelInfo {
    /// Whether ADD-S is used for the object: the explicit `symmetric` flag
    /// if present, otherwise whether any symmetry is listed.
    pub fn is_symmetric(&self) -> bool {
        self.symmetric.unwrap_or(
            !self.symmetries_discrete.is_empty() || !self.symmetries_continuous.is_empty(),
        )
    }

    /// The discrete symmetries as poses (translations converted to metres).
    pub fn discrete_symmetries(&self) -> std::result::Result<Vec<Pose>, String> {
        self.symmetries_discrete
            .iter()
            .enumerate()
            .map(|(i, m)| {
                if m.len() != 16 {
                    return Err(format!(
                        "symmetries_discrete[{i}] has {} values, expected 16",
                        m.len()
                    ));
                }
                let r = Matrix3::new(m[0], m[1], m[2], m[4], m[5], m[6], m[8], m[9], m[10]);
                Pose::from_rotation_translation_in(
                    &r,
                    &Vector3::new(m[3], m[7], m[11]),
                    LengthUnit::Millimetre,
                )
                .map_err(|e| format!("symmetries_discrete[{i}]: {e}"))
            })
            .collect()
    }

    /// Every symmetry in metres, for [`Symmetries::canonical_pose`].
    pub fn symmetries(&self) -> std::result::Result<Symmetries, String> {
        let continuous = self
            .symmetries_continuous
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let axis = Vector3::from(c.axis);
                let axis = Unit::try_new(axis, 1e-9)
                    .ok_or_else(|| format!("symmetries_continuous[{i}] has a zero axis"))?;
                Ok(GeometrySymmetry {
                    axis,
                    offset: Point3::from(Vector3::from(c.offset) * 1e-3),
                })
            })
            .collect::<std::result::Result<_, String>>()?;
        Ok(Symmetries {
            discrete: self.discrete_symmetries()?,
            continuous,
        })
    }

    fn validate(&self, obj_id: u32) -> std::result::Result<(), String> {
        let lengths = [
            self.diameter,
            self.min_x,
            self.min_y,
            self.min_z,
            self.size_x,
            self.size_y,
            self.size_z,
        ];
        if lengths.iter().any(|v| !v.is_finite()) || self.diameter <= 0.0 {
            return Err(format!(
                "object {obj_id}: diameter and bounds must be finite, diameter > 0"
            ));
        }
        self.discrete_symmetries()
            .map_err(|e| format!("object {obj_id}: {e}"))?;
        for (i, s) in self.symmetries_continuous.iter().enumerate() {
            let n = (s.axis[0].powi(2) + s.axis[1].powi(2) + s.axis[2].powi(2)).sqrt();
            if !n.is_finite() || (n - 1.0).abs() > 1e-3 || s.offset.iter().any(|v| !v.is_finite()) {
                return Err(format!(
                    "object {obj_id}: symmetries_continuous[{i}] needs a unit axis and a finite offset"
                ));
            }
        }
        Ok(())
    }
}

/// `models_info.json`: model information by object id.
pub type ModelsInfo = BTreeMap<u32, ModelInfo>;

/// One entry of `scene_camera.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct SceneCamera {
    /// Row-major 3×3 intrinsics, pixels.
    pub cam_K: [f64; 9],
    /// Depth unit: mm = raw · depth_scale.
    pub depth_scale: f64,
    /// World→camera rotation, row-major (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cam_R_w2c: Option<[f64; 9]>,
    /// World→camera translation, mm (optional).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cam_t_w2c: Option<[f64; 3]>,
}

impl SceneCamera {
    /// The intrinsics.
    pub fn intrinsics(&self) -> std::result::Result<Intrinsics, String> {
        let k = Matrix3::from_row_slice(&self.cam_K);
        Intrinsics::from_matrix(&k).map_err(|e| e.to_string())
    }

    /// The depth scale in metres per raw unit.
    pub fn depth(&self) -> std::result::Result<DepthScale, String> {
        DepthScale::from_bop_depth_scale(self.depth_scale).map_err(|e| e.to_string())
    }
}

/// A 3×3 matrix as BOP stores it: 9 values, row-major.
pub(super) fn row_major(m: &Matrix3<f64>) -> [f64; 9] {
    std::array::from_fn(|i| m[(i / 3, i % 3)])
}

/// One object instance of `scene_gt.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[allow(non_snake_case)]
pub struct SceneGtEntry {
    /// Model→camera rotation, row-major.
    pub cam_R_m2c: [f64; 9],
    /// Model→camera translation, mm.
    pub cam_t_m2c: [f64; 3],
    /// Object id.
    pub obj_id: u32,
}

impl SceneGtEntry {
    /// The pose in posekit's convention (metres).
    pub fn pose(&self) -> std::result::Result<Pose, String> {
        Pose::from_rotation_translation_in(
            &Matrix3::from_row_slice(&self.cam_R_m2c),
            &Vector3::from_row_slice(&self.cam_t_m2c),
            LengthUnit::Millimetre,
        )
        .map_err(|e| e.to_string())
    }

    /// The BOP entry of a pose.
    pub fn from_pose(obj_id: u32, pose: &Pose) -> Self {
        let t = pose.translation_in(LengthUnit::Millimetre);
        Self {
            cam_R_m2c: row_major(pose.rotation.matrix()),
            cam_t_m2c: [t.x, t.y, t.z],
            obj_id,
        }
    }
}

/// One object instance of `scene_gt_info.json`. Boxes are `[x, y, w, h]`
/// in integer pixels (BOP's convention).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GtInfo {
    /// Box of the full (unoccluded) silhouette.
    pub bbox_obj: [i64; 4],
    /// Box of the visible part.
    pub bbox_visib: [i64; 4],
    /// Pixels of the full silhouette.
    pub px_count_all: u64,
    /// Silhouette pixels with valid depth.
    pub px_count_valid: u64,
    /// Visible pixels.
    pub px_count_visib: u64,
    /// `px_count_visib / px_count_all`.
    pub visib_fract: f64,
}

impl GtInfo {
    /// The entry of an instance from its full and visible masks and the
    /// frame's raw depth (0 = missing); empty boxes are `[-1, -1, -1, -1]`.
    pub fn from_masks(full: &Mask, visib: &Mask, depth: &[u16]) -> Self {
        let all = full.count() as u64;
        let vis = visib.count() as u64;
        let valid = full
            .data
            .iter()
            .zip(depth)
            .filter(|(m, d)| **m && **d > 0)
            .count() as u64;
        GtInfo {
            bbox_obj: full.bbox_xywh().unwrap_or([-1; 4]),
            bbox_visib: visib.bbox_xywh().unwrap_or([-1; 4]),
            px_count_all: all,
            px_count_valid: valid,
            px_count_visib: vis,
            visib_fract: if all > 0 {
                vis as f64 / all as f64
            } else {
                0.0
            },
        }
    }
}

/// Reads a JSON file; a UTF-8 byte-order mark (as some Windows tools
/// write) is skipped.
fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let bytes = read_bytes(path)?;
    let text = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(&bytes);
    serde_json::from_slice(text)
        .map_err(|e| DatasetError::format(path, format!("invalid JSON: {e}")))
}

pub(super) fn write_json<T: Serialize>(value: &T, path: &Path) -> Result<()> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| DatasetError::format(path, e.to_string()))?;
    write_atomic(path, text.as_bytes())
}

/// Reads and validates `models_info.json`.
pub fn read_models_info(path: &Path) -> Result<ModelsInfo> {
    let info: ModelsInfo = read_json(path)?;
    for (id, m) in &info {
        m.validate(*id).map_err(|r| DatasetError::format(path, r))?;
    }
    Ok(info)
}

/// File name of the [`ObjectCatalog`] at a dataset's root.
pub const CATALOG_FILE: &str = "posekit_objects.json";

/// What posekit knows about a dataset's objects beyond BOP's
/// `models_info.json`: their names and which of them look alike. Written by
/// the synthetic generator as `posekit_objects.json` at the dataset root;
/// optional for every other dataset.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectCatalog {
    /// Name by object id.
    #[serde(default)]
    pub names: BTreeMap<u32, String>,
    /// Pairs of objects of which one is the other plus a part.
    #[serde(default)]
    pub look_alikes: Vec<LookAlike>,
}

impl ObjectCatalog {
    /// The display name of object `id`: its catalog name, else `object ID`.
    pub fn name(&self, id: u32) -> String {
        self.names
            .get(&id)
            .cloned()
            .unwrap_or_else(|| format!("object {id}"))
    }

    /// The id of the object named `name` (the lowest, if several are).
    pub fn id(&self, name: &str) -> Option<u32> {
        self.names
            .iter()
            .find(|(_, n)| n.as_str() == name)
            .map(|(&id, _)| id)
    }
}

/// Two objects with one texture, where `object` is `twin` plus a part (a mug
/// and the same mug without its handle): a view of `object` that hides the
/// part shows exactly what a view of `twin` shows. The RGB-D classifier
/// labels such views by what they show (the UAV-system paper: "cup" and "back
/// of cup" are separate classes).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LookAlike {
    /// Object id of the object with the part.
    pub object: u32,
    /// Object id of the object without it.
    pub twin: u32,
}

/// A BOP dataset on disk.
#[derive(Debug, Clone)]
pub struct BopDataset {
    root: PathBuf,
    models_info: ModelsInfo,
}

impl BopDataset {
    /// Opens a dataset: reads and validates `models/models_info.json`.
    pub fn open(root: impl AsRef<Path>) -> Result<Self> {
        let root = root.as_ref().to_path_buf();
        let models_info = read_models_info(&root.join("models/models_info.json"))?;
        Ok(Self { root, models_info })
    }

    /// The dataset root.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Model information by object id.
    pub fn models_info(&self) -> &ModelsInfo {
        &self.models_info
    }

    /// The ids of the dataset's objects (those of `models_info.json`), in
    /// ascending order.
    pub fn object_ids(&self) -> Vec<u32> {
        self.models_info.keys().copied().collect()
    }

    /// Path of an object's mesh.
    pub fn model_path(&self, obj_id: u32) -> PathBuf {
        self.root.join(format!("models/obj_{obj_id:06}.ply"))
    }

    /// Reads an object's mesh (mm). A mesh without vertices is an error:
    /// every use of a model needs its points.
    pub fn load_model(&self, obj_id: u32) -> Result<Mesh> {
        let path = self.model_path(obj_id);
        if !self.models_info.contains_key(&obj_id) {
            return Err(DatasetError::UnknownObject {
                path: self.root.join("models/models_info.json"),
                obj_id,
            });
        }
        let mesh = read_ply(&path)?;
        if mesh.positions.is_empty() {
            return Err(DatasetError::format(
                &path,
                "the mesh has no vertices: an object model needs its points",
            ));
        }
        Ok(mesh)
    }

    /// The dataset's [`ObjectCatalog`] (`posekit_objects.json` at the root),
    /// `None` when the file is absent. Every id it names must be one of the
    /// dataset's objects.
    pub fn catalog(&self) -> Result<Option<ObjectCatalog>> {
        let path = self.root.join(CATALOG_FILE);
        if !path.exists() {
            return Ok(None);
        }
        let catalog: ObjectCatalog = read_json(&path)?;
        let ids = catalog.names.keys().chain(
            catalog
                .look_alikes
                .iter()
                .flat_map(|l| [&l.object, &l.twin]),
        );
        for &id in ids {
            if !self.models_info.contains_key(&id) {
                return Err(DatasetError::UnknownObject { path, obj_id: id });
            }
        }
        if let Some(l) = catalog.look_alikes.iter().find(|l| l.object == l.twin) {
            return Err(DatasetError::format(
                &path,
                format!("object {} is listed as its own look-alike", l.object),
            ));
        }
        Ok(Some(catalog))
    }

    /// The splits: sub-folders other than `models*`.
    pub fn splits(&self) -> Result<Vec<String>> {
        let mut out: Vec<String> = list_dir(&self.root)?
            .into_iter()
            .filter(|(name, is_dir)| *is_dir && !name.starts_with("models"))
            .map(|(name, _)| name)
            .collect();
        out.sort();
        Ok(out)
    }

    /// Scene ids of a split (numeric sub-folders). A split that is not
    /// there is an error that lists the splits that are.
    pub fn scene_ids(&self, split: &str) -> Result<Vec<u32>> {
        if !self.root.join(split).is_dir() {
            let splits = self.splits().unwrap_or_default();
            return Err(DatasetError::missing(
                &self.root,
                format!(
                    "split folder `{split}` (its splits: {})",
                    if splits.is_empty() {
                        "none".to_string()
                    } else {
                        splits.join(", ")
                    }
                ),
            ));
        }
        let mut ids: Vec<u32> = list_dir(&self.root.join(split))?
            .into_iter()
            .filter(|(_, is_dir)| *is_dir)
            .filter_map(|(name, _)| name.parse().ok())
            .collect();
        ids.sort();
        Ok(ids)
    }

    /// Opens one scene: reads its three JSON files and checks that every
    /// object id is known.
    pub fn scene(&self, split: &str, scene_id: u32) -> Result<BopScene> {
        let dir = self.root.join(split).join(format!("{scene_id:06}"));
        let camera: BTreeMap<u32, SceneCamera> = read_json(&dir.join("scene_camera.json"))?;
        let gt_path = dir.join("scene_gt.json");
        let gt: BTreeMap<u32, Vec<SceneGtEntry>> = read_json(&gt_path)?;
        for entry in gt.values().flatten() {
            if !self.models_info.contains_key(&entry.obj_id) {
                return Err(DatasetError::UnknownObject {
                    path: gt_path,
                    obj_id: entry.obj_id,
                });
            }
        }
        let info_path = dir.join("scene_gt_info.json");
        let gt_info = if info_path.exists() {
            Some(read_json(&info_path)?)
        } else {
            None
        };
        Ok(BopScene {
            scene_id,
            dir,
            camera,
            gt,
            gt_info,
        })
    }
}

fn list_dir(dir: &Path) -> Result<Vec<(String, bool)>> {
    let io = |source| DatasetError::Io {
        path: dir.to_path_buf(),
        source,
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let entry = entry.map_err(io)?;
        // A link to a folder counts as one (datasets assembled from links).
        let is_dir = entry.path().is_dir();
        out.push((entry.file_name().to_string_lossy().into_owned(), is_dir));
    }
    Ok(out)
}

/// One scene of a split.
#[derive(Debug, Clone)]
pub struct BopScene {
    /// Scene id.
    pub scene_id: u32,
    /// Its folder.
    pub dir: PathBuf,
    /// `scene_camera.json`.
    pub camera: BTreeMap<u32, SceneCamera>,
    /// `scene_gt.json`.
    pub gt: BTreeMap<u32, Vec<SceneGtEntry>>,
    /// `scene_gt_info.json`, if present.
    pub gt_info: Option<BTreeMap<u32, Vec<GtInfo>>>,
}

/// An annotated object instance of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Instance {
    /// Object id.
    pub obj_id: u32,
    /// Object→camera pose, metres.
    pub pose: Pose,
    /// Full silhouette, if the dataset has it.
    pub mask: Option<Mask>,
    /// Visible silhouette, if the dataset has it.
    pub mask_visib: Option<Mask>,
    /// `scene_gt_info` entry, if present.
    pub info: Option<GtInfo>,
}

impl Instance {
    /// An instance known only by its visible mask (a segmenter's region, a
    /// user's mask): object `obj_id`, no pose (identity), no full mask, no
    /// `scene_gt_info`.
    pub fn of_mask(obj_id: u32, mask: Mask) -> Self {
        Self {
            obj_id,
            pose: Pose::identity(),
            mask: None,
            mask_visib: Some(mask),
            info: None,
        }
    }
}

/// One loaded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Colour image.
    pub rgb: RgbImage,
    /// Raw depth.
    pub depth: DepthImage,
    /// Raw depth → metres.
    pub depth_scale: DepthScale,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Annotated instances, in `scene_gt.json` order.
    pub instances: Vec<Instance>,
}

impl Frame {
    /// Image width.
    pub fn width(&self) -> usize {
        self.depth.width
    }

    /// Image height.
    pub fn height(&self) -> usize {
        self.depth.height
    }

    /// Checks that the colour image has the depth image's size (a frame
    /// loaded from a dataset always has; one built by hand may not).
    ///
    /// # Errors
    /// The two sizes, as a `frame` error.
    pub fn check_sizes(&self) -> Result<()> {
        let (w, h) = (self.width(), self.height());
        if self.rgb.width() as usize != w || self.rgb.height() as usize != h {
            return Err(DatasetError::Config {
                field: "frame",
                reason: format!(
                    "scene {} image {}: colour {}×{} and depth {w}×{h} differ",
                    self.scene_id,
                    self.im_id,
                    self.rgb.width(),
                    self.rgb.height()
                ),
            });
        }
        Ok(())
    }

    /// The visible box of instance `index` (`[x, y, x + w, y + h]` from
    /// BOP's `bbox_visib`, computed from its masks when the frame has no
    /// `scene_gt_info` entry) and its visible pixel count; `None` for an
    /// instance that is not visible or has no masks.
    pub fn visible_box(&self, index: usize) -> Option<(BBox, u64)> {
        let inst = self.instances.get(index)?;
        let info = match &inst.info {
            Some(info) => info.clone(),
            None => {
                let full = inst.mask.as_ref().or(inst.mask_visib.as_ref())?;
                let visib = inst.mask_visib.as_ref()?;
                GtInfo::from_masks(full, visib, &self.depth.data)
            }
        };
        let [x, y, w, h] = info.bbox_visib;
        (w > 0 && h > 0).then(|| {
            (
                BBox {
                    x1: x as f64,
                    y1: y as f64,
                    x2: (x + w) as f64,
                    y2: (y + h) as f64,
                },
                info.px_count_visib,
            )
        })
    }
}

impl BopScene {
    /// Image ids with camera and ground-truth entries.
    pub fn image_ids(&self) -> Vec<u32> {
        self.camera
            .keys()
            .copied()
            .filter(|id| self.gt.contains_key(id))
            .collect()
    }

    /// The image `im_id` of `folder` (`rgb`), with whichever extension the
    /// dataset uses: PNG, JPEG or TIFF, in lower or upper case.
    pub(crate) fn image_path(&self, folder: &str, im_id: u32) -> Option<PathBuf> {
        crate::image_io::find_image(&self.dir.join(folder), &format!("{im_id:06}"))
    }

    /// Loads a frame with its masks (where present). Fails on missing or
    /// corrupt files, mismatched image sizes, invalid intrinsics or poses.
    pub fn load_frame(&self, im_id: u32) -> Result<Frame> {
        let cam_path = self.dir.join("scene_camera.json");
        let gt_path = self.dir.join("scene_gt.json");
        let camera = self
            .camera
            .get(&im_id)
            .ok_or_else(|| DatasetError::missing(&cam_path, format!("image {im_id}")))?;
        let intrinsics = camera
            .intrinsics()
            .map_err(|r| DatasetError::format(&cam_path, format!("image {im_id}: {r}")))?;
        let depth_scale = camera
            .depth()
            .map_err(|r| DatasetError::format(&cam_path, format!("image {im_id}: {r}")))?;
        let rgb_path = self.image_path("rgb", im_id).ok_or_else(|| {
            DatasetError::missing(
                self.dir.join("rgb"),
                format!("{im_id:06}.png (or .jpg, .tif)"),
            )
        })?;
        let rgb = read_rgb(&rgb_path)?;
        let depth_path = self.dir.join("depth").join(format!("{im_id:06}.png"));
        let depth = read_depth(&depth_path)?;
        let colour = (rgb.width() as usize, rgb.height() as usize);
        check_frame_size(&depth_path, "depth", (depth.width, depth.height), colour)?;
        let entries = self
            .gt
            .get(&im_id)
            .ok_or_else(|| DatasetError::missing(&gt_path, format!("image {im_id}")))?;
        let infos = self.gt_info.as_ref().and_then(|g| g.get(&im_id));
        let mut instances = Vec::with_capacity(entries.len());
        for (k, e) in entries.iter().enumerate() {
            let pose = e.pose().map_err(|r| {
                DatasetError::format(&gt_path, format!("image {im_id}, instance {k}: {r}"))
            })?;
            let load = |folder: &str| -> Result<Option<Mask>> {
                let p = self.dir.join(folder).join(format!("{im_id:06}_{k:06}.png"));
                if !p.exists() {
                    return Ok(None);
                }
                let m = read_mask(&p)?;
                check_frame_size(&p, "mask", (m.width, m.height), colour)?;
                Ok(Some(m))
            };
            instances.push(Instance {
                obj_id: e.obj_id,
                pose,
                mask: load("mask")?,
                mask_visib: load("mask_visib")?,
                info: infos.and_then(|v| v.get(k)).cloned(),
            });
        }
        Ok(Frame {
            scene_id: self.scene_id,
            im_id,
            rgb,
            depth,
            depth_scale,
            intrinsics,
            instances,
        })
    }
}
