//! What a generated frame shows besides its objects: the light and the
//! backdrop plane; and the Gaussian noise of the depth and the placements.

use nalgebra::{Point2, Point3, Vector3};
use posekit_geometry::Intrinsics;
use rand::{Rng, RngExt};

use super::raster::{Light, RenderBuffers};

/// A light from a random direction in front of the camera with a random
/// ambient share.
pub(super) fn random_light<R: Rng>(rng: &mut R) -> Light {
    Light {
        direction: Vector3::new(
            rng.random_range(-0.6..0.6),
            rng.random_range(-0.6..0.6),
            -1.0,
        )
        .normalize(),
        ambient: rng.random_range(0.25..0.45),
    }
}

/// A tilted background plane 0.3–0.8 m behind the farthest objects, with
/// a procedural colour pattern.
pub(super) fn background<R: Rng>(
    buffers: &mut RenderBuffers,
    k: &Intrinsics,
    far_m: f64,
    rng: &mut R,
) {
    let (a, b) = (rng.random_range(-0.25..0.25), rng.random_range(-0.25..0.25));
    let d = far_m + rng.random_range(0.3..0.8);
    background_plane(buffers, k, [a, b, d], rng);
}

/// Draws the plane `a·X + b·Y + Z = d` (camera frame, metres) behind
/// everything, with a random two-colour pattern; a ray that misses it (above
/// a table's horizon) reads as far away.
pub(super) fn background_plane<R: Rng>(
    buffers: &mut RenderBuffers,
    k: &Intrinsics,
    [a, b, d]: [f64; 3],
    rng: &mut R,
) {
    let base: [f32; 3] = [
        rng.random_range(0.1..0.9),
        rng.random_range(0.1..0.9),
        rng.random_range(0.1..0.9),
    ];
    let alt: [f32; 3] = [
        rng.random_range(0.1..0.9),
        rng.random_range(0.1..0.9),
        rng.random_range(0.1..0.9),
    ];
    let freq = rng.random_range(20.0..60.0);
    for y in 0..buffers.height {
        for x in 0..buffers.width {
            let n = k.normalize(&Point2::new(x as f64, y as f64));
            // Plane a·X + b·Y + Z = d: along the ray (n.x, n.y, 1)·Z.
            let facing = a * n.x + b * n.y + 1.0;
            let z = if facing > 1e-3 { d / facing } else { 1e3 };
            let p = Point3::new(n.x * z, n.y * z, z);
            let t = (0.5 + 0.5 * ((p.x * freq).sin() * (p.y * freq * 0.7).cos())) as f32;
            let i = y * buffers.width + x;
            buffers.depth[i] = z;
            buffers.color[i] = [0, 1, 2].map(|c| base[c] * (1.0 - t) + alt[c] * t);
        }
    }
}

/// A standard normal sample (Box–Muller).
pub(super) fn gaussian<R: Rng>(rng: &mut R) -> f64 {
    let u1: f64 = rng.random_range(f64::EPSILON..1.0);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}
