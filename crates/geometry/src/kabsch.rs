//! Rigid alignment of corresponding 3D point sets (Kabsch / Umeyama without
//! scale), used by EPnP and by ICP-style refinement.

use nalgebra::{Matrix3, Point3, Vector3};

use crate::error::{GeometryError, Result, check_finite};
use crate::pose::Pose;

/// The pose minimising `Σ wᵢ |R·srcᵢ + t − dstᵢ|²`.
///
/// `weights` (if given) must be finite and non-negative with a positive sum.
/// Needs at least three non-collinear points with positive weight.
pub fn rigid_transform(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
) -> Result<Pose> {
    if src.len() != dst.len() {
        return Err(GeometryError::LengthMismatch {
            what: "rigid_transform (src vs dst)",
            left: src.len(),
            right: dst.len(),
        });
    }
    if src.len() < 3 {
        return Err(GeometryError::TooFewPoints {
            what: "rigid_transform",
            needed: 3,
            got: src.len(),
        });
    }
    check_finite("rigid_transform src", src)?;
    check_finite("rigid_transform dst", dst)?;
    let ones;
    let w = match weights {
        Some(w) => {
            if w.len() != src.len() {
                return Err(GeometryError::LengthMismatch {
                    what: "rigid_transform (weights vs points)",
                    left: w.len(),
                    right: src.len(),
                });
            }
            if let Some(index) = w.iter().position(|x| !x.is_finite() || *x < 0.0) {
                return Err(GeometryError::NonFinite {
                    what: "rigid_transform weights",
                    index,
                });
            }
            w
        }
        None => {
            ones = vec![1.0; src.len()];
            &ones
        }
    };
    let total: f64 = w.iter().sum();
    if total <= 0.0 {
        return Err(GeometryError::Degenerate {
            what: "rigid_transform",
            reason: "weights sum to zero".into(),
        });
    }
    let mean = |pts: &[Point3<f64>]| -> Vector3<f64> {
        pts.iter()
            .zip(w)
            .map(|(p, wi)| p.coords * *wi)
            .sum::<Vector3<f64>>()
            / total
    };
    let (mu_s, mu_d) = (mean(src), mean(dst));
    let mut cov = Matrix3::zeros();
    for ((s, d), wi) in src.iter().zip(dst).zip(w) {
        cov += (d.coords - mu_d) * (s.coords - mu_s).transpose() * *wi;
    }
    let svd = cov.svd(true, true);
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(GeometryError::Degenerate {
            what: "rigid_transform",
            reason: "SVD did not converge".into(),
        });
    };
    let sv = svd.singular_values;
    if sv[1] <= 1e-12 * sv[0] || sv[0] <= 0.0 {
        return Err(GeometryError::Degenerate {
            what: "rigid_transform",
            reason: "points are collinear or coincident".into(),
        });
    }
    let mut d = Matrix3::identity();
    if (u * v_t).determinant() < 0.0 {
        d[(2, 2)] = -1.0;
    }
    let r = nalgebra::Rotation3::from_matrix_unchecked(u * d * v_t);
    let t = mu_d - r * mu_s;
    Ok(Pose::new(r, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::random_rotation;
    use rand::{RngExt, SeedableRng, rngs::StdRng};

    #[test]
    fn recovers_a_random_pose_exactly() {
        let mut rng = StdRng::seed_from_u64(11);
        for _ in 0..50 {
            let pose = Pose::new(random_rotation(&mut rng), Vector3::new(0.1, -0.2, 0.7));
            let src: Vec<_> = (0..10)
                .map(|_| Point3::new(rng.random(), rng.random(), rng.random()))
                .collect();
            let dst = pose.transform_points(&src);
            let est = rigid_transform(&src, &dst, None).unwrap();
            assert!(est.rotation_error_deg(&pose) < 1e-9);
            assert!(est.translation_error_m(&pose) < 1e-12);
        }
    }

    #[test]
    fn planar_points_give_a_proper_rotation() {
        // Three points in the z = 0 plane: the reflection ambiguity is
        // resolved to det(R) = +1.
        let src = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
        ];
        let est = rigid_transform(&src, &src, None).unwrap();
        assert!(est.rotation_error_deg(&Pose::identity()) < 1e-12);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let line: Vec<_> = (0..5).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            rigid_transform(&line, &line, None),
            Err(GeometryError::Degenerate { .. })
        ));
        assert!(rigid_transform(&line[..2], &line[..2], None).is_err());
        assert!(rigid_transform(&line, &line[..4], None).is_err());
        assert!(rigid_transform(&line, &line, Some(&[0.0; 5])).is_err());
    }
}
