use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_data::bop::{BopDataset, Frame, LookAlike};
use posekit_data::ply::Mesh;
use posekit_data::targets::crop_frame;
use posekit_geometry::points::PointIndex;
use posekit_models::ConfigError;
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};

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
    /// view classes: "cup" and "back of cup" (the UAV-system paper).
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
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        if self.crop_size < 16 {
            return Err(ConfigError::new(
                "crop.crop_size",
                format!("{} must be at least 16", self.crop_size),
            ));
        }
        if !(self.context.is_finite() && self.context >= 1.0) {
            return Err(ConfigError::new(
                "crop.context",
                format!("{} must be at least 1", self.context),
            ));
        }
        if !(self.depth_unit_m.is_finite() && self.depth_unit_m > 0.0) {
            return Err(ConfigError::new(
                "crop.depth_unit_m",
                format!("{} must be positive", self.depth_unit_m),
            ));
        }
        if !(self.part_distance_m.is_finite() && self.part_distance_m > 0.0) {
            return Err(ConfigError::new(
                "crop.part_distance_m",
                format!("{} must be positive", self.part_distance_m),
            ));
        }
        if !(0.0..=1.0).contains(&self.part_min_share) {
            return Err(ConfigError::new(
                "crop.part_min_share",
                format!("{} must lie in [0, 1]", self.part_min_share),
            ));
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
pub(super) fn look_alike_pairs(ds: &BopDataset, config: &CropConfig) -> Result<Vec<LookAlike>> {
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
pub(super) fn surface_normals(
    metres: &[f64],
    k: &posekit_geometry::Intrinsics,
    s: usize,
) -> Vec<[f32; 3]> {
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
