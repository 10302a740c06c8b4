//! How a frame's instances become the classifier's input: a square crop
//! around each visible mask, colour normalised and depth relative to the
//! object's median.

use posekit_data::DatasetError;
use posekit_data::bop::{Frame, LookAlike};
use posekit_data::targets::crop_frame;
use posekit_nn::ConfigError;
use serde::{Deserialize, Serialize};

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
    pub fn validate(&self) -> Result<(), ConfigError> {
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

/// Relative depths are clamped to `±DEPTH_FAR` units; masked-out pixels
/// (and shifted-in borders) take `DEPTH_FAR`, "far behind".
pub const DEPTH_FAR: f32 = 4.0;

/// Unit surface normals of an `s × s` depth map in metres (0 = missing),
/// facing the camera: the cross product of the back-projected neighbours'
/// differences along x and y (central where both neighbours have depth,
/// one-sided otherwise); zero where a pixel or both neighbours along an
/// axis lack depth.
pub fn surface_normals(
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
) -> Result<Option<ClassifierSample>, DatasetError> {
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
