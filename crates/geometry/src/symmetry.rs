//! Object symmetries and canonical poses.
//!
//! A symmetric object looks the same under its symmetry transforms `S`, so
//! the poses `P ∘ S` all explain the same image. A network that regresses
//! a pose directly needs one of them as its target;
//! [`Symmetries::canonical_pose`] picks the one whose rotation is closest to
//! the identity (the largest `tr(R·R_S)`), which depends only on the set of
//! equivalent poses and so only on the image.

use nalgebra::{Matrix3, Point3, Unit, Vector3};

use crate::pose::Pose;
use crate::rotation::rotation_about;

/// A continuous symmetry: any rotation about `axis` through `offset`
/// (object frame, metres).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousSymmetry {
    /// The rotation axis.
    pub axis: Unit<Vector3<f64>>,
    /// A point on the axis, metres.
    pub offset: Point3<f64>,
}

impl ContinuousSymmetry {
    /// The symmetry transform of angle `angle` (radians).
    pub fn transform(&self, angle: f64) -> Pose {
        let r = rotation_about(&self.axis, angle);
        Pose::new(r, self.offset.coords - r * self.offset.coords)
    }
}

/// The symmetries of an object (the BOP `models_info` entries).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Symmetries {
    /// Discrete symmetry transforms, identity excluded.
    pub discrete: Vec<Pose>,
    /// Continuous symmetries (objects have at most one in BOP).
    pub continuous: Vec<ContinuousSymmetry>,
}

/// `tr(R · [a]×)` and `aᵀ R a`: with `A = tr R − aᵀRa` and `B` the first,
/// `tr(R·R_a(θ)) = A cos θ + B sin θ + aᵀRa`.
fn trace_terms(r: &Matrix3<f64>, a: &Vector3<f64>) -> (f64, f64, f64) {
    let skew = a.cross_matrix();
    let b = (r * skew).trace();
    let ara = a.dot(&(r * a));
    (r.trace() - ara, b, ara)
}

impl Symmetries {
    /// Whether the object has any symmetry.
    pub fn is_empty(&self) -> bool {
        self.discrete.is_empty() && self.continuous.is_empty()
    }

    /// The pose among `pose ∘ S` (S a symmetry, or a discrete one followed
    /// by a rotation about the first continuous axis) whose rotation is
    /// closest to the identity; `pose` itself when there are no symmetries.
    /// Ties keep the earlier candidate (the identity first).
    pub fn canonical_pose(&self, pose: &Pose) -> Pose {
        let candidates =
            std::iter::once(*pose).chain(self.discrete.iter().map(|s| pose.compose(s)));
        let mut best = *pose;
        let mut best_trace = f64::NEG_INFINITY;
        for p in candidates {
            let q = match self.continuous.first() {
                Some(c) => {
                    let r = p.rotation.matrix();
                    let (a, b, _) = trace_terms(r, c.axis.as_ref());
                    // Maximise A cos θ + B sin θ.
                    let theta = if a.abs() + b.abs() > 0.0 {
                        b.atan2(a)
                    } else {
                        0.0
                    };
                    p.compose(&c.transform(theta))
                }
                None => p,
            };
            let t = q.rotation.matrix().trace();
            if t > best_trace + 1e-12 {
                best_trace = t;
                best = q;
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::random_rotation;
    use rand::{SeedableRng, rngs::StdRng};
    use std::f64::consts::PI;

    fn z_axis(offset: [f64; 3]) -> ContinuousSymmetry {
        ContinuousSymmetry {
            axis: Vector3::z_axis(),
            offset: Point3::from(offset),
        }
    }

    #[test]
    fn continuous_canonical_pose_is_the_same_for_every_equivalent_pose() {
        let mut rng = StdRng::seed_from_u64(3);
        let sym = Symmetries {
            discrete: Vec::new(),
            continuous: vec![z_axis([0.0, 0.01, 0.02])],
        };
        for _ in 0..20 {
            let pose = Pose::new(random_rotation(&mut rng), Vector3::new(0.1, -0.05, 0.7));
            let canonical = sym.canonical_pose(&pose);
            // The same set of poses gives the same representative.
            for angle in [0.3, 1.7, -2.9] {
                let other = pose.compose(&sym.continuous[0].transform(angle));
                let c2 = sym.canonical_pose(&other);
                assert!(c2.rotation_error_deg(&canonical) < 1e-6);
                assert!(c2.translation_error_m(&canonical) < 1e-9);
            }
            // It is one of them: model points on the axis do not move.
            let on_axis = Point3::new(0.0, 0.01, 0.05);
            let d = (canonical.transform_point(&on_axis) - pose.transform_point(&on_axis)).norm();
            assert!(d < 1e-9, "{d}");
            // And no sampled angle is closer to the identity.
            let best = canonical.rotation.matrix().trace();
            for k in 0..360 {
                let p = pose.compose(&sym.continuous[0].transform(k as f64 * PI / 180.0));
                assert!(p.rotation.matrix().trace() <= best + 1e-9);
            }
        }
    }

    #[test]
    fn discrete_canonical_pose_picks_the_closest_flip() {
        // A box with 180° flips about x, y and z: a pose rotated 170° about
        // z has the z-flip as its canonical form, 10° from the identity.
        let flip =
            |axis: Unit<Vector3<f64>>| Pose::new(rotation_about(&axis, PI), Vector3::zeros());
        let sym = Symmetries {
            discrete: vec![
                flip(Vector3::x_axis()),
                flip(Vector3::y_axis()),
                flip(Vector3::z_axis()),
            ],
            continuous: Vec::new(),
        };
        let pose = Pose::new(
            rotation_about(&Vector3::z_axis(), 170f64.to_radians()),
            Vector3::new(0.0, 0.0, 0.5),
        );
        let c = sym.canonical_pose(&pose);
        let angle = c.rotation.angle().to_degrees();
        assert!((angle - 10.0).abs() < 1e-9, "{angle}");
        // No symmetry: unchanged.
        assert_eq!(Symmetries::default().canonical_pose(&pose), pose);
    }
}
