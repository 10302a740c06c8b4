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

use nalgebra::{Point2, Rotation3, Unit, Vector3};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::{Intrinsics, Pose};
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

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
        let bad = |field: &'static str, reason: String| DatasetError::Config { field, reason };
        let (lo, hi) = self.distractors;
        if lo > hi {
            return Err(bad(
                "placement.distractors",
                format!("({lo}, {hi}): the fewest is above the most"),
            ));
        }
        let (lo, hi) = self.elevation_deg;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 85.0) {
            return Err(bad(
                "placement.elevation_deg",
                format!("({lo}, {hi}) must satisfy 0 ≤ low ≤ high ≤ 85"),
            ));
        }
        if !(0.0..=180.0).contains(&self.in_plane_deg) {
            return Err(bad(
                "placement.in_plane_deg",
                format!("{} must be in [0, 180]", self.in_plane_deg),
            ));
        }
        let (lo, hi) = self.target_span;
        if !(lo > 0.0 && lo <= hi && hi <= 1.0) {
            return Err(bad(
                "placement.target_span",
                format!("({lo}, {hi}) must satisfy 0 < low ≤ high ≤ 1"),
            ));
        }
        Ok(())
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
        let (s0, s1) = (
            self.elevation_deg.0.to_radians().sin(),
            self.elevation_deg.1.to_radians().sin(),
        );
        let elevation = rng.random_range(s0..=s1).asin();
        let azimuth = rng.random_range(0.0..std::f64::consts::TAU);
        let limit = self.in_plane_deg.to_radians();
        let in_plane = rng.random_range(-limit..=limit);
        let rotation = view_rotation(elevation, azimuth, in_plane, &t);
        let mut placed = vec![(target, Pose::new(rotation, t))];
        let mut others: Vec<usize> = (0..count).filter(|&i| i != target).collect();
        let n = rng
            .random_range(self.distractors.0..=self.distractors.1)
            .min(others.len());
        for i in 0..n {
            let j = rng.random_range(i..others.len());
            others.swap(i, j);
            let zd = z * rng.random_range(1.0..1.3);
            let pd = Point2::new(
                rng.random_range(0.1..0.9) * w,
                rng.random_range(0.1..0.9) * h,
            );
            let pose = Pose::new(random_rotation(rng), k.back_project(&pd, zd).coords);
            placed.push((others[i], pose));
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
