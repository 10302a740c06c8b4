//! Training and evaluating the two-branch RGB-D classifier
//! ([`posekit_models::RgbdClassifier`], seed 000 §3.4).
//!
//! Samples are crops of annotated instances: the visible box, made square
//! and enlarged by `context`, resampled to `crop_size`. The paper crops "the
//! target regions" from the segmentation; here the visible ground-truth mask
//! plays the segmentation's part and (with `mask_background`) everything
//! outside it is blanked: zero colour, and depth [`DEPTH_FAR`] ("far
//! behind"), so the depth branch sees the silhouette; with `show_occluders`
//! what lies in front of the object (an occluder) keeps its depth, so a
//! notch an occluder cuts is not read as a gap. Colour is scaled to about unit
//! variance; depth becomes the distance from the median depth of the
//! object's pixels, in units of `depth_unit_m`, so the depth branch sees
//! shape rather than range.
//!
//! Labels are view classes, as in the paper ("cup" and "back of cup" are
//! separate classes, seed-000-spec §3.4). For a pair of objects of which one
//! is the other plus a part, with one texture (the generator's mug and cup,
//! listed in the dataset's `posekit_objects.json`), a view of the object
//! that shows none of its part is pixel for pixel a view of the twin, so
//! [`ViewLabels`] labels it as the twin: a visible pixel shows the part when
//! its back-projected depth lies more than `part_distance_m` from the
//! twin's surface, and a view needs `part_min_share` of its pixels there.

use std::collections::BTreeMap;
use std::path::Path;

use burn::nn::loss::CrossEntropyLossConfig;
use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_data::bop::{BopDataset, Frame, LookAlike};
use posekit_data::ply::Mesh;
use posekit_data::targets::crop_frame;
use posekit_geometry::points::PointIndex;
use posekit_models::RgbdClassifier;
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::trainer::{Stage, TrainTask, host_values};

/// How instances become classifier samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CropConfig {
    /// Side of the square crop, pixels. \[VAGUE\] in the paper.
    pub crop_size: usize,
    /// The crop window is the visible box's longer side times this.
    pub context: f64,
    /// Instances less visible than this are left out.
    pub min_visib_fract: f64,
    /// Instances with fewer visible pixels are left out.
    pub min_visible_pixels: u64,
    /// Depth unit of the depth branch's input, metres.
    pub depth_unit_m: f64,
    /// Blank everything outside the instance's visible mask (zero colour,
    /// depth [`DEPTH_FAR`]).
    pub mask_background: bool,
    /// With `mask_background`, a pixel outside the mask whose depth lies in
    /// front of the object's median keeps its relative depth instead of
    /// [`DEPTH_FAR`]: an occluder then reads as something in front, and
    /// the notch it cuts into the silhouette is not a gap behind the body
    /// (which is what a mug's handle leaves). \[EXT\]: on by default; runs
    /// saved before the field read as off.
    #[serde(default)]
    pub show_occluders: bool,
    /// Objects of which one is the other plus a part, with one texture (see
    /// [`LookAlike`]); a view of the object that shows none of the part is
    /// labelled as its twin. `None` (the default) takes the pairs from the
    /// dataset's catalog (`posekit_objects.json`, written by the synthetic
    /// generator: its mug and cup); `Some([])` turns this off. \[PAPER\]
    /// view classes: "cup" and "back of cup" (seed-000-spec §3.4).
    pub look_alikes: Option<Vec<LookAlike>>,
    /// A visible pixel of such an object shows the part when its
    /// back-projected depth lies farther than this from the twin's surface,
    /// metres. \[EXT\]: 5 mm, a few times the depth noise of RGB-D sensors.
    pub part_distance_m: f64,
    /// A view shows the part when at least this share of its visible pixels
    /// with depth do. \[EXT\]: 2%, a handle edge-on shows about that much.
    pub part_min_share: f64,
    /// Add the surface normals (camera frame, from the depth's
    /// back-projected neighbours) as three more channels of the depth
    /// branch. \[EXT\]: the paper's depth branch sees depth alone; a part
    /// in front of the body (a mug's handle seen from the side) barely
    /// changes the relative depth but turns the normals.
    pub surface_normals: bool,
}

/// Channels of the depth branch's input for `config`: relative depth, plus
/// the normal's x, y, z with `surface_normals`.
pub fn depth_channels(config: &CropConfig) -> usize {
    if config.surface_normals { 4 } else { 1 }
}

impl Default for CropConfig {
    fn default() -> Self {
        Self {
            crop_size: 64,
            context: 1.1,
            min_visib_fract: 0.6,
            min_visible_pixels: 600,
            depth_unit_m: 0.05,
            mask_background: true,
            show_occluders: true,
            look_alikes: None,
            part_distance_m: 0.005,
            part_min_share: 0.02,
            surface_normals: false,
        }
    }
}

impl CropConfig {
    /// Checks the value ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(TrainError::Config {
                field: format!("crop.{field}"),
                reason,
            })
        };
        if self.crop_size < 16 {
            return bad(
                "crop_size",
                format!("{} must be at least 16", self.crop_size),
            );
        }
        if !(self.context.is_finite() && self.context >= 1.0) {
            return bad("context", format!("{} must be at least 1", self.context));
        }
        if !(self.depth_unit_m.is_finite() && self.depth_unit_m > 0.0) {
            return bad(
                "depth_unit_m",
                format!("{} must be positive", self.depth_unit_m),
            );
        }
        if !(self.part_distance_m.is_finite() && self.part_distance_m > 0.0) {
            return bad(
                "part_distance_m",
                format!("{} must be positive", self.part_distance_m),
            );
        }
        if !(0.0..=1.0).contains(&self.part_min_share) {
            return bad(
                "part_min_share",
                format!("{} must lie in [0, 1]", self.part_min_share),
            );
        }
        Ok(())
    }
}

/// The surface of a look-alike's twin, for telling whether a view shows
/// the part.
struct TwinSurface {
    pair: LookAlike,
    /// Surface samples of the twin, metres, object frame.
    surface: PointIndex,
}

/// Labels views of look-alike objects by what they show: a view of
/// [`LookAlike::object`] that shows none of its part is a view of
/// [`LookAlike::twin`].
pub struct ViewLabels {
    twins: Vec<TwinSurface>,
    part_distance_m: f64,
    part_min_share: f64,
}

impl std::fmt::Debug for ViewLabels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ViewLabels")
            .field(
                "pairs",
                &self.twins.iter().map(|t| t.pair).collect::<Vec<_>>(),
            )
            .field("part_distance_m", &self.part_distance_m)
            .field("part_min_share", &self.part_min_share)
            .finish()
    }
}

/// The look-alike pairs `config` names, or the dataset catalog's when it
/// names none (`None`).
fn look_alike_pairs(ds: &BopDataset, config: &CropConfig) -> Result<Vec<LookAlike>> {
    Ok(match &config.look_alikes {
        Some(p) => p.clone(),
        None => ds.catalog()?.map(|c| c.look_alikes).unwrap_or_default(),
    })
}

/// Spacing of the twin's surface samples, metres.
const TWIN_SAMPLE_SPACING_M: f64 = 0.001;

fn twin_surface(
    pair: LookAlike,
    mesh: &Mesh,
) -> std::result::Result<TwinSurface, posekit_geometry::GeometryError> {
    // Seeded: the samples, and so the labels, are the same on every run.
    let mut rng = <StdRng as rand::SeedableRng>::seed_from_u64(u64::from(pair.twin));
    let points = mesh.surface_points(TWIN_SAMPLE_SPACING_M, 400_000, &mut rng);
    Ok(TwinSurface {
        pair,
        surface: PointIndex::new(&points)?,
    })
}

impl ViewLabels {
    /// No look-alikes: every view keeps its object.
    pub fn none() -> Self {
        Self {
            twins: Vec::new(),
            part_distance_m: f64::INFINITY,
            part_min_share: 0.0,
        }
    }

    /// From twin meshes in metres (`(pair, mesh of pair.twin)`); a mesh
    /// with NaN or no points is an error naming the twin.
    pub fn new(twins: Vec<(LookAlike, Mesh)>, config: &CropConfig) -> Result<Self> {
        let twins = twins
            .into_iter()
            .map(|(pair, mesh)| {
                twin_surface(pair, &mesh).map_err(|e| TrainError::Config {
                    field: "crop.look_alikes".into(),
                    reason: format!("the mesh of twin {}: {e}", pair.twin),
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            twins,
            part_distance_m: config.part_distance_m,
            part_min_share: config.part_min_share,
        })
    }

    /// The pairs of `config.look_alikes`, or of the dataset's catalog when
    /// that is `None`, with the twins' models read from the dataset.
    pub fn for_dataset(ds: &BopDataset, config: &CropConfig) -> Result<Self> {
        let twins = look_alike_pairs(ds, config)?
            .into_iter()
            .map(|pair| {
                if !ds.models_info().contains_key(&pair.object) {
                    return Err(TrainError::Config {
                        field: "crop.look_alikes".into(),
                        reason: format!("object {} is not in the dataset", pair.object),
                    });
                }
                let mut mesh = ds.load_model(pair.twin)?;
                mesh.positions.iter_mut().for_each(|p| *p *= 1e-3);
                twin_surface(pair, &mesh).map_err(|source| {
                    TrainError::Data(posekit_data::DatasetError::Geometry {
                        path: ds.model_path(pair.twin),
                        source,
                    })
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            twins,
            part_distance_m: config.part_distance_m,
            part_min_share: config.part_min_share,
        })
    }

    /// The share of the visible pixels (with depth) of instance `index` of
    /// `frame` that show the part, when the instance is the object of a
    /// look-alike pair; `None` otherwise or when no visible pixel has depth.
    pub fn part_share(&self, frame: &Frame, index: usize) -> Option<f64> {
        let inst = &frame.instances[index];
        let twin = self.twin_of(inst.obj_id)?;
        let mask = inst.mask_visib.as_ref()?;
        let to_object = inst.pose.inverse();
        let w = frame.width();
        let (mut with_depth, mut on_part) = (0usize, 0usize);
        for (i, (&inside, &raw)) in mask.data.iter().zip(&frame.depth.data).enumerate() {
            if !inside || raw == 0 {
                continue;
            }
            let z = raw as f64 * frame.depth_scale.metres_per_unit;
            let pixel = nalgebra::Point2::new((i % w) as f64, (i / w) as f64);
            let p = to_object.transform_point(&frame.intrinsics.back_project(&pixel, z));
            with_depth += 1;
            if twin.surface.nearest(&p).1 > self.part_distance_m {
                on_part += 1;
            }
        }
        (with_depth > 0).then(|| on_part as f64 / with_depth as f64)
    }

    /// The object whose view instance `index` of `frame` is: its own, or its
    /// twin's when it is a look-alike whose part is hidden (its
    /// [`Self::part_share`] is under `part_min_share`).
    pub fn shown_object(&self, frame: &Frame, index: usize) -> u32 {
        let obj_id = frame.instances[index].obj_id;
        match (self.twin_of(obj_id), self.part_share(frame, index)) {
            (Some(t), Some(share)) if share < self.part_min_share => t.pair.twin,
            _ => obj_id,
        }
    }

    fn twin_of(&self, obj_id: u32) -> Option<&TwinSurface> {
        self.twins.iter().find(|t| t.pair.object == obj_id)
    }
}

/// One crop: colour `[3, S, S]` and depth `[1, S, S]`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct ClassifierSample {
    /// Normalised colour, channel-major.
    pub color: Vec<f32>,
    /// Relative depth.
    pub depth: Vec<f32>,
    /// Class index.
    pub label: usize,
    /// Where the crop comes from: scene, image, and the instance's index
    /// in the frame's annotations.
    pub source: (u32, u32, usize),
    /// The annotated object.
    pub obj_id: u32,
}

/// Crops of one split, with the class list.
#[derive(Debug, Clone, Default)]
pub struct ClassifierDataset {
    /// The crops.
    pub samples: Vec<ClassifierSample>,
    /// Crop side.
    pub crop_size: usize,
    /// Views of look-alike objects labelled as their twin (see [`ViewLabels`]).
    pub relabelled: usize,
}

impl ClassifierDataset {
    /// Crops every usable instance of `frames`; `class_of` maps object ids
    /// to class indices (instances of other objects are left out) and
    /// `views` relabels hidden-part views of look-alikes (when the twin is
    /// a class too).
    pub fn from_frames<'a>(
        frames: impl IntoIterator<Item = &'a Frame>,
        class_of: &BTreeMap<u32, usize>,
        views: &ViewLabels,
        config: &CropConfig,
    ) -> Result<Self> {
        let mut out = Self {
            samples: Vec::new(),
            crop_size: config.crop_size,
            relabelled: 0,
        };
        for frame in frames {
            for (i, inst) in frame.instances.iter().enumerate() {
                let Some(&own) = class_of.get(&inst.obj_id) else {
                    continue;
                };
                let Some(mut sample) = crop_instance(frame, i, own, config)? else {
                    continue;
                };
                if let Some(&shown) = class_of.get(&views.shown_object(frame, i))
                    && shown != own
                {
                    sample.label = shown;
                    out.relabelled += 1;
                }
                out.samples.push(sample);
            }
        }
        Ok(out)
    }

    /// Crops every usable instance of a BOP split; classes are the
    /// dataset's object ids in ascending order (returned).
    pub fn from_bop(root: &Path, split: &str, config: &CropConfig) -> Result<(Self, Vec<u32>)> {
        let ids: Vec<u32> = BopDataset::open(root)?
            .models_info()
            .keys()
            .copied()
            .collect();
        let class_of: BTreeMap<u32, usize> = ids.iter().enumerate().map(|(i, &o)| (o, i)).collect();
        Ok((Self::from_bop_classes(root, split, &class_of, config)?, ids))
    }

    /// Crops the instances of a BOP split whose object ids `class_of` maps
    /// to a class. Fails when no instance is usable.
    pub fn from_bop_classes(
        root: &Path,
        split: &str,
        class_of: &BTreeMap<u32, usize>,
        config: &CropConfig,
    ) -> Result<Self> {
        config.validate()?;
        let ds = BopDataset::open(root)?;
        let views = ViewLabels::for_dataset(&ds, config)?;
        let mut out = Self {
            samples: Vec::new(),
            crop_size: config.crop_size,
            relabelled: 0,
        };
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                let frame = scene.load_frame(im)?;
                let part = Self::from_frames([&frame], class_of, &views, config)?;
                out.samples.extend(part.samples);
                out.relabelled += part.relabelled;
            }
        }
        if out.samples.is_empty() {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: format!(
                    "no instance of the classes is at least {:.0}% visible with {} pixels",
                    config.min_visib_fract * 100.0,
                    config.min_visible_pixels
                ),
            });
        }
        Ok(out)
    }
}

/// Relative depths are clamped to `±DEPTH_FAR` units; masked-out pixels
/// (and shifted-in borders) take `DEPTH_FAR`, "far behind".
pub const DEPTH_FAR: f32 = 4.0;

/// Unit surface normals of an `s × s` depth map in metres (0 = missing),
/// facing the camera: the cross product of the back-projected neighbours'
/// differences along x and y (central where both neighbours have depth,
/// one-sided otherwise); zero where a pixel or both neighbours along an
/// axis lack depth.
fn surface_normals(metres: &[f64], k: &posekit_geometry::Intrinsics, s: usize) -> Vec<[f32; 3]> {
    use nalgebra::{Point2, Vector3};
    let point = |x: usize, y: usize| -> Option<Vector3<f64>> {
        let z = metres[y * s + x];
        (z > 0.0).then(|| k.back_project(&Point2::new(x as f64, y as f64), z).coords)
    };
    let diff = |a: Option<Vector3<f64>>, c: Vector3<f64>, b: Option<Vector3<f64>>| match (a, b) {
        (Some(a), Some(b)) => Some(b - a),
        (None, Some(b)) => Some(b - c),
        (Some(a), None) => Some(c - a),
        (None, None) => None,
    };
    let mut out = vec![[0.0f32; 3]; s * s];
    for y in 0..s {
        for x in 0..s {
            let Some(c) = point(x, y) else { continue };
            let left = (x > 0).then(|| point(x - 1, y)).flatten();
            let right = (x + 1 < s).then(|| point(x + 1, y)).flatten();
            let up = (y > 0).then(|| point(x, y - 1)).flatten();
            let down = (y + 1 < s).then(|| point(x, y + 1)).flatten();
            let (Some(dx), Some(dy)) = (diff(left, c, right), diff(up, c, down)) else {
                continue;
            };
            let mut n = dx.cross(&dy);
            let len = n.norm();
            if !(len.is_finite() && len > 0.0) {
                continue;
            }
            n /= len;
            if n.dot(&c) > 0.0 {
                n = -n;
            }
            out[y * s + x] = [n.x as f32, n.y as f32, n.z as f32];
        }
    }
    out
}

/// The crop of instance `index` of `frame`, or `None` when it is too small
/// or too occluded.
pub fn crop_instance(
    frame: &Frame,
    index: usize,
    label: usize,
    config: &CropConfig,
) -> Result<Option<ClassifierSample>> {
    let inst = &frame.instances[index];
    let Some(mask) = inst.mask_visib.as_ref().or(inst.mask.as_ref()) else {
        return Ok(None);
    };
    let visible = mask.count() as u64;
    if visible < config.min_visible_pixels {
        return Ok(None);
    }
    if let Some(info) = &inst.info
        && info.visib_fract < config.min_visib_fract
    {
        return Ok(None);
    }
    let Some([x, y, w, h]) = mask.bbox_xywh() else {
        return Ok(None);
    };
    let side = (w.max(h) as f64 * config.context).max(1.0);
    let (cx, cy) = (x as f64 + w as f64 / 2.0, y as f64 + h as f64 / 2.0);
    let s = config.crop_size;
    let crop = crop_frame(frame, [cx - side / 2.0, cy - side / 2.0, side, side], s, s)?;
    let m = &crop.masks[index];
    let metres: Vec<f64> = crop
        .depth
        .data
        .iter()
        .map(|&d| d as f64 * frame.depth_scale.metres_per_unit)
        .collect();
    let mut object_depths: Vec<f64> = metres
        .iter()
        .zip(&m.data)
        .filter(|&(&d, &inside)| inside && d > 0.0)
        .map(|(&d, _)| d)
        .collect();
    if object_depths.is_empty() {
        return Ok(None);
    }
    let mid = object_depths.len() / 2;
    let median = *object_depths
        .select_nth_unstable_by(mid, |a, b| a.total_cmp(b))
        .1;
    let keep = |i: usize| !config.mask_background || m.data[i];
    let mut color = vec![0f32; 3 * s * s];
    // Masked-out pixels read as far behind the object, as the real
    // background would: the depth branch sees the silhouette (a handle's
    // outline is geometry), not only the relief inside it.
    let mut depth = vec![DEPTH_FAR; s * s];
    depth.resize(depth_channels(config) * s * s, 0.0);
    for (i, p) in crop.rgb.pixels().enumerate() {
        if !keep(i) {
            if config.show_occluders && metres[i] > 0.0 && metres[i] < median {
                let rel = (metres[i] - median) / config.depth_unit_m;
                depth[i] = (rel as f32).max(-DEPTH_FAR);
            }
            continue;
        }
        for c in 0..3 {
            color[c * s * s + i] = (p.0[c] as f32 / 255.0 - 0.5) / 0.25;
        }
        depth[i] = if metres[i] > 0.0 {
            (((metres[i] - median) / config.depth_unit_m) as f32).clamp(-DEPTH_FAR, DEPTH_FAR)
        } else {
            // A hole in the depth image: no information, the median.
            0.0
        };
    }
    if config.surface_normals {
        let normals = surface_normals(&metres, &crop.intrinsics, s);
        for i in (0..s * s).filter(|&i| keep(i)) {
            for c in 0..3 {
                depth[(1 + c) * s * s + i] = normals[i][c];
            }
        }
    }
    Ok(Some(ClassifierSample {
        color,
        depth,
        label,
        source: (frame.scene_id, frame.im_id, index),
        obj_id: inst.obj_id,
    }))
}

/// Augmentation of training crops (applied per sample, seeded per batch).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierAugment {
    /// Mirror left–right with probability ½ (a mirrored object keeps its
    /// class: the built-in objects have mirror-symmetric shapes).
    pub flip: bool,
    /// Largest shift in each direction, pixels (zero fill).
    pub max_shift: usize,
    /// Colour gain drawn from `1 ± brightness`.
    pub brightness: f32,
}

impl Default for ClassifierAugment {
    fn default() -> Self {
        Self {
            flip: true,
            max_shift: 4,
            brightness: 0.2,
        }
    }
}

/// The classifier's [`TrainTask`].
#[derive(Debug, Clone)]
pub struct RgbdClassifierTask {
    /// Training crops.
    pub train: ClassifierDataset,
    /// Validation crops (may be empty).
    pub valid: ClassifierDataset,
    /// Classes.
    pub num_classes: usize,
    /// Augmentation of training batches (`None` = off).
    pub augment: Option<ClassifierAugment>,
    /// The training crops an epoch draws, by index into `train.samples`
    /// (each once, or repeated, see [`RgbdClassifierRun::look_alike_repeat`]);
    /// empty = each crop once.
    pub epoch_draws: Vec<usize>,
}

impl RgbdClassifierTask {
    /// The crop behind position `i` of an epoch's draws.
    fn draw(&self, i: usize) -> usize {
        self.epoch_draws.get(i).copied().unwrap_or(i)
    }
}

/// Each crop of `data` once, and those of the objects in `repeated` `repeat`
/// times in all, in sample order.
pub fn epoch_draws(data: &ClassifierDataset, repeated: &[u32], repeat: usize) -> Vec<usize> {
    data.samples
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            let n = if repeated.contains(&s.obj_id) {
                repeat.max(1)
            } else {
                1
            };
            std::iter::repeat_n(i, n)
        })
        .collect()
}

/// A batch on the training device.
#[derive(Debug, Clone)]
pub struct ClassifierBatch {
    /// `[B, 3, S, S]`.
    pub color: Tensor<4>,
    /// `[B, 1, S, S]`, or `[B, 4, S, S]` with surface normals.
    pub depth: Tensor<4>,
    /// `[B]`.
    pub labels: Tensor<1, Int>,
}

/// Stacks samples into a batch, augmenting them when `augment` is given.
pub fn make_batch(
    data: &ClassifierDataset,
    indices: &[usize],
    augment: Option<(&ClassifierAugment, &mut StdRng)>,
    device: &Device,
) -> ClassifierBatch {
    let s = data.crop_size;
    let b = indices.len();
    let dc = data
        .samples
        .first()
        .map_or(1, |x| x.depth.len() / (s * s).max(1));
    let mut color = Vec::with_capacity(b * 3 * s * s);
    let mut depth = Vec::with_capacity(b * dc * s * s);
    let mut labels = Vec::with_capacity(b);
    let mut augment = augment;
    for &i in indices {
        let sample = &data.samples[i];
        labels.push(sample.label as i64);
        match augment.as_mut() {
            None => {
                color.extend_from_slice(&sample.color);
                depth.extend_from_slice(&sample.depth);
            }
            Some((a, rng)) => {
                let flip = a.flip && rng.random_bool(0.5);
                let m = a.max_shift as i64;
                let (dx, dy) = if m > 0 {
                    (rng.random_range(-m..=m), rng.random_range(-m..=m))
                } else {
                    (0, 0)
                };
                let gain = if a.brightness > 0.0 {
                    1.0 + rng.random_range(-a.brightness..=a.brightness)
                } else {
                    1.0
                };
                let moved = |plane: &[f32], out: &mut Vec<f32>, scale: f32, fill: f32| {
                    for y in 0..s as i64 {
                        for x in 0..s as i64 {
                            let sx = if flip { s as i64 - 1 - x } else { x } - dx;
                            let sy = y - dy;
                            let v = if (0..s as i64).contains(&sx) && (0..s as i64).contains(&sy) {
                                plane[(sy * s as i64 + sx) as usize] * scale
                            } else {
                                fill
                            };
                            out.push(v);
                        }
                    }
                };
                for c in 0..3 {
                    moved(
                        &sample.color[c * s * s..(c + 1) * s * s],
                        &mut color,
                        gain,
                        0.0,
                    );
                }
                moved(&sample.depth[..s * s], &mut depth, 1.0, DEPTH_FAR);
                // Normals: a mirror turns the x component over.
                for c in 1..dc {
                    let sign = if flip && c == 1 { -1.0 } else { 1.0 };
                    moved(
                        &sample.depth[c * s * s..(c + 1) * s * s],
                        &mut depth,
                        sign,
                        0.0,
                    );
                }
            }
        }
    }
    ClassifierBatch {
        color: Tensor::from_data(TensorData::new(color, [b, 3, s, s]), device),
        depth: Tensor::from_data(TensorData::new(depth, [b, dc, s, s]), device),
        labels: Tensor::from_data(TensorData::new(labels, [b]), device),
    }
}

/// Accuracy figures of a classifier on a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassifierReport {
    /// Share of correct predictions.
    pub accuracy: f64,
    /// Per class: share of its samples predicted correctly (`NaN` for a
    /// class without samples).
    pub per_class: Vec<f64>,
    /// `confusion[truth][predicted]` counts.
    pub confusion: Vec<Vec<usize>>,
    /// Mean cross-entropy.
    pub loss: f64,
}

impl ClassifierReport {
    /// A Markdown table: one row per class (named by `names[class]`, or its
    /// index where `names` is short), then all samples.
    pub fn to_markdown(&self, names: &[String]) -> String {
        let mut s = String::from("| class | crops | accuracy |\n|---|---|---|\n");
        for (c, row) in self.confusion.iter().enumerate() {
            let name = names.get(c).cloned().unwrap_or_else(|| c.to_string());
            let n: usize = row.iter().sum();
            s.push_str(&format!(
                "| {name} | {n} | {:.1}% |\n",
                self.per_class[c] * 100.0
            ));
        }
        s.push_str(&format!(
            "| **all** | {} | {:.1}% |\n",
            self.confusion.iter().flatten().sum::<usize>(),
            self.accuracy * 100.0
        ));
        s
    }

    /// Accuracy over the samples of the classes in `classes`, counting a
    /// prediction as correct only when it is the true class.
    pub fn accuracy_over(&self, classes: &[usize]) -> f64 {
        let (mut right, mut all) = (0usize, 0usize);
        for &c in classes {
            if let Some(row) = self.confusion.get(c) {
                right += row.get(c).copied().unwrap_or(0);
                all += row.iter().sum::<usize>();
            }
        }
        if all == 0 {
            f64::NAN
        } else {
            right as f64 / all as f64
        }
    }
}

/// One crop's prediction.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ClassPrediction {
    /// Predicted class.
    pub class: usize,
    /// Its softmax probability.
    pub probability: f64,
}

/// The predicted class of every crop of `data`, in order (batches of 64).
pub fn predict(
    model: &RgbdClassifier,
    data: &ClassifierDataset,
    device: &Device,
) -> Result<Vec<ClassPrediction>> {
    let mut out = Vec::with_capacity(data.samples.len());
    let all: Vec<usize> = (0..data.samples.len()).collect();
    for chunk in all.chunks(64) {
        let batch = make_batch(data, chunk, None, device);
        let probs =
            burn::tensor::activation::softmax(model.forward(batch.color, batch.depth).logits, 1);
        let k = probs.dims()[1];
        let values: Vec<f32> = host_values(probs.into_data(), "class probabilities")?;
        for row in values.chunks(k) {
            let (class, &p) = row
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .ok_or_else(|| TrainError::Tensor {
                    what: "class probabilities",
                    reason: "no classes".into(),
                })?;
            if !p.is_finite() {
                return Err(TrainError::Tensor {
                    what: "class probabilities",
                    reason: format!("non-finite probability {p}"),
                });
            }
            out.push(ClassPrediction {
                class,
                probability: p as f64,
            });
        }
    }
    Ok(out)
}

/// Writes predictions as CSV: `scene_id,im_id,instance,obj_id,label_obj_id,
/// predicted_obj_id,probability` (`obj_id` = the annotated object,
/// `label_obj_id` = the object its view is labelled as, see
/// [`ViewLabels`]).
pub fn write_predictions_csv(
    path: &Path,
    data: &ClassifierDataset,
    predictions: &[ClassPrediction],
    class_ids: &[u32],
) -> Result<()> {
    let id = |c: usize| class_ids.get(c).copied().unwrap_or(0);
    let mut text =
        String::from("scene_id,im_id,instance,obj_id,label_obj_id,predicted_obj_id,probability\n");
    for (s, p) in data.samples.iter().zip(predictions) {
        let (scene, im, inst) = s.source;
        text.push_str(&format!(
            "{scene},{im},{inst},{},{},{},{:.6}\n",
            s.obj_id,
            id(s.label),
            id(p.class),
            p.probability
        ));
    }
    crate::run_dir::write_atomic(path, text.as_bytes())
}

/// Runs `model` over `data` in batches of 64.
pub fn evaluate(
    model: &RgbdClassifier,
    data: &ClassifierDataset,
    num_classes: usize,
    device: &Device,
) -> Result<ClassifierReport> {
    let mut confusion = vec![vec![0usize; num_classes]; num_classes];
    let mut loss_sum = 0.0;
    let ce = CrossEntropyLossConfig::new().init(device);
    let all: Vec<usize> = (0..data.samples.len()).collect();
    for chunk in all.chunks(64) {
        let batch = make_batch(data, chunk, None, device);
        let logits = model.forward(batch.color, batch.depth).logits;
        let loss = ce.forward(logits.clone(), batch.labels.clone());
        loss_sum += crate::trainer::scalar(&loss, "the validation loss")? * chunk.len() as f64;
        let predicted: Vec<i64> = host_values(logits.argmax(1).into_data(), "predictions")?;
        for (&i, &p) in chunk.iter().zip(&predicted) {
            let truth = data.samples[i].label;
            if truth < num_classes && (p as usize) < num_classes {
                confusion[truth][p as usize] += 1;
            }
        }
    }
    let total: usize = confusion.iter().flatten().sum();
    let right: usize = (0..num_classes).map(|c| confusion[c][c]).sum();
    let per_class = confusion
        .iter()
        .enumerate()
        .map(|(c, row)| {
            let n: usize = row.iter().sum();
            if n == 0 {
                f64::NAN
            } else {
                row[c] as f64 / n as f64
            }
        })
        .collect();
    Ok(ClassifierReport {
        accuracy: if total == 0 {
            f64::NAN
        } else {
            right as f64 / total as f64
        },
        per_class,
        confusion,
        loss: if total == 0 {
            f64::NAN
        } else {
            loss_sum / total as f64
        },
    })
}

impl TrainTask for RgbdClassifierTask {
    type Model = RgbdClassifier;
    type Batch = ClassifierBatch;

    fn train_len(&self) -> usize {
        if self.epoch_draws.is_empty() {
            self.train.samples.len()
        } else {
            self.epoch_draws.len()
        }
    }

    fn batch(
        &self,
        indices: &[usize],
        _stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self::Batch> {
        let indices: Vec<usize> = indices.iter().map(|&i| self.draw(i)).collect();
        Ok(make_batch(
            &self.train,
            &indices,
            self.augment.as_ref().map(|a| (a, rng)),
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        let logits = model.forward(batch.color, batch.depth).logits;
        CrossEntropyLossConfig::new()
            .init(&logits.device())
            .forward(logits, batch.labels)
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        _stage: &Stage,
    ) -> Result<BTreeMap<String, f64>> {
        if self.valid.samples.is_empty() {
            return Ok(BTreeMap::new());
        }
        let r = evaluate(model, &self.valid, self.num_classes, device)?;
        Ok(BTreeMap::from([
            ("accuracy".to_string(), r.accuracy),
            ("loss".to_string(), r.loss),
        ]))
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.samples.is_empty()).then_some(("accuracy", true))
    }
}

/// The architecture fields of [`posekit_models::RgbdClassifierConfig`]
/// that a run sets (the class count comes from the dataset, the input size
/// from [`CropConfig::crop_size`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ClassifierArch {
    /// Widths of the four stages of each branch. \[VAGUE\]; spec: 32/64/128/256.
    pub widths: [usize; 4],
    /// Batch norm after each convolution (\[EXT\], see the model's config).
    pub batch_norm: bool,
    /// 3×3 convolutions per stage (\[VAGUE\]; spec: 1; see the model's
    /// config). Runs saved before the field read as 1.
    pub convs_per_stage: usize,
}

impl Default for ClassifierArch {
    fn default() -> Self {
        Self {
            widths: [32, 64, 128, 256],
            batch_norm: true,
            convs_per_stage: 1,
        }
    }
}

/// Everything a classifier run is configured by (saved as the run's
/// `config.json` task section; settable from a JSON or TOML file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RgbdClassifierRun {
    /// Architecture.
    pub model: ClassifierArch,
    /// Cropping.
    pub crop: CropConfig,
    /// Augmentation of training crops (`null` = off).
    pub augment: Option<ClassifierAugment>,
    /// Optimisation.
    pub train: crate::trainer::TrainConfig,
    /// BOP split to train on.
    pub train_split: String,
    /// BOP split that selects the best checkpoint (`""` = none: keep the last).
    pub valid_split: String,
    /// Every training crop of a look-alike pair's objects (both of them,
    /// whatever their view label; the pairs of [`CropConfig::look_alikes`])
    /// is drawn this many times per epoch, so the one distinction that
    /// rests on a small part (a handle in front of the body) gets a larger
    /// share of the steps. \[EXT\] (the paper says nothing about sampling);
    /// 1 = each crop once.
    pub look_alike_repeat: usize,
}

impl Default for RgbdClassifierRun {
    fn default() -> Self {
        Self {
            model: ClassifierArch::default(),
            crop: CropConfig::default(),
            augment: Some(ClassifierAugment::default()),
            train: crate::trainer::TrainConfig {
                epochs: 16,
                batch_size: 32,
                learning_rate: 2e-3,
                ..Default::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            look_alike_repeat: 1,
        }
    }
}

/// The task section of a classifier run's `config.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct SavedTask {
    model: ClassifierArch,
    crop: CropConfig,
    augment: Option<ClassifierAugment>,
    train_split: String,
    valid_split: String,
    /// Object id of each class index.
    class_ids: Vec<u32>,
    /// Runs from before the field drew each crop once.
    #[serde(default = "one")]
    look_alike_repeat: usize,
}

fn one() -> usize {
    1
}

/// A finished classifier run.
#[derive(Debug)]
pub struct ClassifierRunResult {
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// History.
    pub state: crate::history::TrainState,
    /// Training crops used.
    pub train_samples: usize,
    /// Validation crops used.
    pub valid_samples: usize,
    /// Training crops of look-alikes labelled as their twin.
    pub train_relabelled: usize,
}

impl ClassifierArch {
    /// Checks the architecture through the network's own
    /// [`posekit_models::RgbdClassifierConfig::check`] (with one class: the
    /// class count comes from the dataset later).
    pub fn validate(&self, crop: &CropConfig) -> Result<()> {
        self.model_config(1, crop)
            .check()
            .map_err(|reason| TrainError::Config {
                field: "model".into(),
                reason,
            })
    }

    /// The network's config for `num_classes` classes and the crops
    /// `crop` makes (their size and depth channels).
    pub fn model_config(
        &self,
        num_classes: usize,
        crop: &CropConfig,
    ) -> posekit_models::RgbdClassifierConfig {
        posekit_models::RgbdClassifierConfig::new(num_classes)
            .with_widths(self.widths)
            .with_batch_norm(self.batch_norm)
            .with_convs_per_stage(self.convs_per_stage)
            .with_input_size(crop.crop_size)
            .with_depth_channels(depth_channels(crop))
    }
}

impl RgbdClassifierRun {
    /// Trains on the BOP dataset at `data` into `run` (see
    /// [`crate::Trainer::fit`] for `resume`).
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<ClassifierRunResult> {
        self.crop.validate()?;
        if self.look_alike_repeat == 0 {
            return Err(TrainError::Config {
                field: "look_alike_repeat".into(),
                reason: "must be at least 1 (1 = each crop once)".into(),
            });
        }
        self.model.validate(&self.crop)?;
        let (train, class_ids) = ClassifierDataset::from_bop(data, &self.train_split, &self.crop)?;
        let valid = if self.valid_split.is_empty() {
            ClassifierDataset::default()
        } else {
            ClassifierDataset::from_bop(data, &self.valid_split, &self.crop)?.0
        };
        let repeated: Vec<u32> = look_alike_pairs(&BopDataset::open(data)?, &self.crop)?
            .iter()
            .flat_map(|p| [p.object, p.twin])
            .collect();
        let num_classes = class_ids.len();
        let task = RgbdClassifierTask {
            num_classes,
            augment: self.augment.clone(),
            epoch_draws: epoch_draws(&train, &repeated, self.look_alike_repeat),
            train,
            valid,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let model = self
            .model
            .model_config(num_classes, &self.crop)
            .init(&device);
        let saved = SavedTask {
            model: self.model.clone(),
            crop: self.crop.clone(),
            augment: self.augment.clone(),
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
            look_alike_repeat: self.look_alike_repeat,
        };
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, model, task_json, resume)?;
        Ok(ClassifierRunResult {
            class_ids,
            state: outcome.state,
            train_samples: task.train.samples.len(),
            valid_samples: task.valid.samples.len(),
            train_relabelled: task.train.relabelled,
        })
    }
}

/// Display names of classes: the dataset catalog's name of each object id
/// (`posekit_objects.json`), else `object ID`.
pub fn class_names(data: &Path, class_ids: &[u32]) -> Result<Vec<String>> {
    let catalog = BopDataset::open(data)?.catalog()?.unwrap_or_default();
    Ok(class_ids.iter().map(|&id| catalog.name(id)).collect())
}

/// A trained classifier loaded from a run directory.
#[derive(Debug)]
pub struct TrainedClassifier {
    /// The network (best checkpoint, or the latest without validation).
    pub model: RgbdClassifier,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Cropping the run trained with.
    pub crop: CropConfig,
}

impl TrainedClassifier {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask = dir.read_task("an rgbd-classifier")?;
        let config = task.model.model_config(task.class_ids.len(), &task.crop);
        config.check().map_err(|reason| TrainError::Checkpoint {
            path: run.join("config.json"),
            reason,
        })?;
        let model = config.init(device);
        Ok(Self {
            model: dir.load_best_model(model)?,
            class_ids: task.class_ids,
            crop: task.crop,
        })
    }

    /// The crops of a BOP split as this run makes them (its classes and
    /// crop settings).
    pub fn crops(&self, data: &Path, split: &str) -> Result<ClassifierDataset> {
        let class_of: BTreeMap<u32, usize> = self
            .class_ids
            .iter()
            .enumerate()
            .map(|(i, &o)| (o, i))
            .collect();
        ClassifierDataset::from_bop_classes(data, split, &class_of, &self.crop)
    }

    /// Accuracy on a BOP split.
    pub fn evaluate_split(
        &self,
        data: &Path,
        split: &str,
        device: &Device,
    ) -> Result<ClassifierReport> {
        self.evaluate(&self.crops(data, split)?, device)
    }

    /// The predicted class of each crop (from [`Self::crops`]).
    pub fn predict(
        &self,
        crops: &ClassifierDataset,
        device: &Device,
    ) -> Result<Vec<ClassPrediction>> {
        predict(&self.model, crops, device)
    }

    /// Accuracy on crops (from [`Self::crops`]).
    pub fn evaluate(&self, crops: &ClassifierDataset, device: &Device) -> Result<ClassifierReport> {
        evaluate(&self.model, crops, self.class_ids.len(), device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use posekit_geometry::Intrinsics;

    #[test]
    fn normals_of_a_tilted_plane_are_its_unit_normal_facing_the_camera() {
        // The plane z = 1 + 0.5·X (metres, camera frame) seen through
        // fx = fy = 100, c = (8, 8): a pixel (u, v) looks along
        // ((u − 8)/100, (v − 8)/100, 1), so its depth is
        // z = 1 / (1 − 0.5·(u − 8)/100). The plane's normal is
        // (0.5, 0, −1)/√1.25 = (0.447, 0, −0.894) toward the camera.
        let k = Intrinsics::new(100.0, 100.0, 8.0, 8.0).unwrap();
        let s = 16;
        let mut metres: Vec<f64> = (0..s * s)
            .map(|i| 1.0 / (1.0 - 0.5 * ((i % s) as f64 - 8.0) / 100.0))
            .collect();
        // A hole: no normal there; its neighbours fall back to one-sided
        // differences and stay exact (the surface is planar).
        metres[5 * s + 5] = 0.0;
        let n = surface_normals(&metres, &k, s);
        let want = [0.5 / 1.25f32.sqrt(), 0.0, -1.0 / 1.25f32.sqrt()];
        for (i, v) in n.iter().enumerate() {
            if i == 5 * s + 5 {
                assert_eq!(*v, [0.0; 3]);
                continue;
            }
            for c in 0..3 {
                assert!((v[c] - want[c]).abs() < 1e-4, "pixel {i}: {v:?}");
            }
        }
    }

    #[test]
    fn an_occluder_reads_as_in_front_and_the_background_as_far() {
        use posekit_data::bop::Instance;
        use posekit_data::image_io::{DepthImage, Mask};
        use posekit_geometry::Pose;
        // 32×32 frame, depth in mm: background plane at 2 m, the object a
        // square at 1 m (columns 4..28, rows 4..28), an occluder at 0.9 m
        // over its right part (columns 20..32). The visible mask is the
        // object's unoccluded part.
        let n = 32;
        let mut depth = vec![2000u16; n * n];
        let mut visible = vec![false; n * n];
        for y in 4..28 {
            for x in 4..28 {
                depth[y * n + x] = 1000;
                visible[y * n + x] = true;
            }
        }
        for y in 0..n {
            for x in 20..n {
                depth[y * n + x] = 900;
                visible[y * n + x] = false;
            }
        }
        let frame = Frame {
            scene_id: 0,
            im_id: 0,
            rgb: image::RgbImage::new(n as u32, n as u32),
            depth: DepthImage {
                width: n,
                height: n,
                data: depth,
            },
            depth_scale: posekit_geometry::DepthScale::new(1e-3).unwrap(),
            intrinsics: Intrinsics::new(50.0, 50.0, 16.0, 16.0).unwrap(),
            instances: vec![Instance {
                obj_id: 1,
                pose: Pose::identity(),
                mask: None,
                mask_visib: Some(Mask {
                    width: n,
                    height: n,
                    data: visible,
                }),
                info: None,
            }],
        };
        // The visible box is 16 × 24 px; with context 1 the crop is its
        // 24 × 24 square, resampled 1:1 (crop_size 24): columns 0..24 of
        // the crop are frame columns 0..24, rows 4..28.
        let config = CropConfig {
            crop_size: 24,
            context: 1.0,
            min_visible_pixels: 10,
            look_alikes: Some(Vec::new()),
            ..CropConfig::default()
        };
        assert!(config.show_occluders);
        let at = |sample: &ClassifierSample, x: usize, y: usize| sample.depth[y * 24 + x];
        let shown = crop_instance(&frame, 0, 0, &config).unwrap().unwrap();
        // Object pixels sit at the median, 0; the background left of it
        // (crop column 1 = frame column 1, 2 m) is far; the occluder
        // (column 22 = frame column 22, 0.9 m) is 0.1 m = 2 units in front.
        assert!(at(&shown, 10, 10).abs() < 1e-6);
        assert_eq!(at(&shown, 1, 10), DEPTH_FAR);
        assert!(
            (at(&shown, 22, 10) + 2.0).abs() < 1e-4,
            "{}",
            at(&shown, 22, 10)
        );
        let hidden = crop_instance(
            &frame,
            0,
            0,
            &CropConfig {
                show_occluders: false,
                ..config
            },
        )
        .unwrap()
        .unwrap();
        assert_eq!(at(&hidden, 22, 10), DEPTH_FAR);
        assert_eq!(at(&hidden, 1, 10), DEPTH_FAR);
        // Runs saved before the field existed keep their crops.
        let old: CropConfig = serde_json::from_str(r#"{"crop_size": 64}"#).unwrap();
        assert!(!old.show_occluders);
    }

    #[test]
    fn architecture_fields_are_checked() {
        let crop = CropConfig::default();
        assert!(ClassifierArch::default().validate(&crop).is_ok());
        let arch: ClassifierArch = serde_json::from_str(r#"{"widths": [8, 8, 8, 8]}"#).unwrap();
        assert_eq!(arch.convs_per_stage, 1, "runs saved before the field");
        for bad in [
            ClassifierArch {
                convs_per_stage: 0,
                ..ClassifierArch::default()
            },
            ClassifierArch {
                widths: [8, 0, 8, 8],
                ..ClassifierArch::default()
            },
        ] {
            let e = bad.validate(&crop).unwrap_err().to_string();
            assert!(e.contains("model") && e.contains("at least 1"), "{e}");
        }
    }

    #[test]
    fn epoch_draws_repeat_the_look_alike_objects_crops() {
        let sample = |obj_id| ClassifierSample {
            color: Vec::new(),
            depth: Vec::new(),
            label: 0,
            source: (0, 0, 0),
            obj_id,
        };
        let data = ClassifierDataset {
            samples: [1, 6, 2, 7, 6].map(sample).to_vec(),
            crop_size: 16,
            relabelled: 0,
        };
        assert_eq!(
            epoch_draws(&data, &[6, 7], 3),
            [0, 1, 1, 1, 2, 3, 3, 3, 4, 4, 4]
        );
        assert_eq!(epoch_draws(&data, &[6, 7], 1), [0, 1, 2, 3, 4]);
        assert_eq!(epoch_draws(&data, &[], 3), [0, 1, 2, 3, 4]);
        let task = RgbdClassifierTask {
            train: data.clone(),
            valid: ClassifierDataset::default(),
            num_classes: 7,
            augment: None,
            epoch_draws: epoch_draws(&data, &[7], 2),
        };
        assert_eq!(task.train_len(), 6);
        assert_eq!(
            (0..6).map(|i| task.draw(i)).collect::<Vec<_>>(),
            [0, 1, 2, 3, 3, 4]
        );
    }

    #[test]
    fn normal_channels_follow_the_mirror_and_the_shift() {
        // One 16×16 sample whose normal x channel is +1 on the left half:
        // mirrored, the right half holds −1 (the x axis turned over).
        let s = 16;
        let mut depth = vec![0.0f32; 4 * s * s];
        for i in 0..s * s {
            if i % s < 8 {
                depth[s * s + i] = 1.0;
            }
        }
        let sample = ClassifierSample {
            color: vec![0.0; 3 * s * s],
            depth,
            label: 0,
            source: (0, 0, 0),
            obj_id: 1,
        };
        let data = ClassifierDataset {
            samples: vec![sample],
            crop_size: s,
            relabelled: 0,
        };
        let augment = ClassifierAugment {
            flip: true,
            max_shift: 0,
            brightness: 0.0,
        };
        let d = posekit_nn::testing::test_device();
        // Draw until a mirrored batch comes (probability ½ each).
        for seed in 0..64 {
            let mut rng = <StdRng as rand::SeedableRng>::seed_from_u64(seed);
            let batch = make_batch(&data, &[0], Some((&augment, &mut rng)), &d);
            assert_eq!(batch.depth.dims(), [1, 4, s, s]);
            let v: Vec<f32> = batch.depth.into_data().try_into_vec().unwrap();
            let nx = &v[s * s..2 * s * s];
            if nx[0] == 1.0 {
                continue; // not mirrored
            }
            assert!(nx.iter().enumerate().all(|(i, &x)| if i % s < 8 {
                x == 0.0
            } else {
                x == -1.0
            }));
            return;
        }
        panic!("no mirrored batch in 64 draws");
    }
}
