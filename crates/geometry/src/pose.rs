//! Rigid object poses.
//!
//! A [`Pose`] is the object→camera transform `x_cam = R·x_obj + t`, with `t`
//! in metres (docs/conventions.md). Every pose in posekit has this meaning;
//! readers of formats that store millimetres convert once, with
//! [`Pose::from_rotation_translation_in`].

use nalgebra::{Matrix3, Matrix4, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result};
use crate::rotation::{
    QuatWxyz, axis_angle_to_matrix, is_rotation, matrix_to_axis_angle, matrix_to_quat,
    orthonormalize, quat_to_matrix, rotation_angle_between,
};
use crate::units::LengthUnit;

/// Largest deviation from orthonormality that [`Pose::from_matrix4`] repairs
/// silently (text formats with 6–8 significant digits land around 1e-7).
pub const ROTATION_REPAIR_TOLERANCE: f64 = 1e-4;

/// An object→camera rigid transform; translation in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Rotation from object axes to camera axes.
    pub rotation: Rotation3<f64>,
    /// Position of the object origin in the camera frame, metres.
    pub translation: Vector3<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::identity()
    }
}

impl Pose {
    /// A pose from a rotation and a translation in metres.
    pub fn new(rotation: Rotation3<f64>, translation: Vector3<f64>) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// The identity transform.
    pub fn identity() -> Self {
        Self::new(Rotation3::identity(), Vector3::zeros())
    }

    /// A pose from a rotation matrix (checked, repaired if within
    /// [`ROTATION_REPAIR_TOLERANCE`]) and a translation given in `unit`.
    pub fn from_rotation_translation_in(
        rotation: &Matrix3<f64>,
        translation: &Vector3<f64>,
        unit: LengthUnit,
    ) -> Result<Self> {
        if translation.iter().any(|c| !c.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "translation",
                index: 0,
            });
        }
        Ok(Self::new(
            checked_rotation(rotation)?,
            translation * unit.metres_per_unit(),
        ))
    }

    /// The translation expressed in `unit`.
    pub fn translation_in(&self, unit: LengthUnit) -> Vector3<f64> {
        self.translation / unit.metres_per_unit()
    }

    /// A pose from a scalar-first quaternion `[w, x, y, z]` (normalised) and
    /// a translation in metres.
    pub fn from_quat_translation(quat: QuatWxyz, translation: Vector3<f64>) -> Result<Self> {
        if translation.iter().any(|c| !c.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "translation",
                index: 0,
            });
        }
        Ok(Self::new(quat_to_matrix(quat)?, translation))
    }

    /// The rotation as a canonical quaternion `[w, x, y, z]`, `w ≥ 0`.
    pub fn quat(&self) -> QuatWxyz {
        matrix_to_quat(&self.rotation)
    }

    /// A pose from an axis-angle vector (radians) and a translation in metres.
    pub fn from_axis_angle_translation(
        axis_angle: &Vector3<f64>,
        translation: Vector3<f64>,
    ) -> Result<Self> {
        Ok(Self::new(axis_angle_to_matrix(axis_angle)?, translation))
    }

    /// The rotation as an axis-angle vector (angle in `[0, π]`).
    pub fn axis_angle(&self) -> Vector3<f64> {
        matrix_to_axis_angle(&self.rotation)
    }

    /// A pose from a homogeneous 4×4 matrix `[R t; 0 0 0 1]` with `t` in
    /// metres. The bottom row must be `[0, 0, 0, 1]` and `R` a rotation to
    /// within [`ROTATION_REPAIR_TOLERANCE`] (it is then re-orthonormalised).
    pub fn from_matrix4(matrix: &Matrix4<f64>) -> Result<Self> {
        if matrix.iter().any(|c| !c.is_finite()) {
            return Err(GeometryError::NonFinite {
                what: "pose matrix",
                index: 0,
            });
        }
        let bottom = matrix.fixed_view::<1, 4>(3, 0);
        if (bottom - nalgebra::RowVector4::new(0.0, 0.0, 0.0, 1.0))
            .abs()
            .max()
            > 1e-9
        {
            return Err(GeometryError::InvalidParameter {
                name: "pose matrix",
                reason: format!("bottom row must be [0, 0, 0, 1], got {bottom}"),
            });
        }
        let rotation: Matrix3<f64> = matrix.fixed_view::<3, 3>(0, 0).into_owned();
        let translation: Vector3<f64> = matrix.fixed_view::<3, 1>(0, 3).into_owned();
        Ok(Self::new(checked_rotation(&rotation)?, translation))
    }

    /// The homogeneous 4×4 matrix `[R t; 0 0 0 1]` (translation in metres).
    pub fn to_matrix4(&self) -> Matrix4<f64> {
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.rotation.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.translation);
        m
    }

    /// `self ∘ other`: first `other`, then `self`
    /// (`(a.compose(&b)).transform_point(x) = a.transform_point(b.transform_point(x))`).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::new(
            self.rotation * other.rotation,
            self.rotation * other.translation + self.translation,
        )
    }

    /// The inverse transform (camera→object).
    pub fn inverse(&self) -> Pose {
        let r_inv = self.rotation.inverse();
        Pose::new(r_inv, -(r_inv * self.translation))
    }

    /// Moves one point from the object frame to the camera frame.
    pub fn transform_point(&self, point: &Point3<f64>) -> Point3<f64> {
        self.rotation * point + self.translation
    }

    /// Moves many points from the object frame to the camera frame.
    pub fn transform_points(&self, points: &[Point3<f64>]) -> Vec<Point3<f64>> {
        points.iter().map(|p| self.transform_point(p)).collect()
    }

    /// Rotation error to `other` in degrees, `angle(Rᵀ_self · R_other)` in `[0, 180]`.
    pub fn rotation_error_deg(&self, other: &Pose) -> f64 {
        rotation_angle_between(&self.rotation, &other.rotation).to_degrees()
    }

    /// Translation error to `other` in metres, `|t_self − t_other|`.
    pub fn translation_error_m(&self, other: &Pose) -> f64 {
        (self.translation - other.translation).norm()
    }

    /// A random pose: uniform rotation, translation uniform in
    /// `[−xy_m, xy_m]²` laterally and in `z_m` along the optical axis.
    pub fn random<R: rand::Rng + ?Sized>(
        rng: &mut R,
        xy_m: f64,
        z_m: std::ops::Range<f64>,
    ) -> Pose {
        use rand::RngExt;
        let rotation = crate::rotation::random_rotation(rng);
        let t = Vector3::new(
            rng.random_range(-xy_m..=xy_m),
            rng.random_range(-xy_m..=xy_m),
            rng.random_range(z_m),
        );
        Pose::new(rotation, t)
    }

    /// Whether every component is finite.
    pub fn is_finite(&self) -> bool {
        self.rotation.matrix().iter().all(|c| c.is_finite())
            && self.translation.iter().all(|c| c.is_finite())
    }
}

/// Accepts an exact rotation, repairs a nearly orthonormal one, rejects the rest.
fn checked_rotation(matrix: &Matrix3<f64>) -> Result<Rotation3<f64>> {
    if matrix.iter().any(|c| !c.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "rotation matrix",
            index: 0,
        });
    }
    if !is_rotation(matrix, ROTATION_REPAIR_TOLERANCE) {
        let det = matrix.determinant();
        return Err(GeometryError::InvalidParameter {
            name: "rotation matrix",
            reason: format!(
                "not a rotation (det {det:.6}, |RᵀR − I| {:.2e})",
                (matrix.transpose() * matrix - Matrix3::identity())
                    .abs()
                    .max()
            ),
        });
    }
    orthonormalize(matrix)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};

    fn random_pose(rng: &mut StdRng) -> Pose {
        Pose::random(rng, 0.3, 0.5..1.5)
    }

    #[test]
    fn compose_with_inverse_is_identity() {
        let mut rng = StdRng::seed_from_u64(1);
        for _ in 0..100 {
            let p = random_pose(&mut rng);
            let id = p.compose(&p.inverse());
            assert!(id.rotation_error_deg(&Pose::identity()) < 1e-10);
            assert!(id.translation.norm() < 1e-14);
        }
    }

    #[test]
    fn compose_applies_right_operand_first() {
        // a: translate by +x; b: rotate 90° about z. a∘b maps x̂ → ŷ → ŷ + x̂.
        let a = Pose::new(Rotation3::identity(), Vector3::new(1.0, 0.0, 0.0));
        let b = Pose::from_axis_angle_translation(
            &Vector3::new(0.0, 0.0, std::f64::consts::FRAC_PI_2),
            Vector3::zeros(),
        )
        .unwrap();
        let x = a.compose(&b).transform_point(&Point3::new(1.0, 0.0, 0.0));
        assert!((x - Point3::new(1.0, 1.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn matrix4_and_quaternion_round_trips() {
        let mut rng = StdRng::seed_from_u64(2);
        let p = random_pose(&mut rng);
        let back = Pose::from_matrix4(&p.to_matrix4()).unwrap();
        assert!(back.rotation_error_deg(&p) < 1e-10 && back.translation_error_m(&p) == 0.0);
        let q = Pose::from_quat_translation(p.quat(), p.translation).unwrap();
        assert!(q.rotation_error_deg(&p) < 1e-10);
    }

    #[test]
    fn bad_matrices_are_rejected() {
        let mut m = Matrix4::identity();
        m[(3, 0)] = 0.5;
        assert!(matches!(
            Pose::from_matrix4(&m),
            Err(GeometryError::InvalidParameter { .. })
        ));
        let mut scaled = Matrix4::identity();
        scaled[(0, 0)] = 2.0;
        assert!(Pose::from_matrix4(&scaled).is_err());
        let mut nan = Matrix4::identity();
        nan[(1, 3)] = f64::NAN;
        assert!(matches!(
            Pose::from_matrix4(&nan),
            Err(GeometryError::NonFinite { .. })
        ));
    }

    #[test]
    fn millimetre_translation_is_converted_once() {
        let p = Pose::from_rotation_translation_in(
            &Matrix3::identity(),
            &Vector3::new(10.0, -20.0, 750.0),
            LengthUnit::Millimetre,
        )
        .unwrap();
        // 750 mm = 0.75 m
        assert!((p.translation - Vector3::new(0.01, -0.02, 0.75)).norm() < 1e-15);
        assert!((p.translation_in(LengthUnit::Millimetre)[2] - 750.0).abs() < 1e-12);
    }
}
