//! The evaluation model of one object: its points in metres, an exact
//! nearest-neighbour index over them, its diameter and its symmetry flag.

use nalgebra::Point3;
use posekit_geometry::points::{PointIndex, diameter};
use posekit_geometry::{GeometryError, LengthUnit};

use crate::error::{MetricsError, Result};

/// An object model as the pose metrics need it. Built once per object; the
/// k-d tree makes every ADD-S query `O(m log m)` instead of `O(m²)`.
#[derive(Debug)]
pub struct ObjectModel {
    name: String,
    points_m: Vec<Point3<f64>>,
    index: PointIndex,
    diameter_m: f64,
    symmetric: bool,
}

impl ObjectModel {
    /// A model from points given in `unit`. The diameter is computed exactly
    /// from the points; `symmetric` selects ADD-S in ADD(-S). Symmetry is
    /// data (from `models_info.json` or a dataset spec), never a name list.
    pub fn new(
        name: impl Into<String>,
        points: &[Point3<f64>],
        unit: LengthUnit,
        symmetric: bool,
    ) -> Result<Self> {
        let scale = unit.metres_per_unit();
        let points_m: Vec<Point3<f64>> = points.iter().map(|p| p * scale).collect();
        let index = PointIndex::new(&points_m)?;
        let diameter_m = diameter(&points_m)?;
        Ok(Self {
            name: name.into(),
            points_m,
            index,
            diameter_m,
            symmetric,
        })
    }

    /// Replaces the computed diameter by a published one (BOP
    /// `models_info.json` gives it in mm), given in `unit`.
    pub fn with_diameter(mut self, diameter: f64, unit: LengthUnit) -> Result<Self> {
        if !(diameter.is_finite() && diameter > 0.0) {
            return Err(MetricsError::Geometry(GeometryError::InvalidParameter {
                name: "diameter",
                reason: format!("must be finite and > 0, got {diameter}"),
            }));
        }
        self.diameter_m = unit.to_metres(diameter);
        Ok(self)
    }

    /// The object's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Model points in the object frame, metres.
    pub fn points_m(&self) -> &[Point3<f64>] {
        &self.points_m
    }

    /// Diameter in metres.
    pub fn diameter_m(&self) -> f64 {
        self.diameter_m
    }

    /// Whether ADD(-S) uses ADD-S for this object.
    pub fn symmetric(&self) -> bool {
        self.symmetric
    }

    /// The nearest-neighbour index over [`Self::points_m`].
    pub fn index(&self) -> &PointIndex {
        &self.index
    }
}
