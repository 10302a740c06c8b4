//! Length units. posekit works in metres internally; data given in another
//! unit is converted once, at the boundary, with the unit stated.

use serde::{Deserialize, Serialize};

/// A unit of length in which a dataset or a user gives coordinates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LengthUnit {
    /// Metres (posekit's internal unit).
    Metre,
    /// Centimetres.
    Centimetre,
    /// Millimetres (BOP models, BOP results CSV, LINEMOD meshes).
    Millimetre,
}

impl LengthUnit {
    /// How many metres one of this unit is.
    pub fn metres_per_unit(self) -> f64 {
        match self {
            LengthUnit::Metre => 1.0,
            LengthUnit::Centimetre => 0.01,
            LengthUnit::Millimetre => 0.001,
        }
    }

    /// Converts a value in this unit to metres.
    pub fn to_metres(self, value: f64) -> f64 {
        value * self.metres_per_unit()
    }

    /// Converts a value in metres to this unit.
    pub fn from_metres(self, metres: f64) -> f64 {
        metres / self.metres_per_unit()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_round_trip() {
        // 12.5 mm = 0.0125 m = 1.25 cm
        assert_eq!(LengthUnit::Millimetre.to_metres(12.5), 0.0125);
        assert!((LengthUnit::Centimetre.from_metres(0.0125) - 1.25).abs() < 1e-15);
        assert_eq!(LengthUnit::Metre.to_metres(3.0), 3.0);
    }
}
