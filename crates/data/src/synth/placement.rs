//! How the objects of a generated frame are chosen and posed: the data
//! regime a dataset trains and tests in.
//!
//! - [`Placement::Classic`]: `min..=max` instances drawn with replacement
//!   from the objects, each with a uniformly random rotation (all of
//!   SO(3)), at a pixel of the central 60 % of the image and a depth in
//!   `distance_m`.
//! - [`Placement::Linemod`]: LINEMOD's regime. One target object in every
//!   frame, seen from the upper hemisphere of its own frame with a limited
//!   rotation about the line of sight, at the distance that makes it span a
//!   chosen share of the image; a few distractors, each a different object
//!   and none drawn twice, at the target's depth or behind it.
//! - [`Placement::Occlusion`]: Occlusion-LINEMOD's regime. Several
//!   distinct objects in a cluster, so that they hide one another, each
//!   seen from the upper hemisphere as in `linemod`.
//! - [`Placement::Ycbv`]: YCB-Video's regime. Several distinct objects
//!   standing upright on a table that the camera looks down on; the table
//!   is the background (its depth too).

use nalgebra::{Point2, Rotation3, Unit, Vector3};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::{Intrinsics, Pose};
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use super::scene::gaussian;
use crate::error::{DatasetError, Result};

/// How a frame's objects are chosen and posed.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum Placement {
    /// Instances drawn with replacement, any rotation (the default).
    #[default]
    Classic,
    /// One target per frame in LINEMOD's view range, with distractors.
    Linemod(LinemodPlacement),
    /// Several distinct objects in a cluster, hiding one another.
    Occlusion(OcclusionPlacement),
    /// Several distinct objects standing on a table seen from above.
    Ycbv(YcbvPlacement),
}

/// What placing needs of an object: its size and its bounding box in its
/// own frame, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ObjectShape {
    pub diameter_m: f64,
    pub min: Vector3<f64>,
    pub max: Vector3<f64>,
}

/// What lies behind a frame's objects.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Backdrop {
    /// A plane 0.3–0.8 m behind this depth, metres.
    Behind(f64),
    /// The plane `a·X + b·Y + Z = d` (camera frame), the objects' table.
    Plane([f64; 3]),
}

/// `n` distinct indices of `0..count` (none of `skip`), in random order.
fn distinct(count: usize, skip: Option<usize>, n: usize, rng: &mut StdRng) -> Vec<usize> {
    let mut all: Vec<usize> = (0..count).filter(|&i| Some(i) != skip).collect();
    let n = n.min(all.len());
    for i in 0..n {
        let j = rng.random_range(i..all.len());
        all.swap(i, j);
    }
    all.truncate(n);
    all
}

/// A view from the upper hemisphere as [`LinemodPlacement`] draws it:
/// elevation uniform over the band of the sphere, any azimuth, an in-plane
/// turn within `in_plane_deg`; of an object at `t`.
fn upper_view(
    elevation_deg: (f64, f64),
    in_plane_deg: f64,
    t: &Vector3<f64>,
    rng: &mut StdRng,
) -> Rotation3<f64> {
    let (s0, s1) = (
        elevation_deg.0.to_radians().sin(),
        elevation_deg.1.to_radians().sin(),
    );
    let elevation = rng.random_range(s0..=s1).asin();
    let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
    let limit = in_plane_deg.to_radians();
    let in_plane = rng.random_range(-limit..=limit);
    view_rotation(elevation, azimuth, in_plane, t)
}

/// Checks an elevation band and an in-plane limit.
fn check_view(elevation_deg: (f64, f64), in_plane_deg: f64) -> Result<()> {
    let (lo, hi) = elevation_deg;
    if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 85.0) {
        return Err(DatasetError::Config {
            field: "placement.elevation_deg",
            reason: format!("({lo}, {hi}) must satisfy 0 ≤ low ≤ high ≤ 85"),
        });
    }
    if !(0.0..=180.0).contains(&in_plane_deg) {
        return Err(DatasetError::Config {
            field: "placement.in_plane_deg",
            reason: format!("{in_plane_deg} must be in [0, 180]"),
        });
    }
    Ok(())
}

/// Checks a `(fewest, most)` count of objects.
fn check_count(field: &'static str, (lo, hi): (usize, usize), least: usize) -> Result<()> {
    if lo < least || lo > hi {
        return Err(DatasetError::Config {
            field,
            reason: format!("({lo}, {hi}) must satisfy {least} ≤ fewest ≤ most"),
        });
    }
    Ok(())
}

/// Checks a `(low, high)` range of positive lengths or shares.
fn check_range(field: &'static str, (lo, hi): (f64, f64), max: f64) -> Result<()> {
    if !(lo > 0.0 && lo <= hi && hi <= max) {
        return Err(DatasetError::Config {
            field,
            reason: format!("({lo}, {hi}) must satisfy 0 < low ≤ high ≤ {max}"),
        });
    }
    Ok(())
}

impl Placement {
    /// Checks the value ranges.
    ///
    /// # Errors
    /// The first field out of range, named.
    pub fn validate(&self) -> Result<()> {
        match self {
            Placement::Classic => Ok(()),
            Placement::Linemod(p) => p.validate(),
            Placement::Occlusion(p) => p.validate(),
            Placement::Ycbv(p) => p.validate(),
        }
    }

    /// The objects and poses of one `width × height` frame, drawn from
    /// `shapes`, and what lies behind them (`None` for `classic`, which
    /// the generator places itself); `target` is `linemod`'s.
    pub(crate) fn place(
        &self,
        target: Option<usize>,
        shapes: &[ObjectShape],
        size: (usize, usize),
        k: &Intrinsics,
        rng: &mut StdRng,
    ) -> Option<(Vec<(usize, Pose)>, Backdrop)> {
        let placed = match self {
            Placement::Classic => return None,
            Placement::Linemod(p) => {
                let target = target?;
                p.place(
                    (target, shapes[target].diameter_m),
                    shapes.len(),
                    size,
                    k,
                    rng,
                )
            }
            Placement::Occlusion(p) => p.place(shapes.len(), size, k, rng),
            Placement::Ycbv(p) => return Some(p.place(shapes, size, k, rng)),
        };
        let farthest = placed
            .iter()
            .map(|(_, pose)| pose.translation.z)
            .fold(0.0, f64::max);
        Some((placed, Backdrop::Behind(farthest)))
    }
}

/// LINEMOD's regime. The view ranges are those its authors rendered
/// their templates over (Hinterstoisser et al., "Model based training,
/// detection and pose estimation of texture-less 3D objects in heavily
/// cluttered scenes", ACCV 2012): the upper hemisphere of the object, up to
/// ±45° about the line of sight; the distance follows from the share of
/// the image the object spans, so that it is the 60–200 px of LINEMOD's
/// objects in a 640×480 frame whatever its size.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinemodPlacement {
    /// The target object's name (`l_bracket`, or a user mesh's).
    pub target: String,
    /// Fewest and most distractors: other objects, each at most once.
    pub distractors: (usize, usize),
    /// Elevation of the camera above the target's x–y plane, degrees,
    /// uniform over that band of the sphere (so views are spread evenly);
    /// at most 85 (straight above, "up" in the image is undefined).
    pub elevation_deg: (f64, f64),
    /// Largest rotation about the line of sight, degrees: the target's +z
    /// points up in the image within this angle.
    pub in_plane_deg: f64,
    /// The target's diameter in the image as a share of the image width
    /// (sets its distance).
    pub target_span: (f64, f64),
}

impl Default for LinemodPlacement {
    fn default() -> Self {
        Self {
            target: "l_bracket".into(),
            distractors: (0, 3),
            elevation_deg: (10.0, 80.0),
            in_plane_deg: 45.0,
            target_span: (0.1, 0.3),
        }
    }
}

impl LinemodPlacement {
    /// Checks the value ranges (the target's name is checked against the
    /// objects by the generator).
    ///
    /// # Errors
    /// A range whose low end is above its high end, an elevation outside
    /// `[0, 85]`, an in-plane limit outside `[0, 180]`, a span outside
    /// `(0, 1]`.
    pub fn validate(&self) -> Result<()> {
        check_count("placement.distractors", self.distractors, 0)?;
        check_view(self.elevation_deg, self.in_plane_deg)?;
        check_range("placement.target_span", self.target_span, 1.0)
    }

    /// The objects and poses of one `width × height` frame: the target
    /// (`(index, diameter in metres)`) first, then the distractors, drawn
    /// from `count` objects.
    pub(crate) fn place(
        &self,
        (target, diameter_m): (usize, f64),
        count: usize,
        (width, height): (usize, usize),
        k: &Intrinsics,
        rng: &mut StdRng,
    ) -> Vec<(usize, Pose)> {
        let (w, h) = (width as f64, height as f64);
        let span = rng.random_range(self.target_span.0..=self.target_span.1);
        let z = k.fx * diameter_m / (span * w);
        let px = Point2::new(
            rng.random_range(0.3..0.7) * w,
            rng.random_range(0.3..0.7) * h,
        );
        let t = k.back_project(&px, z).coords;
        let rotation = upper_view(self.elevation_deg, self.in_plane_deg, &t, rng);
        let mut placed = vec![(target, Pose::new(rotation, t))];
        let n = rng.random_range(self.distractors.0..=self.distractors.1);
        for other in distinct(count, Some(target), n, rng) {
            let zd = z * rng.random_range(1.0..1.3);
            let pd = Point2::new(
                rng.random_range(0.1..0.9) * w,
                rng.random_range(0.1..0.9) * h,
            );
            let pose = Pose::new(random_rotation(rng), k.back_project(&pd, zd).coords);
            placed.push((other, pose));
        }
        placed
    }
}

/// The object→camera rotation of a view from `elevation` above the
/// object's x–y plane and `azimuth` about its z (radians), of an object at
/// `t` (camera frame): the camera looks along the line of sight to `t`,
/// and the object's +z points up in the image (camera −y), turned by
/// `in_plane` about the line of sight.
pub fn view_rotation(
    elevation: f64,
    azimuth: f64,
    in_plane: f64,
    t: &Vector3<f64>,
) -> Rotation3<f64> {
    // The line of sight, object → camera, in the object's frame.
    let to_camera = Vector3::new(
        elevation.cos() * azimuth.cos(),
        elevation.cos() * azimuth.sin(),
        elevation.sin(),
    );
    let frame_of = |forward: Vector3<f64>, up: Vector3<f64>| {
        let up = (up - forward * up.dot(&forward)).normalize();
        nalgebra::Matrix3::from_columns(&[forward, up, forward.cross(&up)])
    };
    let object = frame_of(-to_camera, Vector3::z());
    let sight = t.normalize();
    let up = Rotation3::from_axis_angle(&Unit::new_normalize(sight), in_plane)
        * (-Vector3::y() + sight * sight.y);
    let camera = frame_of(sight, up);
    Rotation3::from_matrix_unchecked(camera * object.transpose())
}

/// Occlusion-LINEMOD's regime: several distinct objects around one point
/// of the image, so that they overlap and hide one another, at LINEMOD's
/// distances and views.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OcclusionPlacement {
    /// Fewest and most objects in a frame (distinct; at most as many as
    /// there are objects).
    pub objects: (usize, usize),
    /// Standard deviation of the objects' image positions around the
    /// cluster's centre, as a share of the image width: smaller crowds
    /// them more.
    pub spread: f64,
    /// Range of object depths, metres.
    pub distance_m: (f64, f64),
    /// Camera elevation above each object's x–y plane, degrees (as
    /// `linemod`'s).
    pub elevation_deg: (f64, f64),
    /// Largest in-plane turn, degrees (as `linemod`'s).
    pub in_plane_deg: f64,
}

impl Default for OcclusionPlacement {
    fn default() -> Self {
        Self {
            objects: (3, 6),
            spread: 0.08,
            distance_m: (0.6, 1.0),
            elevation_deg: (10.0, 80.0),
            in_plane_deg: 45.0,
        }
    }
}

impl OcclusionPlacement {
    /// Checks the value ranges.
    ///
    /// # Errors
    /// The first field out of range, named.
    pub fn validate(&self) -> Result<()> {
        check_count("placement.objects", self.objects, 1)?;
        if !(self.spread > 0.0 && self.spread <= 1.0) {
            return Err(DatasetError::Config {
                field: "placement.spread",
                reason: format!("{} must be in (0, 1]", self.spread),
            });
        }
        check_range("placement.distance_m", self.distance_m, 100.0)?;
        check_view(self.elevation_deg, self.in_plane_deg)
    }

    fn place(
        &self,
        count: usize,
        (width, height): (usize, usize),
        k: &Intrinsics,
        rng: &mut StdRng,
    ) -> Vec<(usize, Pose)> {
        let (w, h) = (width as f64, height as f64);
        let centre = (
            rng.random_range(0.35..0.65) * w,
            rng.random_range(0.35..0.65) * h,
        );
        let n = rng.random_range(self.objects.0..=self.objects.1);
        distinct(count, None, n, rng)
            .into_iter()
            .map(|index| {
                let (dx, dy) = (gaussian(rng), gaussian(rng));
                let px = Point2::new(
                    (centre.0 + dx * self.spread * w).clamp(0.1 * w, 0.9 * w),
                    (centre.1 + dy * self.spread * w).clamp(0.1 * h, 0.9 * h),
                );
                let z = rng.random_range(self.distance_m.0..=self.distance_m.1);
                let t = k.back_project(&px, z).coords;
                let rotation = upper_view(self.elevation_deg, self.in_plane_deg, &t, rng);
                (index, Pose::new(rotation, t))
            })
            .collect()
    }
}

/// YCB-Video's regime: several distinct objects standing upright (their
/// +z up, resting on the bottom of their box) on a table, turned about the
/// vertical at random, none touching another; the camera looks down on the
/// table, which fills the background with its depth.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct YcbvPlacement {
    /// Fewest and most objects in a frame (distinct; fewer when 50 tries
    /// find no free spot on the table for one).
    pub objects: (usize, usize),
    /// How far the camera looks down on the table, degrees from the
    /// horizontal (at most 80).
    pub camera_pitch_deg: (f64, f64),
    /// Distance along the optical axis to the table, metres.
    pub table_distance_m: (f64, f64),
}

impl Default for YcbvPlacement {
    fn default() -> Self {
        Self {
            objects: (3, 6),
            camera_pitch_deg: (35.0, 60.0),
            table_distance_m: (0.7, 1.1),
        }
    }
}

impl YcbvPlacement {
    /// Checks the value ranges.
    ///
    /// # Errors
    /// The first field out of range, named.
    pub fn validate(&self) -> Result<()> {
        check_count("placement.objects", self.objects, 1)?;
        check_range("placement.camera_pitch_deg", self.camera_pitch_deg, 80.0)?;
        if self.camera_pitch_deg.0 < 20.0 {
            return Err(DatasetError::Config {
                field: "placement.camera_pitch_deg",
                reason: format!(
                    "{} is below 20: the table's horizon would enter the image",
                    self.camera_pitch_deg.0
                ),
            });
        }
        check_range("placement.table_distance_m", self.table_distance_m, 100.0)
    }

    fn place(
        &self,
        shapes: &[ObjectShape],
        (width, height): (usize, usize),
        k: &Intrinsics,
        rng: &mut StdRng,
    ) -> (Vec<(usize, Pose)>, Backdrop) {
        let (w, h) = (width as f64, height as f64);
        let pitch = rng
            .random_range(self.camera_pitch_deg.0..=self.camera_pitch_deg.1)
            .to_radians();
        let d = rng.random_range(self.table_distance_m.0..=self.table_distance_m.1);
        // The table's upward normal in the camera frame, and the plane
        // b·Y + Z = d through the optical axis at depth d.
        let up = Vector3::new(0.0, -pitch.cos(), -pitch.sin());
        let b = pitch.cos() / pitch.sin();
        let along = Vector3::x();
        let table = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_columns(&[
            along,
            up.cross(&along),
            up,
        ]));
        let n = rng.random_range(self.objects.0..=self.objects.1);
        let mut placed: Vec<(usize, Pose)> = Vec::new();
        let mut feet: Vec<(Vector3<f64>, f64)> = Vec::new();
        for index in distinct(shapes.len(), None, n, rng) {
            let s = &shapes[index];
            let radius = (s.max.x - s.min.x).hypot(s.max.y - s.min.y) / 2.0;
            // A free spot on the table seen in the central 70 % of the image.
            for _ in 0..50 {
                let px = Point2::new(
                    rng.random_range(0.15..0.85) * w,
                    rng.random_range(0.2..0.85) * h,
                );
                let ray = k.normalize(&px);
                let z = d / (b * ray.y + 1.0);
                let foot = Vector3::new(ray.x * z, ray.y * z, z);
                if feet
                    .iter()
                    .any(|(f, r)| (f - foot).norm() < r + radius + 0.01)
                {
                    continue;
                }
                let yaw = Rotation3::from_axis_angle(
                    &Vector3::z_axis(),
                    rng.random_range(0.0..std::f64::consts::TAU),
                );
                let rotation = table * yaw;
                // The box's bottom centre rests on the foot.
                let bottom = Vector3::new(
                    (s.min.x + s.max.x) / 2.0,
                    (s.min.y + s.max.y) / 2.0,
                    s.min.z,
                );
                let t = foot - rotation * bottom;
                placed.push((index, Pose::new(rotation, t)));
                feet.push((foot, radius));
                break;
            }
        }
        (placed, Backdrop::Plane([0.0, b, d]))
    }
}
