use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_data::bop::{BopDataset, Frame, LookAlike};
use posekit_data::ply::Mesh;
use posekit_geometry::points::PointIndex;
use posekit_models::rgbd_classifier::{ClassifierSample, CropConfig, DEPTH_FAR, crop_instance};
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};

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
