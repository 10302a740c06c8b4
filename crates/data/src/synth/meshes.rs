//! The built-in procedural objects of the synthetic generator: distinct
//! shapes and textures, with their symmetries declared as data.
//!
//! Lengths in metres. Every object is a closed triangle mesh with per-vertex
//! colours and a procedural texture evaluated per pixel from the
//! (perspective-correct) object coordinates. The `mug` and `cup` share one
//! texture and differ only by the handle, the same-texture / different-shape
//! pair of the RGB-D classifier (the UAV-system paper).

use std::f64::consts::{PI, TAU};

use nalgebra::{Point3, Rotation3, Vector3};
use posekit_geometry::Pose;
use serde::{Deserialize, Serialize};

use crate::ply::Mesh;

/// A procedural texture: colour as a function of the object-frame position.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum Texture {
    /// One colour.
    Solid([f32; 3]),
    /// Bands perpendicular to object z, `period_m` wide (rotation-invariant
    /// about z).
    StripesZ {
        /// Band width × 2, metres.
        period_m: f64,
        /// The two colours.
        colors: [[f32; 3]; 2],
    },
    /// A 3D checkerboard of cells `cell_m` wide.
    Checker {
        /// Cell size, metres.
        cell_m: f64,
        /// The two colours.
        colors: [[f32; 3]; 2],
    },
    /// A colour for every point: each of the three object axes drives
    /// one colour channel (`channels[c]` is the axis of channel `c`),
    /// `0.5 + 0.5·tanh(coordinate / scale_m)`. No rotation but the identity
    /// leaves it unchanged.
    Axes {
        /// Length over which a channel goes from dark to bright, metres.
        scale_m: f64,
        /// The object axis (0 = x, 1 = y, 2 = z) of each colour channel.
        channels: [usize; 3],
    },
    /// Smooth value noise between two colours.
    Marble {
        /// Feature size, metres.
        scale_m: f64,
        /// The two colours.
        colors: [[f32; 3]; 2],
    },
}

impl Texture {
    /// The texture colour at an object-frame position, RGB in `[0, 1]`.
    pub fn color_at(&self, p: &Point3<f64>) -> [f32; 3] {
        match *self {
            Texture::Solid(c) => c,
            Texture::StripesZ { period_m, colors } => {
                colors[(cell_index(p.z / period_m).rem_euclid(2.0)) as usize]
            }
            Texture::Checker { cell_m, colors } => {
                let s =
                    cell_index(p.x / cell_m) + cell_index(p.y / cell_m) + cell_index(p.z / cell_m);
                colors[s.rem_euclid(2.0) as usize]
            }
            Texture::Axes { scale_m, channels } => {
                channels.map(|a| (0.5 + 0.5 * (p.coords[a.min(2)] / scale_m).tanh()) as f32)
            }
            Texture::Marble { scale_m, colors } => {
                let v = p.coords / scale_m;
                let t = 0.5
                    + 0.5 * (v.x * 1.7 + (v.y * 2.3).sin() * 1.5 + (v.z * 1.3 + v.x).cos()).sin();
                let t = t as f32;
                [0, 1, 2].map(|i| colors[0][i] * (1.0 - t) + colors[1][i] * t)
            }
        }
    }
}

/// The cell a coordinate (in cells) falls in. A face that lies on a cell
/// boundary (the cup's base and rim are whole cells from its centre) reads
/// as the cell above it, one colour, instead of whichever side the
/// rounding of each pixel's interpolated position lands on.
fn cell_index(a: f64) -> f64 {
    (a + 1e-9).floor()
}

/// Declared symmetry of an object (what `models_info.json` lists).
#[derive(Debug, Clone, PartialEq)]
pub enum Symmetry {
    /// None.
    None,
    /// A finite set of poses (identity excluded) that leave shape and
    /// appearance unchanged.
    Discrete(Vec<Pose>),
    /// Rotation about `axis` through `offset_m`.
    Continuous {
        /// Unit axis.
        axis: Vector3<f64>,
        /// A point on the axis, metres.
        offset_m: Point3<f64>,
    },
    /// A user model's symmetries as its `models_info.json` states them
    /// (BOP's fields, millimetres), written back unchanged.
    Bop {
        /// `symmetries_discrete`: row-major 4×4 matrices, mm.
        discrete: Vec<Vec<f64>>,
        /// `symmetries_continuous`.
        continuous: Vec<crate::bop::ContinuousSymmetry>,
    },
}

/// The built-in shapes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BuiltinObject {
    /// 10 × 7 × 5 cm box, one colour per face axis: discrete symmetry
    /// (180° about x, y and z).
    Box,
    /// r = 3.5 cm, h = 11 cm cylinder with bands along its axis: continuous
    /// symmetry about z.
    Cylinder,
    /// r = 4 cm, h = 9 cm cone, one colour: continuous symmetry about z.
    Cone,
    /// R = 4 cm, r = 1.2 cm torus with a 3-D checker texture: discrete
    /// symmetry (180° about x, y and z; a half turn keeps the checker's
    /// parity).
    Torus,
    /// An L-shaped bracket with marbled texture: no symmetry.
    LBracket,
    /// A mug (cylinder shell with a handle), checker texture shared with
    /// `Cup`: no symmetry.
    Mug,
    /// The mug without its handle, same texture: discrete symmetry (180°
    /// about z; the checker breaks every other turn about its axis).
    Cup,
    /// A power drill: a body, a handle below its back half and a chuck at
    /// the front, coloured by position ([`Texture::Axes`]): no symmetry in
    /// shape or texture.
    Drill,
    /// A camera: a body, a lens off-centre on its front and a viewfinder
    /// on top at the other side; coloured by position: no symmetry.
    Camera,
    /// A duck: a round body, a head above its front and a beak; coloured
    /// by position: no symmetry.
    Duck,
    /// A kettle: a body, a spout on one side and a handle on the other;
    /// coloured by position: no symmetry.
    Kettle,
}

impl BuiltinObject {
    /// Every built-in object, in object-id order (id = index + 1).
    pub const ALL: [BuiltinObject; 7] = [
        BuiltinObject::Box,
        BuiltinObject::Cylinder,
        BuiltinObject::Cone,
        BuiltinObject::Torus,
        BuiltinObject::LBracket,
        BuiltinObject::Mug,
        BuiltinObject::Cup,
    ];

    /// The objects no rotation maps onto themselves in shape or texture,
    /// whose poses a network can learn without ambiguity (object ids 8–11
    /// after [`Self::ALL`] in [`Self::EVERY`]).
    pub const ASYMMETRIC: [BuiltinObject; 4] = [
        BuiltinObject::Drill,
        BuiltinObject::Camera,
        BuiltinObject::Duck,
        BuiltinObject::Kettle,
    ];

    /// Every object, the default seven first.
    pub const EVERY: [BuiltinObject; 11] = [
        BuiltinObject::Box,
        BuiltinObject::Cylinder,
        BuiltinObject::Cone,
        BuiltinObject::Torus,
        BuiltinObject::LBracket,
        BuiltinObject::Mug,
        BuiltinObject::Cup,
        BuiltinObject::Drill,
        BuiltinObject::Camera,
        BuiltinObject::Duck,
        BuiltinObject::Kettle,
    ];

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            BuiltinObject::Box => "box",
            BuiltinObject::Cylinder => "cylinder",
            BuiltinObject::Cone => "cone",
            BuiltinObject::Torus => "torus",
            BuiltinObject::LBracket => "l_bracket",
            BuiltinObject::Mug => "mug",
            BuiltinObject::Cup => "cup",
            BuiltinObject::Drill => "drill",
            BuiltinObject::Camera => "camera",
            BuiltinObject::Duck => "duck",
            BuiltinObject::Kettle => "kettle",
        }
    }

    /// The built-in object that is this one without a part and shares its
    /// texture (the mug's is the cup), if any.
    pub fn without_part(self) -> Option<BuiltinObject> {
        match self {
            BuiltinObject::Mug => Some(BuiltinObject::Cup),
            _ => None,
        }
    }

    /// Builds the object with about `detail` segments around curved parts
    /// (triangle counts grow with `detail²`: the mug has about 3.3k at 24
    /// and 9–10k at 40). `detail` is rounded up to an even count, at least
    /// 8, so that the declared half turns map the tessellated surface onto
    /// itself.
    pub fn build(self, detail: usize) -> ProceduralObject {
        let n = detail.max(8).div_ceil(2) * 2;
        let mug_texture = Texture::Checker {
            cell_m: 0.015,
            colors: [[0.85, 0.15, 0.1], [0.95, 0.9, 0.8]],
        };
        let (mesh, texture, symmetry) = match self {
            BuiltinObject::Box => {
                let mut m = MeshBuilder::default();
                m.cuboid(
                    Point3::new(-0.05, -0.035, -0.025),
                    Vector3::new(0.1, 0.07, 0.05),
                    n / 4,
                    true,
                );
                (
                    m.finish(),
                    Texture::Solid([1.0, 1.0, 1.0]),
                    half_turns(&[Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()]),
                )
            }
            BuiltinObject::Cylinder => {
                let mut m = MeshBuilder::default();
                m.lathe(
                    &[(0.0, -0.055), (0.035, -0.055), (0.035, 0.055), (0.0, 0.055)],
                    n,
                    n / 2,
                );
                (
                    m.finish(),
                    Texture::StripesZ {
                        period_m: 0.02,
                        colors: [[0.1, 0.4, 0.9], [0.95, 0.85, 0.2]],
                    },
                    z_axis_symmetry(),
                )
            }
            BuiltinObject::Cone => {
                let mut m = MeshBuilder::default();
                m.lathe(&[(0.0, -0.03), (0.04, -0.03), (0.0, 0.06)], n, n / 2);
                (
                    m.finish(),
                    Texture::Solid([0.2, 0.75, 0.3]),
                    z_axis_symmetry(),
                )
            }
            BuiltinObject::Torus => {
                let mut m = MeshBuilder::default();
                m.torus(0.04, 0.012, n, n / 2, TAU);
                (
                    m.finish(),
                    Texture::Checker {
                        cell_m: 0.012,
                        colors: [[0.6, 0.2, 0.7], [0.9, 0.9, 0.9]],
                    },
                    half_turns(&[Vector3::x_axis(), Vector3::y_axis(), Vector3::z_axis()]),
                )
            }
            BuiltinObject::LBracket => {
                let mut m = MeshBuilder::default();
                let s = n / 4;
                m.cuboid(
                    Point3::new(-0.04, -0.03, -0.01),
                    Vector3::new(0.08, 0.06, 0.02),
                    s,
                    false,
                );
                m.cuboid(
                    Point3::new(-0.04, -0.03, 0.01),
                    Vector3::new(0.02, 0.06, 0.06),
                    s,
                    false,
                );
                (
                    m.finish(),
                    Texture::Marble {
                        scale_m: 0.01,
                        colors: [[0.55, 0.55, 0.6], [0.3, 0.25, 0.2]],
                    },
                    Symmetry::None,
                )
            }
            BuiltinObject::Mug | BuiltinObject::Cup => {
                let mut m = MeshBuilder::default();
                // Closed shell: outer wall, rim, inner wall, inner bottom.
                m.lathe(
                    &[
                        (0.0, -0.045),
                        (0.04, -0.045),
                        (0.04, 0.045),
                        (0.034, 0.045),
                        (0.034, -0.037),
                        (0.0, -0.037),
                    ],
                    n,
                    n / 2,
                );
                if self == BuiltinObject::Mug {
                    // Handle: 3/4 of a torus in the xz plane at +x.
                    let start = m.positions.len();
                    m.torus(0.02, 0.006, n, n / 3, 1.5 * PI);
                    let place = Rotation3::from_axis_angle(&Vector3::x_axis(), PI / 2.0)
                        * Rotation3::from_axis_angle(&Vector3::z_axis(), -0.75 * PI);
                    for p in &mut m.positions[start..] {
                        *p = place * *p + Vector3::new(0.05, 0.0, 0.0);
                    }
                }
                let symmetry = match self {
                    BuiltinObject::Cup => half_turns(&[Vector3::z_axis()]),
                    _ => Symmetry::None,
                };
                (m.finish(), mug_texture, symmetry)
            }
            BuiltinObject::Drill => {
                let mut m = MeshBuilder::default();
                let s = n / 4;
                m.cuboid(
                    Point3::new(-0.06, -0.025, 0.0),
                    Vector3::new(0.14, 0.05, 0.05),
                    s,
                    false,
                );
                m.cuboid(
                    Point3::new(-0.045, -0.02, -0.09),
                    Vector3::new(0.035, 0.04, 0.09),
                    s,
                    false,
                );
                m.part(along_x(), Vector3::new(0.08, 0.0, 0.025), |m| {
                    m.lathe(&[(0.0, 0.0), (0.012, 0.0), (0.01, 0.04), (0.0, 0.04)], n, 2);
                });
                (m.finish(), axes_texture(0.05, [0, 1, 2]), Symmetry::None)
            }
            BuiltinObject::Camera => {
                let mut m = MeshBuilder::default();
                m.cuboid(
                    Point3::new(-0.055, -0.02, -0.035),
                    Vector3::new(0.11, 0.04, 0.07),
                    n / 4,
                    false,
                );
                m.cuboid(
                    Point3::new(-0.045, -0.015, 0.035),
                    Vector3::new(0.03, 0.03, 0.015),
                    n / 8,
                    false,
                );
                m.part(along_y(), Vector3::new(0.02, 0.02, -0.005), |m| {
                    m.lathe(&[(0.0, 0.0), (0.022, 0.0), (0.02, 0.03), (0.0, 0.03)], n, 2);
                });
                (m.finish(), axes_texture(0.04, [2, 0, 1]), Symmetry::None)
            }
            BuiltinObject::Duck => {
                let mut m = MeshBuilder::default();
                let ellipse = |rx: f64, rz: f64, rings: usize| -> Vec<(f64, f64)> {
                    (0..=rings)
                        .map(|i| {
                            let a = -PI / 2.0 + PI * i as f64 / rings as f64;
                            (rx * a.cos(), rz * a.sin())
                        })
                        .collect()
                };
                m.lathe(&ellipse(0.045, 0.03, n / 2), n, 1);
                m.part(Rotation3::identity(), Vector3::new(0.03, 0.0, 0.04), |m| {
                    m.lathe(&ellipse(0.02, 0.02, n / 2), n, 1);
                });
                m.part(along_x(), Vector3::new(0.045, 0.0, 0.04), |m| {
                    m.lathe(&[(0.0, 0.0), (0.009, 0.0), (0.0, 0.025)], n / 2, 2);
                });
                (m.finish(), axes_texture(0.04, [1, 2, 0]), Symmetry::None)
            }
            BuiltinObject::Kettle => {
                let mut m = MeshBuilder::default();
                m.lathe(
                    &[(0.0, -0.04), (0.045, -0.04), (0.04, 0.04), (0.0, 0.04)],
                    n,
                    n / 4,
                );
                let spout = Rotation3::from_axis_angle(&Vector3::y_axis(), PI / 4.0);
                m.part(spout, Vector3::new(0.035, 0.0, 0.0), |m| {
                    m.lathe(
                        &[(0.0, 0.0), (0.011, 0.0), (0.005, 0.06), (0.0, 0.06)],
                        n / 2,
                        2,
                    );
                });
                let handle = Rotation3::from_axis_angle(&Vector3::x_axis(), PI / 2.0)
                    * Rotation3::from_axis_angle(&Vector3::z_axis(), 0.25 * PI);
                m.part(handle, Vector3::new(-0.055, 0.0, 0.0), |m| {
                    m.torus(0.025, 0.006, n, n / 3, 1.5 * PI);
                });
                (m.finish(), axes_texture(0.05, [0, 2, 1]), Symmetry::None)
            }
        };
        ProceduralObject {
            name: self.name().to_string(),
            mesh,
            texture,
            image: None,
            symmetry,
        }
    }
}

/// Turns a part built along z to point along +x.
fn along_x() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::y_axis(), PI / 2.0)
}

/// Turns a part built along z to point along +y.
fn along_y() -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Vector3::x_axis(), -PI / 2.0)
}

fn axes_texture(scale_m: f64, channels: [usize; 3]) -> Texture {
    Texture::Axes { scale_m, channels }
}

/// The half turns about `axes` through the origin.
fn half_turns(axes: &[nalgebra::Unit<Vector3<f64>>]) -> Symmetry {
    Symmetry::Discrete(
        axes.iter()
            .map(|a| Pose::new(Rotation3::from_axis_angle(a, PI), Vector3::zeros()))
            .collect(),
    )
}

fn z_axis_symmetry() -> Symmetry {
    Symmetry::Continuous {
        axis: Vector3::z(),
        offset_m: Point3::origin(),
    }
}

/// A renderable object: mesh (metres, per-vertex colours), texture and
/// declared symmetry.
#[derive(Debug, Clone)]
pub struct ProceduralObject {
    /// Name.
    pub name: String,
    /// The mesh in metres.
    pub mesh: Mesh,
    /// Procedural texture, multiplied with the vertex colours.
    pub texture: Texture,
    /// A texture image sampled at the mesh's per-vertex texture
    /// coordinates (`mesh.uvs`), used instead of `texture` (a user mesh
    /// as BOP ships it with a texture).
    pub image: Option<std::sync::Arc<crate::image_io::RgbImage>>,
    /// Declared symmetry.
    pub symmetry: Symmetry,
}

/// The colour of `image` at texture coordinates `[u, v]` (`v` upwards,
/// wrapping outside `[0, 1]`), bilinear, RGB in `[0, 1]`.
pub fn sample_texture(image: &crate::image_io::RgbImage, [u, v]: [f64; 2]) -> [f32; 3] {
    let (w, h) = (image.width() as f64, image.height() as f64);
    let x = u.rem_euclid(1.0) * w - 0.5;
    let y = (1.0 - v.rem_euclid(1.0)) * h - 0.5;
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let at = |xi: f64, yi: f64| {
        let xi = (xi.max(0.0) as u32).min(image.width() - 1);
        let yi = (yi.max(0.0) as u32).min(image.height() - 1);
        image.get_pixel(xi, yi).0.map(|c| f32::from(c) / 255.0)
    };
    let (a, b, c, d) = (
        at(x0, y0),
        at(x0 + 1.0, y0),
        at(x0, y0 + 1.0),
        at(x0 + 1.0, y0 + 1.0),
    );
    [0, 1, 2].map(|i| {
        (a[i] * (1.0 - fx) + b[i] * fx) * (1.0 - fy) + (c[i] * (1.0 - fx) + d[i] * fx) * fy
    })
}

impl ProceduralObject {
    /// An object from a user mesh (positions converted from `unit`), with
    /// vertex colours (grey if absent) and no declared symmetry.
    pub fn from_mesh(name: &str, mesh: &Mesh, unit: posekit_geometry::LengthUnit) -> Self {
        let s = unit.metres_per_unit();
        let mut m = mesh.clone();
        for p in &mut m.positions {
            *p *= s;
        }
        if m.colors.is_none() {
            m.colors = Some(vec![[180, 180, 180]; m.positions.len()]);
        }
        Self {
            name: name.to_string(),
            mesh: m,
            texture: Texture::Solid([1.0, 1.0, 1.0]),
            image: None,
            symmetry: Symmetry::None,
        }
    }
}

#[derive(Default)]
struct MeshBuilder {
    positions: Vec<Point3<f64>>,
    colors: Vec<[u8; 3]>,
    faces: Vec<[u32; 3]>,
}

impl MeshBuilder {
    fn finish(self) -> Mesh {
        Mesh {
            positions: self.positions,
            normals: None,
            colors: Some(self.colors),
            faces: self.faces,
            uvs: None,
            texture_file: None,
        }
    }

    /// A `(nu + 1) × (nv + 1)` vertex grid over `f(u, v)`, `u, v ∈ [0, 1]`,
    /// with faces wound so that `∂f/∂u × ∂f/∂v` is the outward normal.
    fn grid(&mut self, nu: usize, nv: usize, color: [u8; 3], f: impl Fn(f64, f64) -> Point3<f64>) {
        let base = self.positions.len() as u32;
        for j in 0..=nv {
            for i in 0..=nu {
                self.positions
                    .push(f(i as f64 / nu as f64, j as f64 / nv as f64));
                self.colors.push(color);
            }
        }
        let w = (nu + 1) as u32;
        for j in 0..nv as u32 {
            for i in 0..nu as u32 {
                let a = base + j * w + i;
                self.faces.push([a, a + 1, a + w + 1]);
                self.faces.push([a, a + w + 1, a + w]);
            }
        }
    }

    /// An axis-aligned box from `min` with `size`, each face an `s × s`
    /// grid; `axis_colors` paints x faces red, y faces green, z faces blue
    /// (otherwise white).
    /// Builds a part with `build` at the origin, then turns it by
    /// `rotation` and moves it by `offset`.
    fn part(
        &mut self,
        rotation: Rotation3<f64>,
        offset: Vector3<f64>,
        build: impl FnOnce(&mut Self),
    ) {
        let start = self.positions.len();
        build(self);
        for p in &mut self.positions[start..] {
            *p = rotation * *p + offset;
        }
    }

    fn cuboid(&mut self, min: Point3<f64>, size: Vector3<f64>, s: usize, axis_colors: bool) {
        let s = s.max(1);
        let color = |axis: usize| {
            if axis_colors {
                [[220, 60, 50], [60, 190, 80], [60, 90, 220]][axis]
            } else {
                [255, 255, 255]
            }
        };
        for axis in 0..3 {
            let (a, b) = ((axis + 1) % 3, (axis + 2) % 3);
            for side in [0.0, 1.0] {
                self.grid(s, s, color(axis), |u, v| {
                    // Swap u and v on the low side so both faces point outwards.
                    let (u, v) = if side == 1.0 { (u, v) } else { (v, u) };
                    let mut p = min;
                    p[axis] += side * size[axis];
                    p[a] += u * size[a];
                    p[b] += v * size[b];
                    p
                });
            }
        }
    }

    /// A surface of revolution about z of the polyline `profile` of
    /// `(radius, z)` points, `n` segments around and `rings` per profile segment.
    fn lathe(&mut self, profile: &[(f64, f64)], n: usize, rings: usize) {
        for w in profile.windows(2) {
            let ((r0, z0), (r1, z1)) = (w[0], w[1]);
            self.grid(rings.max(1), n, [255, 255, 255], |u, v| {
                let (r, z) = (r0 + (r1 - r0) * u, z0 + (z1 - z0) * u);
                let a = -v * TAU;
                Point3::new(r * a.cos(), r * a.sin(), z)
            });
        }
    }

    /// A torus about z (major radius `big`, tube radius `small`) swept over
    /// `sweep` radians; a partial sweep is closed with flat caps.
    fn torus(&mut self, big: f64, small: f64, n: usize, m: usize, sweep: f64) {
        let point = |u: f64, v: f64| {
            let (a, b) = (u * sweep, v * TAU);
            let r = big + small * b.cos();
            Point3::new(r * a.cos(), r * a.sin(), small * b.sin())
        };
        self.grid(n, m, [255, 255, 255], point);
        if sweep < TAU {
            for (u, flip) in [(0.0, false), (1.0, true)] {
                self.grid(1, m, [255, 255, 255], |t, v| {
                    let v = if flip { 1.0 - v } else { v };
                    let rim = point(u, v);
                    let centre = point(u, 0.0) - (point(u, 0.0) - point(u, 0.5)) * 0.5;
                    centre + (rim - centre) * t
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Signed volume by the divergence theorem: positive iff the faces wind
    /// outwards.
    fn signed_volume(m: &Mesh) -> f64 {
        m.faces
            .iter()
            .map(|f| {
                let [a, b, c] = f.map(|i| m.positions[i as usize].coords);
                a.dot(&b.cross(&c)) / 6.0
            })
            .sum()
    }

    #[test]
    fn meshes_are_outward_and_have_the_stated_volume() {
        // Box 10 × 7 × 5 cm = 350 cm³ = 3.5e-4 m³.
        let b = BuiltinObject::Box.build(24);
        assert!(
            (signed_volume(&b.mesh) - 3.5e-4).abs() < 1e-9,
            "{}",
            signed_volume(&b.mesh)
        );
        // Cylinder π r² h with a 64-gon: (n/2)·r²·sin(2π/n)·h.
        let n = 64.0;
        let c = BuiltinObject::Cylinder.build(64);
        let expected = n / 2.0 * 0.035f64.powi(2) * (TAU / n).sin() * 0.11;
        assert!((signed_volume(&c.mesh) - expected).abs() < 1e-9);
        for obj in BuiltinObject::ALL {
            let o = obj.build(24);
            assert!(signed_volume(&o.mesh) > 0.0, "{} winds inwards", o.name);
            assert!(
                o.mesh
                    .faces
                    .iter()
                    .all(|f| f.iter().all(|&i| (i as usize) < o.mesh.positions.len()))
            );
        }
    }

    #[test]
    fn detail_40_gives_about_ten_thousand_triangles() {
        // Mug: 5 profile segments × 20 rings × 40 segments × 2 = 8000, plus
        // the handle (40 × 13 × 2 = 1040) and its caps (2 × 13 × 2 = 52).
        let t = BuiltinObject::Mug.build(40).mesh.faces.len();
        assert_eq!(t, 9092);
    }

    #[test]
    fn textures_respect_the_declared_symmetries() {
        // Stripes along z are invariant under rotation about z.
        let t = BuiltinObject::Cylinder.build(16).texture;
        let p = Point3::new(0.03, 0.01, 0.017);
        let q = Rotation3::from_axis_angle(&Vector3::z_axis(), 1.234) * p;
        assert_eq!(t.color_at(&p), t.color_at(&q));
    }
}
