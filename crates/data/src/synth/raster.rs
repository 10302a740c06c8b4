//! A small software rasteriser: z-buffer, perspective-correct
//! interpolation of object coordinates and vertex colours, procedural
//! textures, Lambert shading, per-instance full and visible masks.
//!
//! Pixel centres are sampled at integer coordinates, matching
//! [`posekit_geometry::Intrinsics`]; a pixel is covered when its centre lies
//! inside the projected triangle (edges inclusive).

use nalgebra::{Point3, Vector3};
use posekit_geometry::{Intrinsics, Pose};

use super::meshes::ProceduralObject;

/// Depth below which triangles are not drawn (metres).
pub const NEAR_PLANE_M: f64 = 0.05;

/// Colour, depth and instance buffers of one frame.
#[derive(Debug, Clone)]
pub struct RenderBuffers {
    /// Width.
    pub width: usize,
    /// Height.
    pub height: usize,
    /// Linear RGB in `[0, 1]`.
    pub color: Vec<[f32; 3]>,
    /// Camera-frame depth (z), metres; infinity where nothing was drawn.
    pub depth: Vec<f64>,
    /// Index + 1 of the visible instance; 0 for background.
    pub instance: Vec<u16>,
    /// Per instance, the pixels its full silhouette covers, ignoring occlusion.
    pub full: Vec<Vec<bool>>,
}

impl RenderBuffers {
    /// Empty buffers.
    pub fn new(width: usize, height: usize) -> Self {
        let n = width * height;
        Self {
            width,
            height,
            color: vec![[0.0; 3]; n],
            depth: vec![f64::INFINITY; n],
            instance: vec![0; n],
            full: Vec::new(),
        }
    }
}

/// Lighting of a frame.
#[derive(Debug, Clone, Copy)]
pub struct Light {
    /// Unit direction towards the light, camera frame.
    pub direction: Vector3<f64>,
    /// Ambient share in `[0, 1]`.
    pub ambient: f32,
}

/// Draws one object instance into the buffers (its index becomes
/// `buffers.full.len()` before the call).
pub fn draw(
    buffers: &mut RenderBuffers,
    object: &ProceduralObject,
    pose: &Pose,
    k: &Intrinsics,
    light: &Light,
) {
    let (w, h) = (buffers.width, buffers.height);
    let id = buffers.full.len() as u16 + 1;
    let mut full = vec![false; w * h];
    let mesh = &object.mesh;
    let cam: Vec<Point3<f64>> = mesh
        .positions
        .iter()
        .map(|p| pose.transform_point(p))
        .collect();
    let white = [255u8; 3];
    for face in &mesh.faces {
        let [i0, i1, i2] = face.map(|i| i as usize);
        let (c0, c1, c2) = (cam[i0], cam[i1], cam[i2]);
        if c0.z < NEAR_PLANE_M || c1.z < NEAR_PLANE_M || c2.z < NEAR_PLANE_M {
            continue;
        }
        let s0 = k.project_unchecked(&c0);
        let s1 = k.project_unchecked(&c1);
        let s2 = k.project_unchecked(&c2);
        let area = edge(s0.x, s0.y, s1.x, s1.y, s2.x, s2.y);
        if area.abs() < 1e-12 {
            continue;
        }
        // Flat Lambert shading with the normal turned towards the camera.
        let mut normal = (c1 - c0).cross(&(c2 - c0));
        let nn = normal.norm();
        if nn <= 0.0 {
            continue;
        }
        normal /= nn;
        if normal.dot(&c0.coords) > 0.0 {
            normal = -normal;
        }
        let shade =
            light.ambient + (1.0 - light.ambient) * normal.dot(&light.direction).max(0.0) as f32;
        let x_min = s0.x.min(s1.x).min(s2.x).ceil().max(0.0) as i64;
        let x_max = s0.x.max(s1.x).max(s2.x).floor().min(w as f64 - 1.0) as i64;
        let y_min = s0.y.min(s1.y).min(s2.y).ceil().max(0.0) as i64;
        let y_max = s0.y.max(s1.y).max(s2.y).floor().min(h as f64 - 1.0) as i64;
        if x_min > x_max || y_min > y_max {
            continue;
        }
        let (p0, p1, p2) = (mesh.positions[i0], mesh.positions[i1], mesh.positions[i2]);
        let colors = mesh.colors.as_deref();
        let vc = |i: usize| colors.map_or(white, |c| c[i]);
        let (v0, v1, v2) = (vc(i0), vc(i1), vc(i2));
        let (iz0, iz1, iz2) = (1.0 / c0.z, 1.0 / c1.z, 1.0 / c2.z);
        let textured = object
            .image
            .as_deref()
            .zip(mesh.uvs.as_deref())
            .map(|(image, uvs)| (image, [uvs[i0], uvs[i1], uvs[i2]]));
        for y in y_min..=y_max {
            let py = y as f64;
            for x in x_min..=x_max {
                let px = x as f64;
                let b0 = edge(s1.x, s1.y, s2.x, s2.y, px, py) / area;
                let b1 = edge(s2.x, s2.y, s0.x, s0.y, px, py) / area;
                let b2 = 1.0 - b0 - b1;
                if b0 < 0.0 || b1 < 0.0 || b2 < 0.0 {
                    continue;
                }
                let i = y as usize * w + x as usize;
                full[i] = true;
                // Perspective-correct weights: screen barycentrics / z, renormalised.
                let inv_z = b0 * iz0 + b1 * iz1 + b2 * iz2;
                let z = 1.0 / inv_z;
                if z >= buffers.depth[i] {
                    continue;
                }
                let (q0, q1, q2) = (b0 * iz0 * z, b1 * iz1 * z, b2 * iz2 * z);
                let obj = Point3::from(p0.coords * q0 + p1.coords * q1 + p2.coords * q2);
                let tex = match textured {
                    Some((image, [t0, t1, t2])) => super::meshes::sample_texture(
                        image,
                        [0, 1].map(|a| t0[a] * q0 + t1[a] * q1 + t2[a] * q2),
                    ),
                    None => object.texture.color_at(&obj),
                };
                let mut rgb = [0.0f32; 3];
                for c in 0..3 {
                    let vert =
                        (v0[c] as f64 * q0 + v1[c] as f64 * q1 + v2[c] as f64 * q2) as f32 / 255.0;
                    rgb[c] = tex[c] * vert * shade;
                }
                buffers.depth[i] = z;
                buffers.color[i] = rgb;
                buffers.instance[i] = id;
            }
        }
    }
    buffers.full.push(full);
}

#[inline]
fn edge(ax: f64, ay: f64, bx: f64, by: f64, px: f64, py: f64) -> f64 {
    (bx - ax) * (py - ay) - (by - ay) * (px - ax)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synth::meshes::BuiltinObject;
    use nalgebra::Rotation3;

    #[test]
    fn a_box_face_on_renders_its_exact_footprint_and_depth() {
        // The 10 × 7 × 5 cm box at 0.5 m, axis-aligned: its front face
        // (z = −2.5 cm in the object frame) is at depth 0.475 m and projects to
        // x ∈ 320 ± 500·0.05/0.475, y ∈ 240 ± 500·0.035/0.475.
        let k = Intrinsics::new(500.0, 500.0, 320.0, 240.0).unwrap();
        let obj = BuiltinObject::Box.build(16);
        let pose = Pose::new(Rotation3::identity(), Vector3::new(0.0, 0.0, 0.5));
        let mut b = RenderBuffers::new(640, 480);
        let light = Light {
            direction: Vector3::new(0.0, 0.0, -1.0),
            ambient: 0.3,
        };
        draw(&mut b, &obj, &pose, &k, &light);
        let hx: f64 = 500.0 * 0.05 / 0.475;
        let hy: f64 = 500.0 * 0.035 / 0.475;
        let expected = ((320.0 + hx).floor() - (320.0 - hx).ceil() + 1.0)
            * ((240.0 + hy).floor() - (240.0 - hy).ceil() + 1.0);
        let visible = b.instance.iter().filter(|&&v| v == 1).count();
        assert_eq!(visible as f64, expected);
        assert_eq!(b.full[0].iter().filter(|&&v| v).count(), visible);
        let centre = 240 * 640 + 320;
        assert!((b.depth[centre] - 0.475).abs() < 1e-12);
        // Facing the light: full Lambert term, z faces are blue (60, 90, 220).
        let c = b.color[centre];
        assert!(
            (c[2] - 220.0 / 255.0).abs() < 1e-5 && (c[0] - 60.0 / 255.0).abs() < 1e-5,
            "{c:?}"
        );
    }

    #[test]
    fn nearer_objects_occlude_and_full_masks_ignore_occlusion() {
        let k = Intrinsics::new(500.0, 500.0, 320.0, 240.0).unwrap();
        let obj = BuiltinObject::Box.build(8);
        let light = Light {
            direction: Vector3::new(0.0, 0.0, -1.0),
            ambient: 0.3,
        };
        let mut b = RenderBuffers::new(640, 480);
        draw(
            &mut b,
            &obj,
            &Pose::new(Rotation3::identity(), Vector3::new(0.0, 0.0, 0.8)),
            &k,
            &light,
        );
        draw(
            &mut b,
            &obj,
            &Pose::new(Rotation3::identity(), Vector3::new(0.03, 0.0, 0.5)),
            &k,
            &light,
        );
        let centre = 240 * 640 + 320;
        assert_eq!(b.instance[centre], 2);
        assert!(b.full[0][centre] && b.full[1][centre]);
        let visible_far = b.instance.iter().filter(|&&v| v == 1).count();
        let full_far = b.full[0].iter().filter(|&&v| v).count();
        assert!(visible_far < full_far && visible_far > 0);
    }
}
