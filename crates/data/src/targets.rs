//! Training targets computed from loaded frames (pure functions; the data
//! side of clean-pvnet's stage split):
//!
//! - object crops with the intrinsics updated ([`crop_frame`]);
//! - DenseFusion samples: N masked pixels with depth (wrap-around padding
//!   when fewer), their point cloud, model points and target points
//!   ([`densefusion_sample`]; DenseFusion `datasets/*/dataset.py`);
//! - per-pixel unit vectors to projected keypoints ([`keypoint_vector_field`],
//!   PVNet `compute_vertex`);
//! - per-pixel centre direction, centre depth and quaternion targets
//!   ([`centre_targets`], PoseCNN / EfficientPose style);
//! - per-class label maps ([`label_map`]).
//!
//! Dense targets are row-major `f32` planes, channel-major (`[C, H, W]`).

use nalgebra::{Point2, Point3};
use posekit_geometry::{Intrinsics, Pose};
use rand::Rng;

use crate::bop::Frame;
use crate::error::{DatasetError, Result};
use crate::image_io::{DepthImage, Mask, RgbImage};

/// A resampled window of a frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Crop {
    /// Colour, bilinear.
    pub rgb: RgbImage,
    /// Raw depth, nearest neighbour (depth is never interpolated across edges).
    pub depth: DepthImage,
    /// One visible mask per frame instance, nearest neighbour.
    pub masks: Vec<Mask>,
    /// Intrinsics of the crop.
    pub intrinsics: Intrinsics,
}

/// The whole of `frame` resampled to `out_width × out_height`
/// ([`crop_frame`] of the full image).
///
/// # Errors
/// As [`crop_frame`].
pub fn resize_frame(frame: &Frame, out_width: usize, out_height: usize) -> Result<Crop> {
    let window = [0.0, 0.0, frame.width() as f64, frame.height() as f64];
    crop_frame(frame, window, out_width, out_height)
}

/// Crops `window = [x0, y0, width, height]` and resamples it to
/// `out_width × out_height`: the crop starts at source pixel `(x0, y0)` (a
/// pixel index, may be fractional or negative) and spans `width × height`
/// source pixels; outside the image is black / zero. Uses the pixel-centre
/// convention of [`Intrinsics::crop_and_resize`].
pub fn crop_frame(
    frame: &Frame,
    window: [f64; 4],
    out_width: usize,
    out_height: usize,
) -> Result<Crop> {
    let [x0, y0, width, height] = window;
    if out_width == 0 || out_height == 0 {
        return Err(DatasetError::Config {
            field: "crop size",
            reason: "must be positive".into(),
        });
    }
    let intrinsics = frame
        .intrinsics
        .crop_and_resize(x0, y0, width, height, out_width as f64, out_height as f64)
        .map_err(|e| DatasetError::Config {
            field: "crop window",
            reason: e.to_string(),
        })?;
    let (sx, sy) = (width / out_width as f64, height / out_height as f64);
    // Source position of output pixel centre (x, y).
    let r = resample(frame, out_width, out_height, |x, y| {
        (x0 + (x + 0.5) * sx - 0.5, y0 + (y + 0.5) * sy - 0.5)
    });
    let masks = r
        .masks
        .into_iter()
        .map(|(full, visib)| {
            visib
                .or(full)
                .unwrap_or_else(|| Mask::new(out_width, out_height))
        })
        .collect();
    let (rgb, depth) = (r.rgb, r.depth);
    Ok(Crop {
        rgb,
        depth,
        masks,
        intrinsics,
    })
}

/// A frame's images resampled through a pixel map.
pub(crate) struct Resampled {
    pub rgb: RgbImage,
    pub depth: DepthImage,
    /// `(full, visible)` per instance, where the frame has them.
    pub masks: Vec<(Option<Mask>, Option<Mask>)>,
}

/// Resamples colour (bilinear), depth and masks (nearest) so that output
/// pixel `(x, y)` shows the frame at `src(x, y)`; outside is black / zero.
pub(crate) fn resample(
    frame: &Frame,
    out_width: usize,
    out_height: usize,
    src: impl Fn(f64, f64) -> (f64, f64),
) -> Resampled {
    let (w, h) = (frame.width(), frame.height());
    let nearest = |u: f64, v: f64| -> Option<usize> {
        let (i, j) = (u.round(), v.round());
        (i >= 0.0 && j >= 0.0 && (i as usize) < w && (j as usize) < h)
            .then(|| j as usize * w + i as usize)
    };
    let rgb = RgbImage::from_fn(out_width as u32, out_height as u32, |x, y| {
        let (u, v) = src(x as f64, y as f64);
        image::Rgb(bilinear_rgb(&frame.rgb, u, v))
    });
    let n = out_width * out_height;
    let mut depth = DepthImage {
        width: out_width,
        height: out_height,
        data: vec![0; n],
    };
    let blank = || Mask::new(out_width, out_height);
    let mut masks: Vec<(Option<Mask>, Option<Mask>)> = frame
        .instances
        .iter()
        .map(|i| {
            (
                i.mask.as_ref().map(|_| blank()),
                i.mask_visib.as_ref().map(|_| blank()),
            )
        })
        .collect();
    for y in 0..out_height {
        for x in 0..out_width {
            let (u, v) = src(x as f64, y as f64);
            let Some(i) = nearest(u, v) else { continue };
            let o = y * out_width + x;
            depth.data[o] = frame.depth.data[i];
            for ((full, visib), inst) in masks.iter_mut().zip(&frame.instances) {
                if let (Some(m), Some(src_m)) = (full.as_mut(), inst.mask.as_ref()) {
                    m.data[o] = src_m.data[i];
                }
                if let (Some(m), Some(src_m)) = (visib.as_mut(), inst.mask_visib.as_ref()) {
                    m.data[o] = src_m.data[i];
                }
            }
        }
    }
    Resampled { rgb, depth, masks }
}

/// Bilinear colour at a continuous position (pixel centres at integers;
/// black outside the image).
pub(crate) fn bilinear_rgb(img: &RgbImage, u: f64, v: f64) -> [u8; 3] {
    let (w, h) = (img.width() as i64, img.height() as i64);
    let (fu, fv) = (u.floor(), v.floor());
    let (du, dv) = (u - fu, v - fv);
    let mut acc = [0.0f64; 3];
    for (oy, wy) in [(0, 1.0 - dv), (1, dv)] {
        for (ox, wx) in [(0, 1.0 - du), (1, du)] {
            let (x, y) = (fu as i64 + ox, fv as i64 + oy);
            if x >= 0 && y >= 0 && x < w && y < h {
                let p = img.get_pixel(x as u32, y as u32).0;
                for c in 0..3 {
                    acc[c] += wx * wy * p[c] as f64;
                }
            }
        }
    }
    acc.map(|c| c.round().clamp(0.0, 255.0) as u8)
}

/// One DenseFusion training sample.
#[derive(Debug, Clone, PartialEq)]
pub struct DenseFusionSample {
    /// Row-major pixel indices (into the frame) of the chosen points.
    pub choose: Vec<usize>,
    /// Their back-projected camera-frame points, metres.
    pub cloud: Vec<Point3<f64>>,
    /// Model points in the object frame, metres.
    pub model_points: Vec<Point3<f64>>,
    /// The model points moved by the ground-truth pose.
    pub target_points: Vec<Point3<f64>>,
}

/// Builds a DenseFusion sample for instance `index` of `frame`: the visible
/// mask pixels with depth, `num_points` of them drawn without replacement,
/// or all of them repeated cyclically (numpy `pad(mode="wrap")`) when there
/// are fewer; and `num_model_points` random model points (all, cycled, if
/// the model is smaller).
///
/// Fails when the instance has no mask or no masked pixel with depth.
pub fn densefusion_sample<R: Rng + ?Sized>(
    frame: &Frame,
    index: usize,
    model_points_m: &[Point3<f64>],
    num_points: usize,
    num_model_points: usize,
    rng: &mut R,
) -> Result<DenseFusionSample> {
    let where_ = || {
        format!(
            "scene {} image {} instance {index}",
            frame.scene_id, frame.im_id
        )
    };
    let inst = frame
        .instances
        .get(index)
        .ok_or_else(|| DatasetError::Config {
            field: "instance index",
            reason: format!("{} has no such instance", where_()),
        })?;
    let mask = inst
        .mask_visib
        .as_ref()
        .or(inst.mask.as_ref())
        .ok_or_else(|| DatasetError::Config {
            field: "mask",
            reason: format!("{} has no mask", where_()),
        })?;
    if model_points_m.is_empty() || num_points == 0 || num_model_points == 0 {
        return Err(DatasetError::Config {
            field: "densefusion_sample",
            reason: "model points and sample sizes must be non-empty".into(),
        });
    }
    let valid: Vec<usize> = (0..mask.data.len())
        .filter(|&i| mask.data[i] && frame.depth.data[i] > 0)
        .collect();
    if valid.is_empty() {
        return Err(DatasetError::Config {
            field: "mask",
            reason: format!("{}: no masked pixel has depth", where_()),
        });
    }
    let choose: Vec<usize> = choose_wrapped(valid.len(), num_points, rng)
        .into_iter()
        .map(|k| valid[k])
        .collect();
    let w = frame.width();
    let cloud = choose
        .iter()
        .map(|&i| {
            let z = frame.depth.data[i] as f64 * frame.depth_scale.metres_per_unit;
            frame
                .intrinsics
                .back_project(&Point2::new((i % w) as f64, (i / w) as f64), z)
        })
        .collect();
    let model_points: Vec<Point3<f64>> =
        choose_wrapped(model_points_m.len(), num_model_points, rng)
            .into_iter()
            .map(|k| model_points_m[k])
            .collect();
    let target_points = inst.pose.transform_points(&model_points);
    Ok(DenseFusionSample {
        choose,
        cloud,
        model_points,
        target_points,
    })
}

/// DenseFusion's choice of `n` of `available` items: `n` distinct ones at
/// random when there are enough, otherwise all of them repeated cyclically
/// (numpy `pad(mode="wrap")`). Empty when `available` is 0.
pub fn choose_wrapped<R: Rng + ?Sized>(available: usize, n: usize, rng: &mut R) -> Vec<usize> {
    if available == 0 {
        Vec::new()
    } else if available >= n {
        rand::seq::index::sample(rng, available, n).into_vec()
    } else {
        (0..n).map(|k| k % available).collect()
    }
}

/// PVNet's vertex field: for each keypoint `k` (pixels), the unit vector
/// from every mask pixel to the keypoint, `[2K, H, W]` (x then y per
/// keypoint), zero outside the mask and at the keypoint itself.
pub fn keypoint_vector_field(mask: &Mask, keypoints_2d: &[Point2<f64>]) -> Vec<f32> {
    let (w, h) = (mask.width, mask.height);
    let plane = w * h;
    let mut out = vec![0.0f32; 2 * keypoints_2d.len() * plane];
    for (k, kp) in keypoints_2d.iter().enumerate() {
        for i in (0..plane).filter(|&i| mask.data[i]) {
            let (dx, dy) = (kp.x - (i % w) as f64, kp.y - (i / w) as f64);
            let n = (dx * dx + dy * dy).sqrt();
            if n > 1e-12 {
                out[2 * k * plane + i] = (dx / n) as f32;
                out[(2 * k + 1) * plane + i] = (dy / n) as f32;
            }
        }
    }
    out
}

/// Centre-voting targets of a frame (PoseCNN / EfficientPose style).
#[derive(Debug, Clone, PartialEq)]
pub struct CentreTargets {
    /// Unit direction to the projected object centre, `[2, H, W]`.
    pub direction: Vec<f32>,
    /// Camera-frame depth of the object centre (`t_z`), metres, `[H, W]`.
    pub depth: Vec<f32>,
    /// Object rotation as a canonical quaternion `[w, x, y, z]`, `[4, H, W]`.
    pub quaternion: Vec<f32>,
    /// 1 where a visible instance is, `[H, W]`.
    pub weight: Vec<f32>,
}

/// Per-pixel centre targets from each instance's visible mask (later
/// instances win on overlapping masks, which visible masks do not have).
/// Instances whose centre projects behind the camera are skipped.
pub fn centre_targets(frame: &Frame) -> CentreTargets {
    let (w, h) = (frame.width(), frame.height());
    let plane = w * h;
    let mut t = CentreTargets {
        direction: vec![0.0; 2 * plane],
        depth: vec![0.0; plane],
        quaternion: vec![0.0; 4 * plane],
        weight: vec![0.0; plane],
    };
    for inst in &frame.instances {
        let Some(mask) = inst.mask_visib.as_ref().or(inst.mask.as_ref()) else {
            continue;
        };
        let Ok(c) = frame
            .intrinsics
            .project(&Point3::from(inst.pose.translation))
        else {
            continue;
        };
        let q = inst.pose.quat();
        for i in (0..plane).filter(|&i| mask.data[i]) {
            let (dx, dy) = (c.x - (i % w) as f64, c.y - (i / w) as f64);
            let n = (dx * dx + dy * dy).sqrt().max(1e-12);
            t.direction[i] = (dx / n) as f32;
            t.direction[plane + i] = (dy / n) as f32;
            t.depth[i] = inst.pose.translation.z as f32;
            for (ch, v) in q.iter().enumerate() {
                t.quaternion[ch * plane + i] = *v as f32;
            }
            t.weight[i] = 1.0;
        }
    }
    t
}

/// A label map: `class_of(obj_id)` on each instance's visible mask, 0
/// elsewhere.
pub fn label_map(frame: &Frame, class_of: impl Fn(u32) -> u8) -> Vec<u8> {
    let mut out = vec![0u8; frame.width() * frame.height()];
    for inst in &frame.instances {
        if let Some(mask) = inst.mask_visib.as_ref().or(inst.mask.as_ref()) {
            let c = class_of(inst.obj_id);
            for (o, m) in out.iter_mut().zip(&mask.data) {
                if *m {
                    *o = c;
                }
            }
        }
    }
    out
}

/// The projections of `keypoints` (object frame) under `pose`.
pub fn project_keypoints(
    pose: &Pose,
    keypoints: &[Point3<f64>],
    intrinsics: &Intrinsics,
) -> Result<Vec<Point2<f64>>> {
    intrinsics
        .project_points(&pose.transform_points(keypoints))
        .map_err(|e| DatasetError::Config {
            field: "keypoints",
            reason: e.to_string(),
        })
}

/// One connected region of a label map.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelRegion {
    /// The object id of its pixels.
    pub obj_id: u32,
    /// Its pixels.
    pub mask: Mask,
    /// Its tight box, pixels (`x2`, `y2` exclusive).
    pub bbox: posekit_geometry::boxes::BBox,
}

/// The connected regions (4-neighbours) of each object id of a
/// `width × height` label map (0 = background) with at least `min_pixels`
/// pixels, largest first: the objects a segmentation found. A label map
/// of another size than `width × height` has none.
pub fn label_regions(
    labels: &[u32],
    width: usize,
    height: usize,
    min_pixels: usize,
) -> Vec<LabelRegion> {
    use image::{ImageBuffer, Luma};
    let Some(image) =
        ImageBuffer::<Luma<u32>, Vec<u32>>::from_raw(width as u32, height as u32, labels.to_vec())
    else {
        return Vec::new();
    };
    let components = imageproc::region_labelling::connected_components(
        &image,
        imageproc::region_labelling::Connectivity::Four,
        Luma([0u32]),
    );
    // component → (object id, pixels)
    let mut found: std::collections::BTreeMap<u32, (u32, Vec<usize>)> =
        std::collections::BTreeMap::new();
    for (i, (c, &obj)) in components.as_raw().iter().zip(labels).enumerate() {
        if *c != 0 {
            found
                .entry(*c)
                .or_insert_with(|| (obj, Vec::new()))
                .1
                .push(i);
        }
    }
    let mut out: Vec<LabelRegion> = found
        .into_values()
        .filter(|(_, px)| px.len() >= min_pixels)
        .map(|(obj, px)| {
            let mut mask = Mask::new(width, height);
            let (mut x1, mut y1, mut x2, mut y2) = (usize::MAX, usize::MAX, 0, 0);
            for &i in &px {
                mask.data[i] = true;
                let (x, y) = (i % width, i / width);
                x1 = x1.min(x);
                y1 = y1.min(y);
                x2 = x2.max(x + 1);
                y2 = y2.max(y + 1);
            }
            LabelRegion {
                obj_id: obj,
                mask,
                bbox: posekit_geometry::boxes::BBox {
                    x1: x1 as f64,
                    y1: y1 as f64,
                    x2: x2 as f64,
                    y2: y2 as f64,
                },
            }
        })
        .collect();
    out.sort_by_key(|o| std::cmp::Reverse(o.mask.count()));
    out
}
