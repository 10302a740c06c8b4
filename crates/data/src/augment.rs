//! Data augmentation on frames.
//!
//! - Photometric ([`photometric`]): brightness, contrast, saturation, hue,
//!   Gaussian noise, Gaussian blur — colour only.
//! - Label-consistent geometric: in-plane rotation about the principal
//!   point ([`rotate_in_plane`]), zoom and crop through `K` ([`zoom`]),
//!   occluder pasting ([`paste_occluder`]). Each moves image, depth, masks
//!   and pose (or intrinsics) together, so the ground-truth pose still
//!   projects onto the moved mask.
//!
//! The in-plane rotation is a rotation of the camera about its optical
//! axis: pixels move by the affine map `K·R_z(θ)·K⁻¹` (exact for any `fx`,
//! `fy`), depth values are unchanged, and the pose becomes `R_z(θ)·pose`.
//! Zooming keeps the pose and changes `K`. `scene_gt_info` entries are
//! recomputed from the moved masks.

use nalgebra::{Matrix3, Point2, Rotation3, Vector3};
use posekit_geometry::{Intrinsics, Pose};
use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::bop::{Frame, GtInfo};
use crate::error::{DatasetError, Result};
use crate::image_io::{Mask, RgbImage};
use crate::targets::resample;

/// Photometric jitter ranges. Defaults follow torchvision `ColorJitter`
/// settings common in pose training (\[EXT\] PVNet / EfficientPose use
/// brightness, contrast and saturation jitter with similar ranges).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PhotometricConfig {
    /// Brightness factor drawn from `[1 − b, 1 + b]`.
    pub brightness: f32,
    /// Contrast factor from `[1 − c, 1 + c]` about the mean grey level.
    pub contrast: f32,
    /// Saturation factor from `[1 − s, 1 + s]`.
    pub saturation: f32,
    /// Hue shift from `[−h, h]` turns (0.5 = 180°).
    pub hue: f32,
    /// Standard deviation of additive Gaussian noise, in `[0, 1]` units.
    pub noise_std: f32,
    /// Probability of a Gaussian blur.
    pub blur_probability: f64,
    /// Largest blur sigma, pixels.
    pub max_blur_sigma: f32,
}

impl Default for PhotometricConfig {
    fn default() -> Self {
        Self {
            brightness: 0.2,
            contrast: 0.2,
            saturation: 0.2,
            hue: 0.05,
            noise_std: 0.02,
            blur_probability: 0.2,
            max_blur_sigma: 1.0,
        }
    }
}

fn gaussian<R: Rng + ?Sized>(rng: &mut R) -> f32 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

fn factor<R: Rng + ?Sized>(rng: &mut R, range: f32) -> f32 {
    if range > 0.0 {
        rng.random_range(1.0 - range..=1.0 + range)
    } else {
        1.0
    }
}

/// Applies photometric jitter in place.
pub fn photometric<R: Rng + ?Sized>(img: &mut RgbImage, config: &PhotometricConfig, rng: &mut R) {
    let b = factor(rng, config.brightness);
    let c = factor(rng, config.contrast);
    let s = factor(rng, config.saturation);
    let hue = if config.hue > 0.0 {
        rng.random_range(-config.hue..=config.hue)
    } else {
        0.0
    };
    let (cos_h, sin_h) = (
        (hue * std::f32::consts::TAU).cos(),
        (hue * std::f32::consts::TAU).sin(),
    );
    let grey = |p: [f32; 3]| 0.299 * p[0] + 0.587 * p[1] + 0.114 * p[2];
    let n = (img.width() * img.height()).max(1) as f32;
    let mean_grey = img
        .pixels()
        .map(|p| grey(p.0.map(|v| v as f32 / 255.0)))
        .sum::<f32>()
        / n;
    for p in img.pixels_mut() {
        let mut v = p.0.map(|x| x as f32 / 255.0 * b);
        v = v.map(|x| (x - mean_grey) * c + mean_grey);
        let g = grey(v);
        v = v.map(|x| g + (x - g) * s);
        if hue != 0.0 {
            // Rotate the chroma (I, Q) plane of YIQ.
            let y = 0.299 * v[0] + 0.587 * v[1] + 0.114 * v[2];
            let i = 0.596 * v[0] - 0.274 * v[1] - 0.322 * v[2];
            let q = 0.211 * v[0] - 0.523 * v[1] + 0.312 * v[2];
            let (i2, q2) = (i * cos_h - q * sin_h, i * sin_h + q * cos_h);
            v = [
                y + 0.956 * i2 + 0.621 * q2,
                y - 0.272 * i2 - 0.647 * q2,
                y - 1.106 * i2 + 1.703 * q2,
            ];
        }
        if config.noise_std > 0.0 {
            v = v.map(|x| x + gaussian(rng) * config.noise_std);
        }
        p.0 = v.map(|x| (x.clamp(0.0, 1.0) * 255.0).round() as u8);
    }
    if config.blur_probability > 0.0
        && rng.random::<f64>() < config.blur_probability
        && config.max_blur_sigma > 0.0
    {
        let sigma = rng.random_range(0.1..=config.max_blur_sigma);
        *img = image::imageops::blur(img, sigma);
    }
}

/// Recomputes every instance's `scene_gt_info` from its masks and the depth.
pub fn refresh_gt_info(frame: &mut Frame) {
    for inst in &mut frame.instances {
        let (Some(full), Some(visib)) = (inst.mask.as_ref(), inst.mask_visib.as_ref()) else {
            inst.info = None;
            continue;
        };
        inst.info = Some(GtInfo::from_masks(full, visib, &frame.depth.data));
    }
}

fn apply_resample(
    frame: &Frame,
    intrinsics: Intrinsics,
    poses: Vec<Pose>,
    src: impl Fn(f64, f64) -> (f64, f64),
) -> Frame {
    let r = resample(frame, frame.width(), frame.height(), src);
    let mut out = Frame {
        rgb: r.rgb,
        depth: r.depth,
        intrinsics,
        ..frame.clone()
    };
    for ((inst, (full, visib)), pose) in out.instances.iter_mut().zip(r.masks).zip(poses) {
        inst.mask = full;
        inst.mask_visib = visib;
        inst.pose = pose;
    }
    refresh_gt_info(&mut out);
    out
}

/// Rotates the camera by `angle_rad` about its optical axis (the image
/// turns about the principal point). Poses become `R_z(angle)·pose`.
pub fn rotate_in_plane(frame: &Frame, angle_rad: f64) -> Frame {
    let k = frame.intrinsics.matrix();
    let rz = Rotation3::from_axis_angle(&Vector3::z_axis(), angle_rad);
    let k_inv = k.try_inverse().unwrap_or_else(Matrix3::identity);
    // Destination → source: K·R_zᵀ·K⁻¹ (affine: the third row stays [0 0 1]).
    let back = k * rz.inverse().matrix() * k_inv;
    let poses = frame
        .instances
        .iter()
        .map(|i| Pose::new(rz, Vector3::zeros()).compose(&i.pose))
        .collect();
    apply_resample(frame, frame.intrinsics, poses, |x, y| {
        let p = back * Vector3::new(x, y, 1.0);
        (p.x / p.z, p.y / p.z)
    })
}

/// Zooms by `scale` (> 1 magnifies) about `centre` (pixels), keeping the
/// image size: the window of size `(w/scale, h/scale)` centred there is
/// resampled to the full image and `K` changes accordingly; poses stay.
pub fn zoom(frame: &Frame, scale: f64, centre: Point2<f64>) -> Result<Frame> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(DatasetError::Config {
            field: "zoom scale",
            reason: format!("{scale} must be finite and > 0"),
        });
    }
    let (w, h) = (frame.width() as f64, frame.height() as f64);
    let (cw, ch) = (w / scale, h / scale);
    // The window's left edge in continuous coordinates (pixel centres at integers).
    let (x0, y0) = (centre.x - cw / 2.0, centre.y - ch / 2.0);
    let k = frame
        .intrinsics
        .crop_and_resize(x0 + 0.5, y0 + 0.5, cw, ch, w, h)
        .map_err(|e| DatasetError::Config {
            field: "zoom",
            reason: e.to_string(),
        })?;
    let poses = frame.instances.iter().map(|i| i.pose).collect();
    let (sx, sy) = (cw / w, ch / h);
    Ok(apply_resample(frame, k, poses, |x, y| {
        (
            x0 + 0.5 + (x + 0.5) * sx - 0.5,
            y0 + 0.5 + (y + 0.5) * sy - 0.5,
        )
    }))
}

/// An occluder to paste: a colour patch with its mask.
#[derive(Debug, Clone, PartialEq)]
pub struct Occluder {
    /// Colour.
    pub rgb: RgbImage,
    /// Shape (same size as `rgb`).
    pub mask: Mask,
}

/// A random elliptical occluder with a noisy two-colour pattern.
pub fn random_occluder<R: Rng + ?Sized>(min_size: u32, max_size: u32, rng: &mut R) -> Occluder {
    let (w, h) = (
        rng.random_range(min_size..=max_size.max(min_size)),
        rng.random_range(min_size..=max_size.max(min_size)),
    );
    let a: [f32; 3] = [rng.random(), rng.random(), rng.random()];
    let b: [f32; 3] = [rng.random(), rng.random(), rng.random()];
    let f = rng.random_range(0.1..0.5f32);
    let rgb = RgbImage::from_fn(w, h, |x, y| {
        let t = 0.5 + 0.5 * ((x as f32 * f).sin() * (y as f32 * f * 1.3).cos());
        image::Rgb([0, 1, 2].map(|c| ((a[c] * t + b[c] * (1.0 - t)) * 255.0) as u8))
    });
    let mut mask = Mask::new(w as usize, h as usize);
    for y in 0..h as usize {
        for x in 0..w as usize {
            let (u, v) = (
                (x as f64 + 0.5) / w as f64 * 2.0 - 1.0,
                (y as f64 + 0.5) / h as f64 * 2.0 - 1.0,
            );
            mask.data[y * w as usize + x] = u * u + v * v <= 1.0;
        }
    }
    Occluder { rgb, mask }
}

/// Pastes `occluder` with its top-left at `(x0, y0)`, `depth_m` in front of
/// the camera: colour and depth are replaced under its mask and the visible
/// masks lose those pixels (full masks and poses are unchanged).
pub fn paste_occluder(frame: &mut Frame, occluder: &Occluder, x0: i64, y0: i64, depth_m: f64) {
    let (w, h) = (frame.width() as i64, frame.height() as i64);
    let raw = (depth_m / frame.depth_scale.metres_per_unit)
        .round()
        .clamp(1.0, u16::MAX as f64) as u16;
    let (ow, oh) = (occluder.mask.width as i64, occluder.mask.height as i64);
    for oy in 0..oh {
        for ox in 0..ow {
            let (x, y) = (x0 + ox, y0 + oy);
            if x < 0 || y < 0 || x >= w || y >= h || !occluder.mask.data[(oy * ow + ox) as usize] {
                continue;
            }
            let i = (y * w + x) as usize;
            frame.rgb.put_pixel(
                x as u32,
                y as u32,
                *occluder.rgb.get_pixel(ox as u32, oy as u32),
            );
            frame.depth.data[i] = raw;
            for inst in &mut frame.instances {
                if let Some(m) = inst.mask_visib.as_mut() {
                    m.data[i] = false;
                }
            }
        }
    }
    refresh_gt_info(frame);
}

/// Ranges of the random geometric augmentation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GeometricConfig {
    /// Largest in-plane rotation, degrees. \[EXT\] PVNet: ±30°.
    pub max_rotation_deg: f64,
    /// Zoom factor range.
    pub zoom_range: (f64, f64),
    /// Probability of pasting one occluder on a random instance.
    pub occluder_probability: f64,
}

impl Default for GeometricConfig {
    fn default() -> Self {
        Self {
            max_rotation_deg: 30.0,
            zoom_range: (0.8, 1.25),
            occluder_probability: 0.3,
        }
    }
}

/// Random rotation, zoom about a random instance's centre, optional
/// occluder, then photometric jitter.
pub fn augment<R: Rng + ?Sized>(
    frame: &Frame,
    geometric: &GeometricConfig,
    photo: &PhotometricConfig,
    rng: &mut R,
) -> Result<Frame> {
    let angle = rng
        .random_range(-geometric.max_rotation_deg..=geometric.max_rotation_deg)
        .to_radians();
    let mut out = rotate_in_plane(frame, angle);
    let (lo, hi) = geometric.zoom_range;
    if !(lo.is_finite() && hi.is_finite() && 0.0 < lo && lo <= hi) {
        return Err(DatasetError::Config {
            field: "zoom_range",
            reason: format!("({lo}, {hi}) must satisfy 0 < lo ≤ hi"),
        });
    }
    let scale = rng.random_range(lo..=hi);
    let centre = out
        .instances
        .get(rng.random_range(0..out.instances.len().max(1)))
        .and_then(|i| {
            out.intrinsics
                .project(&nalgebra::Point3::from(i.pose.translation))
                .ok()
        })
        .unwrap_or(Point2::new(out.intrinsics.cx, out.intrinsics.cy));
    out = zoom(&out, scale, centre)?;
    if !out.instances.is_empty() && rng.random::<f64>() < geometric.occluder_probability {
        let target = rng.random_range(0..out.instances.len());
        if let Some(b) = out.instances[target]
            .info
            .as_ref()
            .map(|i| i.bbox_visib)
            .filter(|b| b[2] > 0)
        {
            let occ = random_occluder((b[2] as u32 / 3).max(4), (b[2] as u32 * 2 / 3).max(5), rng);
            let x = b[0] + rng.random_range(0..b[2].max(1));
            let y = b[1] + rng.random_range(0..b[3].max(1));
            let near = out.instances[target].pose.translation.z * 0.7;
            paste_occluder(
                &mut out,
                &occ,
                x - occ.mask.width as i64 / 2,
                y - occ.mask.height as i64 / 2,
                near,
            );
        }
    }
    photometric(&mut out.rgb, photo, rng);
    Ok(out)
}
