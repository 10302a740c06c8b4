use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use image::{Luma, Rgb, RgbImage};
use imageproc::geometric_transformations::{Border, Interpolation, Projection, warp_into};
use nalgebra::{Point2, Point3};
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, Frame};
use posekit_geometry::points::{FpsStart, farthest_point_sampling};
use posekit_geometry::{Intrinsics, Pose, Symmetries};
use posekit_metrics::model::ObjectModel;
use posekit_models::ConfigError;
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::evaluate::{load_object_model, object_symmetries};
use crate::tasks::common::extend_imagenet_planes;
pub use posekit_models::keypoint_voting::KeypointInputConfig;

/// How keypoints are chosen on each model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointSettings {
    /// Keypoints per object. \[PAPER\] 8.
    pub num_keypoints: usize,
    /// Add the bounding-box centre as a last keypoint. \[VAGUE\]; the
    /// paper's `k × 2 × m` with 8 keypoints: off.
    pub include_centre: bool,
    /// Project a symmetric object's keypoints from its canonical pose
    /// (among the poses its declared symmetries make equivalent, the one
    /// whose rotation is closest to the camera's:
    /// [`posekit_geometry::Symmetries::canonical_pose`]), not from the
    /// annotated one. \[EXT\]: on. Two views that look the same then get
    /// the same keypoint targets, so the network can learn them; the pose
    /// PnP recovers is one of the equivalent ones, which ADD-S scores as
    /// the annotated one. Off is the paper's (the keypoints of a box seen
    /// turned by 180° land elsewhere, and the network learns their mean).
    pub canonical_symmetric: bool,
}

impl Default for KeypointSettings {
    fn default() -> Self {
        Self {
            num_keypoints: 8,
            include_centre: false,
            canonical_symmetric: true,
        }
    }
}

impl KeypointSettings {
    /// The keypoints of a model (`points` in metres, object frame).
    pub fn keypoints(&self, points: &[Point3<f64>]) -> Result<Vec<Point3<f64>>> {
        let fps = if self.include_centre {
            self.num_keypoints - 1
        } else {
            self.num_keypoints
        };
        let geom = |e: posekit_geometry::GeometryError| TrainError::Config {
            field: "keypoints".into(),
            reason: format!("the model's points: {e}"),
        };
        let idx =
            farthest_point_sampling(points, fps, FpsStart::BoundingBoxCentre).map_err(geom)?;
        let mut out: Vec<Point3<f64>> = idx.into_iter().map(|i| points[i]).collect();
        if self.include_centre {
            let bb = posekit_geometry::points::Aabb::from_points(points).map_err(geom)?;
            out.push(bb.centre());
        }
        Ok(out)
    }

    /// Checks the value ranges.
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        if self.num_keypoints < 4 {
            return Err(ConfigError::new(
                "keypoints.num_keypoints",
                format!("{} is too few for PnP (at least 4)", self.num_keypoints),
            ));
        }
        Ok(())
    }
}

/// One instance of a sample.
#[derive(Debug, Clone, PartialEq)]
pub struct SampleInstance {
    /// Its class (1-based; 0 is the background).
    pub class: u8,
    /// Its object.
    pub obj_id: u32,
    /// Its keypoints at the input scale, pixels.
    pub keypoints: Vec<Point2<f64>>,
    /// Its pose (object → camera, metres).
    pub pose: Pose,
}

/// One frame at the input size.
#[derive(Debug, Clone)]
pub struct KeypointSample {
    /// Colour.
    pub rgb: RgbImage,
    /// Instance of every pixel (0 = none, `i + 1` = `instances[i]`).
    pub instance_map: Vec<u8>,
    /// The visible instances of the run's objects.
    pub instances: Vec<SampleInstance>,
    /// Intrinsics at the input scale.
    pub intrinsics: Intrinsics,
    /// Input width over the frame's own width.
    pub scale: f64,
    /// Scene and image ids.
    pub source: (u32, u32),
}

/// The frames of a split with their keypoint targets.
#[derive(Debug)]
pub struct KeypointDataset {
    /// Frames.
    pub samples: Vec<KeypointSample>,
    /// Object id of class `k` at `class_ids[k − 1]`.
    pub class_ids: Vec<u32>,
    /// Keypoints of each class's object (object frame, metres).
    pub keypoints: Vec<Vec<Point3<f64>>>,
    /// Evaluation model of each class's object (empty for a set made
    /// without a dataset).
    pub models: Vec<ObjectModel>,
    /// The symmetries the keypoint targets are canonical under (one per
    /// class; empty: the annotated poses are used as they are).
    pub symmetries: Vec<Symmetries>,
}

/// Instances smaller than this many visible pixels at the input scale are
/// background in the targets and are not evaluated.
const MIN_INSTANCE_PIXELS: usize = 20;

impl KeypointDataset {
    /// Every frame of split `split` of BOP dataset `root`, for the objects
    /// `class_ids`.
    pub fn from_bop(
        root: &Path,
        split: &str,
        class_ids: &[u32],
        settings: &KeypointSettings,
        input: &KeypointInputConfig,
    ) -> Result<Self> {
        settings.validate()?;
        input.validate()?;
        if class_ids.is_empty() || class_ids.len() > 254 {
            return Err(TrainError::Config {
                field: "objects".into(),
                reason: format!("{} objects; 1 to 254 are needed", class_ids.len()),
            });
        }
        let ds = BopDataset::open(root)?;
        let models = class_ids
            .iter()
            .map(|&id| load_object_model(&ds, id))
            .collect::<Result<Vec<_>>>()?;
        let keypoints = models
            .iter()
            .map(|m| settings.keypoints(m.points_m()))
            .collect::<Result<Vec<_>>>()?;
        let symmetries = if settings.canonical_symmetric {
            object_symmetries(&ds, class_ids)?
        } else {
            Vec::new()
        };
        let mut out = Self {
            samples: Vec::new(),
            class_ids: class_ids.to_vec(),
            keypoints,
            models,
            symmetries,
        };
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                out.push_frame(&scene.load_frame(im)?, input)?;
            }
        }
        if out.samples.is_empty() {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: "no frame".into(),
            });
        }
        Ok(out)
    }

    /// Resamples `frame` to the input size and adds it.
    pub fn push_frame(&mut self, frame: &Frame, input: &KeypointInputConfig) -> Result<()> {
        let keypoints = &self.keypoints;
        let symmetries = &self.symmetries;
        let r = crate::tasks::common::resample_frame(
            frame,
            &self.class_ids,
            [input.width, input.height],
            MIN_INSTANCE_PIXELS,
            |class, inst, k| {
                let target = symmetries
                    .get(class)
                    .map_or(inst.pose, |s| s.canonical_pose(&inst.pose));
                let cam = target.transform_points(&keypoints[class]);
                (cam.iter().all(|p| p.z > 0.0)).then(|| {
                    let kps: Vec<Point2<f64>> =
                        cam.iter().map(|p| k.project_unchecked(p)).collect();
                    (inst.obj_id, kps, inst.pose)
                })
            },
        )?;
        self.samples.push(KeypointSample {
            instances: r
                .kept
                .into_iter()
                .map(|(class, _, (obj_id, keypoints, pose))| SampleInstance {
                    class,
                    obj_id,
                    keypoints,
                    pose,
                })
                .collect(),
            rgb: r.crop.rgb,
            instance_map: r.instance_map,
            intrinsics: r.crop.intrinsics,
            scale: input.width as f64 / frame.width() as f64,
            source: (frame.scene_id, frame.im_id),
        });
        Ok(())
    }

    /// The class of every pixel of every sample, for the class weights.
    pub fn label_maps(&self) -> Vec<Vec<u8>> {
        self.samples
            .iter()
            .map(|s| {
                let classes: Vec<u8> = s.instances.iter().map(|t| t.class).collect();
                crate::tasks::common::instance_classes(&s.instance_map, &classes)
            })
            .collect()
    }

    /// Classes with the background.
    pub fn num_classes(&self) -> usize {
        self.class_ids.len() + 1
    }

    /// Keypoints per object.
    pub fn num_keypoints(&self) -> usize {
        self.keypoints.first().map_or(0, Vec::len)
    }
}

/// Label-consistent augmentation of training frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointAugment {
    /// Largest rotation about the image centre, degrees. \[EXT\] PVNet: 30.
    pub max_rotation_deg: f64,
    /// Scale range. \[EXT\] PVNet-like: 0.8–1.2.
    pub scale: (f64, f64),
    /// Largest shift, as a share of the image size. \[EXT\] 0.1.
    pub max_shift: f64,
    /// Colour jitter (`null` = off). \[EXT\]
    pub color: Option<PhotometricConfig>,
    /// Train on crops around one instance at the frame's own scale
    /// (`null`: the whole frame, moved by the rotation, scale and shift
    /// above). \[EXT\] PVNet's LINEMOD training: a crop around the object,
    /// turned and scaled about it.
    pub crop: Option<KeypointCrop>,
}

impl Default for KeypointAugment {
    fn default() -> Self {
        Self {
            max_rotation_deg: 30.0,
            scale: (0.8, 1.2),
            max_shift: 0.1,
            color: Some(PhotometricConfig::default()),
            crop: None,
        }
    }
}

impl KeypointAugment {
    /// Checks the value ranges (the crop's too).
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        let (lo, hi) = self.scale;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(ConfigError::new(
                "augment.scale",
                format!("({lo}, {hi}) must satisfy 0 < low ≤ high"),
            ));
        }
        if !(self.max_rotation_deg.is_finite() && self.max_shift.is_finite()) {
            return Err(ConfigError::new(
                "augment",
                "max_rotation_deg and max_shift must be finite",
            ));
        }
        self.crop.as_ref().map_or(Ok(()), KeypointCrop::validate)
    }
}

/// Training crops around an instance (PVNet's LINEMOD regime): the frame is
/// turned by up to [`KeypointAugment::max_rotation_deg`] and scaled by
/// [`KeypointAugment::scale`] about the centre of a randomly chosen
/// instance's visible pixels, and a `width × height` window is cut around
/// that centre, moved by up to `max_offset` of its size, so the object is
/// seen at the frame's own resolution, anywhere in the window and
/// sometimes cut by its border.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KeypointCrop {
    /// Window width, pixels (a multiple of 32, the network's coarsest
    /// stride).
    pub width: usize,
    /// Window height, pixels (a multiple of 32).
    pub height: usize,
    /// Largest move of the instance's centre from the window's, as a share
    /// of the window's size on each axis.
    pub max_offset: f64,
    /// Share of the crops centred anywhere in the frame instead (they show
    /// the clutter and background a crop around the object rarely holds,
    /// which the network meets when it runs on whole frames).
    pub context_share: f64,
}

impl Default for KeypointCrop {
    fn default() -> Self {
        Self {
            width: 128,
            height: 128,
            max_offset: 0.25,
            context_share: 0.0,
        }
    }
}

impl KeypointCrop {
    /// Checks the value ranges.
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        if self.width == 0
            || self.height == 0
            || !self.width.is_multiple_of(32)
            || !self.height.is_multiple_of(32)
        {
            return Err(ConfigError::new(
                "augment.crop",
                format!(
                    "{}×{} must be positive multiples of 32",
                    self.width, self.height
                ),
            ));
        }
        if !(0.0..=0.5).contains(&self.max_offset) {
            return Err(ConfigError::new(
                "augment.crop.max_offset",
                format!("{} must be within [0, 0.5]", self.max_offset),
            ));
        }
        if !(0.0..=1.0).contains(&self.context_share) {
            return Err(ConfigError::new(
                "augment.crop.context_share",
                format!("{} must be within [0, 1]", self.context_share),
            ));
        }
        Ok(())
    }
}

/// Sample `s`'s colour `rgb` (its own or jittered) and instance map warped
/// by `proj` into a `w × h` image (bilinear and nearest, zero outside).
fn warp_sample(
    s: &KeypointSample,
    rgb: &RgbImage,
    proj: Projection,
    (w, h): (usize, usize),
) -> (RgbImage, Vec<u8>) {
    let mut img = RgbImage::new(w as u32, h as u32);
    warp_into(
        rgb,
        proj,
        Interpolation::Bilinear,
        Border::Constant(Rgb([0, 0, 0])),
        &mut img,
    );
    let gray = image::GrayImage::from_raw(s.rgb.width(), s.rgb.height(), s.instance_map.clone())
        .expect("the instance map has the image's size");
    let mut map = image::GrayImage::new(w as u32, h as u32);
    warp_into(
        &gray,
        proj,
        Interpolation::Nearest,
        Border::Constant(Luma([0u8])),
        &mut map,
    );
    (img, map.into_raw())
}

/// A batch on the device.
#[derive(Debug, Clone)]
pub struct KeypointBatch {
    /// ImageNet-normalised colour `[B, 3, H, W]`.
    pub rgb: Tensor<4>,
    /// Class labels `[B, H, W]`.
    pub labels: Tensor<3, Int>,
    /// For each pixel, the channels of its class in the vector output:
    /// `(class − 1)·2K + j`, `[B, 2K, H, W]` (0 on the background).
    pub channels: Tensor<4, Int>,
    /// Object pixels `[B, 1, H, W]` (0/1).
    pub mask: Tensor<4>,
    /// Unit directions to the pixel's instance keypoints `[B, 2K, H, W]`.
    pub directions: Tensor<4>,
    /// The pixel's instance keypoints `[B, 2K, H, W]`, pixels.
    pub keypoints: Tensor<4>,
}

/// The 3×3 matrix (row-major, source → output pixels) of a random
/// rotation about the image centre, scale and shift.
pub(super) fn random_affine(
    aug: &KeypointAugment,
    w: usize,
    h: usize,
    rng: &mut StdRng,
) -> [f64; 9] {
    let (a, s) = random_turn(aug, rng);
    let tx = aug.max_shift * w as f64 * rng.random_range(-1.0..=1.0);
    let ty = aug.max_shift * h as f64 * rng.random_range(-1.0..=1.0);
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    turn_about((cx, cy), (cx + tx, cy + ty), a, s)
}

/// A random angle (radians) and scale within `aug`'s limits.
fn random_turn(aug: &KeypointAugment, rng: &mut StdRng) -> (f64, f64) {
    let a = aug.max_rotation_deg.to_radians() * rng.random_range(-1.0..=1.0);
    let (lo, hi) = aug.scale;
    let s = if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    };
    (a, s)
}

/// The 3×3 matrix (row-major) that turns by `a` and scales by `s` about
/// source point `from` and puts it at output point `to`:
/// `p' = R·S·(p − from) + to`.
fn turn_about(from: (f64, f64), to: (f64, f64), a: f64, s: f64) -> [f64; 9] {
    let (c, sn) = (s * a.cos(), s * a.sin());
    [
        c,
        -sn,
        to.0 - c * from.0 + sn * from.1,
        sn,
        c,
        to.1 - sn * from.0 - c * from.1,
        0.0,
        0.0,
        1.0,
    ]
}

/// The matrix of a training crop of sample `s` (`crop`'s window; `aug`'s
/// rotation and scale about the centre of a random instance's visible
/// pixels, or of the frame when it has none; a random point of the frame
/// for [`KeypointCrop::context_share`] of the crops).
pub(super) fn random_crop(
    s: &KeypointSample,
    aug: &KeypointAugment,
    crop: &KeypointCrop,
    rng: &mut StdRng,
) -> [f64; 9] {
    let (w, h) = (s.rgb.width() as usize, s.rgb.height() as usize);
    let context = crop.context_share > 0.0 && rng.random_bool(crop.context_share);
    let centre = if context {
        (
            rng.random_range(0.0..w as f64),
            rng.random_range(0.0..h as f64),
        )
    } else if s.instances.is_empty() {
        ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0)
    } else {
        let slot = rng.random_range(1..=s.instances.len()) as u8;
        let (mut sx, mut sy, mut n) = (0.0, 0.0, 0usize);
        for (q, _) in s
            .instance_map
            .iter()
            .enumerate()
            .filter(|(_, m)| **m == slot)
        {
            sx += (q % w) as f64;
            sy += (q / w) as f64;
            n += 1;
        }
        (sx / n.max(1) as f64, sy / n.max(1) as f64)
    };
    let (a, scale) = random_turn(aug, rng);
    let (cw, ch) = (crop.width as f64, crop.height as f64);
    let to = (
        (cw - 1.0) / 2.0 + crop.max_offset * cw * rng.random_range(-1.0..=1.0),
        (ch - 1.0) / 2.0 + crop.max_offset * ch * rng.random_range(-1.0..=1.0),
    );
    turn_about(centre, to, a, scale)
}

/// The batch of samples `indices`, augmented when `augment` is given (with
/// [`KeypointAugment::crop`], crops of that size; otherwise whole frames).
pub fn make_batch(
    data: &KeypointDataset,
    indices: &[usize],
    augment: Option<&KeypointAugment>,
    rng: &mut StdRng,
    device: &Device,
) -> KeypointBatch {
    let first = &data.samples[indices[0]].rgb;
    let crop = augment.and_then(|a| a.crop.as_ref());
    let (w, h) = match crop {
        Some(c) => (c.width, c.height),
        None => (first.width() as usize, first.height() as usize),
    };
    let (b, k) = (indices.len(), data.num_keypoints());
    let plane = w * h;
    let mut rgb = Vec::with_capacity(b * 3 * plane);
    let mut labels = Vec::with_capacity(b * plane);
    let mut channels = vec![0i64; b * 2 * k * plane];
    let mut mask = vec![0f32; b * plane];
    let mut directions = vec![0f32; b * 2 * k * plane];
    let mut keypoints = vec![0f32; b * 2 * k * plane];
    for (n, &i) in indices.iter().enumerate() {
        let s = &data.samples[i];
        let mut kps: Vec<Vec<Point2<f64>>> =
            s.instances.iter().map(|t| t.keypoints.clone()).collect();
        let (img, map) = match augment {
            Some(a) => {
                // Colour jitter before a whole-frame warp, after a crop's
                // (fewer pixels).
                let mut src = None;
                if crop.is_none()
                    && let Some(color) = &a.color
                {
                    let mut img = s.rgb.clone();
                    photometric(&mut img, color, rng);
                    src = Some(img);
                }
                let m = match crop {
                    Some(c) => random_crop(s, a, c, rng),
                    None => random_affine(a, w, h, rng),
                };
                let (mut img, map) = match Projection::from_matrix(m.map(|v| v as f32)) {
                    Some(proj) => {
                        for p in kps.iter_mut().flatten() {
                            *p = Point2::new(
                                m[0] * p.x + m[1] * p.y + m[2],
                                m[3] * p.x + m[4] * p.y + m[5],
                            );
                        }
                        warp_sample(s, src.as_ref().unwrap_or(&s.rgb), proj, (w, h))
                    }
                    None => (src.unwrap_or_else(|| s.rgb.clone()), s.instance_map.clone()),
                };
                if crop.is_some()
                    && let Some(color) = &a.color
                {
                    photometric(&mut img, color, rng);
                }
                (img, map)
            }
            None => (s.rgb.clone(), s.instance_map.clone()),
        };
        extend_imagenet_planes(&mut rgb, &img);
        for q in 0..plane {
            let slot = usize::from(map[q]);
            let Some(inst) = slot.checked_sub(1).and_then(|t| s.instances.get(t)) else {
                labels.push(0i64);
                continue;
            };
            labels.push(i64::from(inst.class));
            mask[n * plane + q] = 1.0;
            let (px, py) = ((q % w) as f64, (q / w) as f64);
            let base = usize::from(inst.class - 1) * 2 * k;
            for (j, kp) in kps[slot - 1].iter().enumerate() {
                let (dx, dy) = (kp.x - px, kp.y - py);
                let norm = (dx * dx + dy * dy).sqrt();
                for (c, (d, v)) in [(dx, kp.x), (dy, kp.y)].into_iter().enumerate() {
                    let at = (n * 2 * k + 2 * j + c) * plane + q;
                    channels[at] = (base + 2 * j + c) as i64;
                    keypoints[at] = v as f32;
                    if norm > 1e-9 {
                        directions[at] = (d / norm) as f32;
                    }
                }
            }
        }
    }
    let t4 =
        |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [b, c, h, w]), device);
    KeypointBatch {
        rgb: t4(rgb, 3),
        labels: Tensor::from_data(TensorData::new(labels, [b, h, w]), device),
        channels: Tensor::from_data(TensorData::new(channels, [b, 2 * k, h, w]), device),
        mask: t4(mask, 1),
        directions: t4(directions, 2 * k),
        keypoints: t4(keypoints, 2 * k),
    }
}
