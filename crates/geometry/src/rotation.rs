//! Rotations: quaternion ↔ matrix, axis-angle, re-orthonormalisation and
//! angular distances. This file is the only place in posekit that converts
//! between rotation representations.
//!
//! Conventions (docs/conventions.md): quaternions are scalar-first
//! `[w, x, y, z]` (as in DenseFusion and PoseCNN), unit-norm, and `q` and `−q`
//! are the same rotation. Functions that return a quaternion return the
//! canonical one with `w ≥ 0`.

use nalgebra::{Matrix3, Rotation3, Unit, Vector3};

use crate::error::{GeometryError, Result};

/// A quaternion in scalar-first order `[w, x, y, z]`.
pub type QuatWxyz = [f64; 4];

/// Below this norm a quaternion is treated as degenerate.
const MIN_QUAT_NORM: f64 = 1e-12;

/// Normalises a quaternion, rejecting NaN and near-zero input.
pub fn normalize_quat(q: QuatWxyz) -> Result<QuatWxyz> {
    if q.iter().any(|c| !c.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "quaternion",
            index: 0,
        });
    }
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if norm < MIN_QUAT_NORM {
        return Err(GeometryError::Degenerate {
            what: "quaternion",
            reason: format!("norm {norm} is too small to normalise"),
        });
    }
    Ok(q.map(|c| c / norm))
}

/// The rotation matrix of a quaternion `[w, x, y, z]` (normalised first).
pub fn quat_to_matrix(q: QuatWxyz) -> Result<Rotation3<f64>> {
    let [w, x, y, z] = normalize_quat(q)?;
    let m = Matrix3::new(
        1.0 - 2.0 * (y * y + z * z),
        2.0 * (x * y - w * z),
        2.0 * (x * z + w * y),
        2.0 * (x * y + w * z),
        1.0 - 2.0 * (x * x + z * z),
        2.0 * (y * z - w * x),
        2.0 * (x * z - w * y),
        2.0 * (y * z + w * x),
        1.0 - 2.0 * (x * x + y * y),
    );
    Ok(Rotation3::from_matrix_unchecked(m))
}

/// The canonical quaternion `[w, x, y, z]` (`w ≥ 0`) of a rotation matrix.
///
/// Uses Shepperd's method: the largest of the four squared components is
/// computed from the trace or a diagonal element, and the other three from
/// off-diagonal sums, so precision does not collapse near 180° rotations.
pub fn matrix_to_quat(rotation: &Rotation3<f64>) -> QuatWxyz {
    let m = rotation.matrix();
    let trace = m[(0, 0)] + m[(1, 1)] + m[(2, 2)];
    let candidates = [trace, m[(0, 0)], m[(1, 1)], m[(2, 2)]];
    let mut largest = 0;
    for (i, c) in candidates.iter().enumerate() {
        if *c > candidates[largest] {
            largest = i;
        }
    }
    let q = match largest {
        0 => {
            let s = (1.0 + trace).sqrt() * 2.0; // s = 4w
            [
                0.25 * s,
                (m[(2, 1)] - m[(1, 2)]) / s,
                (m[(0, 2)] - m[(2, 0)]) / s,
                (m[(1, 0)] - m[(0, 1)]) / s,
            ]
        }
        1 => {
            let s = (1.0 + m[(0, 0)] - m[(1, 1)] - m[(2, 2)]).sqrt() * 2.0; // s = 4x
            [
                (m[(2, 1)] - m[(1, 2)]) / s,
                0.25 * s,
                (m[(0, 1)] + m[(1, 0)]) / s,
                (m[(0, 2)] + m[(2, 0)]) / s,
            ]
        }
        2 => {
            let s = (1.0 + m[(1, 1)] - m[(0, 0)] - m[(2, 2)]).sqrt() * 2.0; // s = 4y
            [
                (m[(0, 2)] - m[(2, 0)]) / s,
                (m[(0, 1)] + m[(1, 0)]) / s,
                0.25 * s,
                (m[(1, 2)] + m[(2, 1)]) / s,
            ]
        }
        _ => {
            let s = (1.0 + m[(2, 2)] - m[(0, 0)] - m[(1, 1)]).sqrt() * 2.0; // s = 4z
            [
                (m[(1, 0)] - m[(0, 1)]) / s,
                (m[(0, 2)] + m[(2, 0)]) / s,
                (m[(1, 2)] + m[(2, 1)]) / s,
                0.25 * s,
            ]
        }
    };
    canonical_quat(normalize_unit(q))
}

/// Renormalises a quaternion that is known to be close to unit norm.
fn normalize_unit(q: QuatWxyz) -> QuatWxyz {
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    q.map(|c| c / norm)
}

/// Returns `q` or `−q`, whichever has `w ≥ 0` (ties broken on the first
/// non-zero component, so the result is unique).
pub fn canonical_quat(q: QuatWxyz) -> QuatWxyz {
    let first_nonzero = q.iter().copied().find(|c| *c != 0.0).unwrap_or(0.0);
    if q[0] < 0.0 || (q[0] == 0.0 && first_nonzero < 0.0) {
        q.map(|c| -c)
    } else {
        q
    }
}

/// The nearest rotation (in Frobenius norm) to an arbitrary 3×3 matrix, by
/// SVD with the determinant forced to +1.
///
/// Use this to repair matrices that lost orthonormality (float32 storage,
/// text files with few digits, accumulated products). Fails on NaN and on
/// matrices of rank below 2, which have no unique nearest rotation.
pub fn orthonormalize(matrix: &Matrix3<f64>) -> Result<Rotation3<f64>> {
    if matrix.iter().any(|c| !c.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "rotation matrix",
            index: 0,
        });
    }
    let svd = matrix.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(GeometryError::Degenerate {
            what: "orthonormalize",
            reason: "SVD did not converge".into(),
        });
    };
    let mut sv = svd.singular_values;
    sv.as_mut_slice().sort_by(|a, b| b.total_cmp(a));
    if sv[1] <= 1e-12 * sv[0].max(1e-300) {
        return Err(GeometryError::Degenerate {
            what: "orthonormalize",
            reason: format!("matrix has rank < 2 (singular values {sv:?})"),
        });
    }
    let mut correction = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        correction[(2, 2)] = -1.0;
    }
    // nalgebra sorts singular values in decreasing order, so the smallest is
    // the last column of U.
    Ok(Rotation3::from_matrix_unchecked(u * correction * v_t))
}

/// Whether `matrix` is a rotation to within `tolerance` (max-abs deviation of
/// `RᵀR` from identity, and determinant within `tolerance` of 1).
pub fn is_rotation(matrix: &Matrix3<f64>, tolerance: f64) -> bool {
    matrix.iter().all(|c| c.is_finite())
        && (matrix.transpose() * matrix - Matrix3::identity())
            .abs()
            .max()
            <= tolerance
        && (matrix.determinant() - 1.0).abs() <= tolerance
}

/// Rotation from an axis-angle vector (direction = axis, norm = angle in
/// radians), by Rodrigues' formula. The zero vector is the identity.
pub fn axis_angle_to_matrix(axis_angle: &Vector3<f64>) -> Result<Rotation3<f64>> {
    if axis_angle.iter().any(|c| !c.is_finite()) {
        return Err(GeometryError::NonFinite {
            what: "axis-angle",
            index: 0,
        });
    }
    Ok(Rotation3::new(*axis_angle))
}

/// The axis-angle vector of a rotation, with the angle in `[0, π]`.
///
/// Computed from the quaternion (`angle = 2·atan2(|v|, w)`), which stays
/// accurate both near 0 and near π, where the trace formula loses precision.
pub fn matrix_to_axis_angle(rotation: &Rotation3<f64>) -> Vector3<f64> {
    let [w, x, y, z] = matrix_to_quat(rotation);
    let v = Vector3::new(x, y, z);
    let sin_half = v.norm();
    if sin_half < 1e-300 {
        return Vector3::zeros();
    }
    let angle = 2.0 * sin_half.atan2(w);
    v * (angle / sin_half)
}

/// The angle in radians, in `[0, π]`, of the relative rotation `aᵀb`.
pub fn rotation_angle_between(a: &Rotation3<f64>, b: &Rotation3<f64>) -> f64 {
    matrix_to_axis_angle(&(a.inverse() * b)).norm()
}

/// The angle in radians of the rotation between two quaternions, in
/// `[0, π]`, with `q ≡ −q`: `2·acos(|qa·qb|)`, evaluated as
/// `4·atan2(|qa − s·qb|, |qa + s·qb|)` with `s = sign(qa·qb)` so that it keeps
/// full precision for tiny angles. Both inputs are normalised first.
pub fn quat_angular_distance(qa: QuatWxyz, qb: QuatWxyz) -> Result<f64> {
    let qa = normalize_quat(qa)?;
    let qb = normalize_quat(qb)?;
    Ok(unit_quat_angular_distance(&qa, &qb))
}

/// [`quat_angular_distance`] for inputs already known to be unit quaternions.
pub(crate) fn unit_quat_angular_distance(qa: &QuatWxyz, qb: &QuatWxyz) -> f64 {
    let dot: f64 = qa.iter().zip(qb).map(|(a, b)| a * b).sum();
    let s = if dot < 0.0 { -1.0 } else { 1.0 };
    let mut diff = 0.0;
    let mut sum = 0.0;
    for (a, b) in qa.iter().zip(qb) {
        diff += (a - s * b).powi(2);
        sum += (a + s * b).powi(2);
    }
    // |qa − qb| = 2 sin(φ/2), |qa + qb| = 2 cos(φ/2) for the 4D angle φ, and
    // the rotation angle is 2φ.
    4.0 * diff.sqrt().atan2(sum.sqrt())
}

/// A random rotation drawn uniformly from SO(3) (Shoemake's method).
pub fn random_rotation<R: rand::Rng + ?Sized>(rng: &mut R) -> Rotation3<f64> {
    use rand::RngExt;
    let u1: f64 = rng.random();
    let u2: f64 = rng.random::<f64>() * std::f64::consts::TAU;
    let u3: f64 = rng.random::<f64>() * std::f64::consts::TAU;
    let a = (1.0 - u1).sqrt();
    let b = u1.sqrt();
    let q = [b * u3.cos(), a * u2.sin(), a * u2.cos(), b * u3.sin()];
    // A unit quaternion by construction, so this cannot fail.
    let [w, x, y, z] = q;
    let uq = nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    uq.to_rotation_matrix()
}

/// A rotation of `angle` radians about a unit axis.
pub fn rotation_about(axis: &Unit<Vector3<f64>>, angle: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(axis, angle)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{SeedableRng, rngs::StdRng};

    // ---------------------------------------------------------------------
    // Quaternion <-> matrix
    // ---------------------------------------------------------------------

    #[test]
    fn quat_of_90_degrees_about_z() {
        // q = [cos 45°, 0, 0, sin 45°] rotates x onto y: R = [[0,-1,0],[1,0,0],[0,0,1]].
        let h = std::f64::consts::FRAC_1_SQRT_2;
        let r = quat_to_matrix([h, 0.0, 0.0, h]).unwrap();
        let expected = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        assert!((r.matrix() - expected).abs().max() < 1e-15);
        let q = matrix_to_quat(&r);
        assert!((q[0] - h).abs() < 1e-15 && (q[3] - h).abs() < 1e-15);
    }

    #[test]
    fn round_trip_random_rotations_including_near_pi() {
        let mut rng = StdRng::seed_from_u64(7);
        for i in 0..2000 {
            let r = if i % 4 == 0 {
                // Near-π rotations, where the trace formula fails.
                let axis = Unit::new_normalize(random_rotation(&mut rng) * Vector3::x());
                rotation_about(&axis, std::f64::consts::PI - 1e-9 * (i as f64))
            } else {
                random_rotation(&mut rng)
            };
            let q = matrix_to_quat(&r);
            assert!(q[0] >= 0.0);
            let back = quat_to_matrix(q).unwrap();
            assert!(
                (back.matrix() - r.matrix()).abs().max() < 1e-12,
                "iteration {i}"
            );
        }
    }

    #[test]
    fn q_and_minus_q_are_the_same_rotation() {
        let q = [0.3, -0.5, 0.1, 0.8];
        let a = quat_to_matrix(q).unwrap();
        let b = quat_to_matrix(q.map(|c| -c)).unwrap();
        assert!((a.matrix() - b.matrix()).abs().max() < 1e-15);
        assert!(quat_angular_distance(q, q.map(|c| -c)).unwrap() < 1e-15);
    }

    #[test]
    fn degenerate_quaternions_are_errors() {
        assert!(matches!(
            quat_to_matrix([0.0; 4]),
            Err(GeometryError::Degenerate { .. })
        ));
        assert!(matches!(
            quat_to_matrix([f64::NAN, 0.0, 0.0, 1.0]),
            Err(GeometryError::NonFinite { .. })
        ));
    }

    // ---------------------------------------------------------------------
    // Axis-angle, distances, orthonormalisation
    // ---------------------------------------------------------------------

    #[test]
    fn axis_angle_round_trip_and_distance() {
        // 0.7 rad about (1, 2, 2)/3.
        let aa = Vector3::new(1.0, 2.0, 2.0) / 3.0 * 0.7;
        let r = axis_angle_to_matrix(&aa).unwrap();
        assert!((matrix_to_axis_angle(&r) - aa).norm() < 1e-14);
        assert!((rotation_angle_between(&Rotation3::identity(), &r) - 0.7).abs() < 1e-14);
        // Tiny angles keep precision: 1e-10 rad.
        let tiny = axis_angle_to_matrix(&Vector3::new(0.0, 1e-10, 0.0)).unwrap();
        let d = rotation_angle_between(&Rotation3::identity(), &tiny);
        assert!((d - 1e-10).abs() < 1e-20, "{d}");
        let q_tiny = matrix_to_quat(&tiny);
        let dq = quat_angular_distance([1.0, 0.0, 0.0, 0.0], q_tiny).unwrap();
        assert!((dq - 1e-10).abs() < 1e-20, "{dq}");
    }

    #[test]
    fn orthonormalize_repairs_a_perturbed_rotation() {
        let mut rng = StdRng::seed_from_u64(3);
        let r = random_rotation(&mut rng);
        let noisy = r.matrix() + Matrix3::from_element(1e-4);
        let fixed = orthonormalize(&noisy).unwrap();
        assert!(is_rotation(fixed.matrix(), 1e-12));
        assert!(rotation_angle_between(&r, &fixed) < 1e-3);
        // A reflection becomes the nearest proper rotation (det +1).
        let reflection = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, -1.0));
        let proper = orthonormalize(&reflection).unwrap();
        assert!((proper.matrix().determinant() - 1.0).abs() < 1e-12);
        assert!(matches!(
            orthonormalize(&Matrix3::zeros()),
            Err(GeometryError::Degenerate { .. })
        ));
    }
}
