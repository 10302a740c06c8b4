//! PLY meshes (Turk 1994; <http://paulbourke.net/dataformats/ply/>): ASCII,
//! binary little-endian and binary big-endian, with vertex positions,
//! normals and colours and polygon faces (triangulated as fans). Other
//! elements and properties are parsed and skipped. The writer emits ASCII or
//! binary little-endian with `float` positions and normals, `uchar` colours
//! and `uchar`/`int` face lists, the layout of BOP's `models/obj_*.ply`.
//!
//! Coordinates are returned as stored: BOP and LINEMOD meshes are in
//! millimetres, and the caller states the unit when building a model.

use std::path::Path;

use nalgebra::{Point3, Vector3};

use crate::error::{DatasetError, Result, read_bytes, write_atomic};

/// A triangle mesh (or a point cloud when `faces` is empty).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Mesh {
    /// Vertex positions, in the file's unit.
    pub positions: Vec<Point3<f64>>,
    /// Per-vertex normals, if the file has `nx, ny, nz`.
    pub normals: Option<Vec<Vector3<f64>>>,
    /// Per-vertex colours `[r, g, b]`, if the file has them (float colours in
    /// `[0, 1]` are scaled to `0..=255`).
    pub colors: Option<Vec<[u8; 3]>>,
    /// Triangles as vertex indices; polygons are split into fans.
    pub faces: Vec<[u32; 3]>,
    /// Per-vertex texture coordinates `[u, v]` (`texture_u`/`texture_v`,
    /// `s`/`t` or `u`/`v`), if the file has them; `v` grows upwards in the
    /// image, as OpenGL's and BOP's.
    pub uvs: Option<Vec<[f64; 2]>>,
    /// The texture image the header names (`comment TextureFile NAME`),
    /// relative to the file's folder.
    pub texture_file: Option<String>,
}

impl Mesh {
    /// Total triangle area, in squared file units.
    pub fn surface_area(&self) -> f64 {
        self.faces.iter().map(|f| self.triangle_area(f)).sum()
    }

    fn triangle_area(&self, f: &[u32; 3]) -> f64 {
        let [a, b, c] = f.map(|i| self.positions[i as usize]);
        (b - a).cross(&(c - a)).norm() / 2.0
    }

    /// The vertices plus points sampled uniformly over the surface, about
    /// one per `spacing²` of area (at most `max_samples`), reproducible from
    /// `rng`. A point cloud (no faces) returns its vertices.
    pub fn surface_points<R: rand::Rng + ?Sized>(
        &self,
        spacing: f64,
        max_samples: usize,
        rng: &mut R,
    ) -> Vec<Point3<f64>> {
        use rand::RngExt;
        let mut out = self.positions.clone();
        let total = self.surface_area();
        if self.faces.is_empty()
            || spacing.is_nan()
            || spacing <= 0.0
            || total.is_nan()
            || total <= 0.0
        {
            return out;
        }
        let count = ((total / (spacing * spacing)).ceil() as usize).min(max_samples);
        let cumulative: Vec<f64> = self
            .faces
            .iter()
            .scan(0.0, |acc, f| {
                *acc += self.triangle_area(f);
                Some(*acc)
            })
            .collect();
        out.reserve(count);
        for _ in 0..count {
            let t = rng.random::<f64>() * total;
            let fi = cumulative
                .partition_point(|c| *c <= t)
                .min(self.faces.len() - 1);
            let [a, b, c] = self.faces[fi].map(|i| self.positions[i as usize]);
            let (mut u, mut v): (f64, f64) = (rng.random(), rng.random());
            if u + v > 1.0 {
                u = 1.0 - u;
                v = 1.0 - v;
            }
            out.push(a + (b - a) * u + (c - a) * v);
        }
        out
    }
}

/// Encoding of a written PLY file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PlyEncoding {
    /// Human-readable.
    Ascii,
    /// `binary_little_endian 1.0`.
    BinaryLittleEndian,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(name: &str) -> Option<Self> {
        Some(match name {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Scalar::F32 | Scalar::F64)
    }
}

#[derive(Debug, Clone)]
enum PropertyKind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug, Clone)]
struct Property {
    name: String,
    kind: PropertyKind,
}

#[derive(Debug, Clone)]
struct Element {
    name: String,
    count: usize,
    properties: Vec<Property>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Format {
    Ascii,
    Binary { little_endian: bool },
}

/// Reads a PLY file.
pub fn read_ply(path: &Path) -> Result<Mesh> {
    parse_ply(&read_bytes(path)?, path)
}

/// Parses PLY bytes; `path` only names the source in errors.
pub fn parse_ply(bytes: &[u8], path: &Path) -> Result<Mesh> {
    let err = |reason: String| DatasetError::format(path, reason);
    let (format, elements, body, texture_file) = parse_header(bytes).map_err(err)?;
    let mut reader = match format {
        Format::Ascii => Body::Ascii(
            std::str::from_utf8(body)
                .map_err(|e| err(format!("ASCII body is not text: {e}")))?
                .split_ascii_whitespace(),
        ),
        Format::Binary { little_endian } => Body::Binary {
            bytes: body,
            pos: 0,
            little_endian,
        },
    };
    let mut mesh = Mesh {
        texture_file,
        ..Mesh::default()
    };
    let mut vertex_count = None;
    for element in &elements {
        match element.name.as_str() {
            "vertex" => {
                read_vertices(element, &mut reader, &mut mesh).map_err(err)?;
                vertex_count = Some(element.count);
            }
            "face" => read_faces(element, &mut reader, &mut mesh).map_err(err)?,
            _ => skip_element(element, &mut reader).map_err(err)?,
        }
    }
    let n = vertex_count.ok_or_else(|| err("no vertex element".into()))?;
    if let Some((i, f)) = mesh
        .faces
        .iter()
        .enumerate()
        .find(|(_, f)| f.iter().any(|&v| v as usize >= n))
    {
        return Err(err(format!(
            "face {i} refers to vertex {:?}, but there are {n} vertices",
            f
        )));
    }
    if let Some(i) = mesh
        .positions
        .iter()
        .position(|p| !p.coords.iter().all(|c| c.is_finite()))
    {
        return Err(err(format!("vertex {i} has a non-finite position")));
    }
    Ok(mesh)
}

/// What a PLY header says: the body's format, its elements, the body and
/// the texture image it names.
type Header<'a> = (Format, Vec<Element>, &'a [u8], Option<String>);

fn parse_header(bytes: &[u8]) -> std::result::Result<Header<'_>, String> {
    const END: &[u8] = b"end_header";
    let end = bytes
        .windows(END.len())
        .position(|w| w == END)
        .ok_or("no end_header: not a PLY file or truncated header")?;
    // The body starts after the newline that ends the end_header line.
    let mut body_start = end + END.len();
    while body_start < bytes.len() && bytes[body_start] != b'\n' {
        body_start += 1;
    }
    body_start = (body_start + 1).min(bytes.len());
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "header is not text")?;
    let mut lines = header.lines().map(str::trim).filter(|l| !l.is_empty());
    if lines.next() != Some("ply") {
        return Err("missing the 'ply' magic line".into());
    }
    let mut format = None;
    let mut elements: Vec<Element> = Vec::new();
    let mut texture_file = None;
    for (lineno, line) in lines.enumerate() {
        let mut words = line.split_whitespace();
        match words.next() {
            Some("format") => {
                format = Some(match (words.next(), words.next()) {
                    (Some("ascii"), _) => Format::Ascii,
                    (Some("binary_little_endian"), _) => Format::Binary {
                        little_endian: true,
                    },
                    (Some("binary_big_endian"), _) => Format::Binary {
                        little_endian: false,
                    },
                    (other, _) => return Err(format!("unknown format {other:?}")),
                })
            }
            Some("comment") if line.split_whitespace().nth(1) == Some("TextureFile") => {
                texture_file = Some(words.skip(1).collect::<Vec<_>>().join(" "));
            }
            Some("comment") | Some("obj_info") => {}
            Some("element") => {
                let name = words.next().ok_or("element without a name")?.to_string();
                let count = words
                    .next()
                    .and_then(|c| c.parse::<usize>().ok())
                    .ok_or_else(|| format!("element {name} has no valid count"))?;
                elements.push(Element {
                    name,
                    count,
                    properties: Vec::new(),
                });
            }
            Some("property") => {
                let element = elements.last_mut().ok_or("property before any element")?;
                let first = words.next().ok_or("empty property line")?;
                let kind = if first == "list" {
                    let count = words
                        .next()
                        .and_then(Scalar::parse)
                        .ok_or("bad list count type")?;
                    let item = words
                        .next()
                        .and_then(Scalar::parse)
                        .ok_or("bad list item type")?;
                    if count.is_float() {
                        return Err("list count type must be an integer".into());
                    }
                    PropertyKind::List { count, item }
                } else {
                    PropertyKind::Scalar(
                        Scalar::parse(first).ok_or_else(|| format!("unknown type {first}"))?,
                    )
                };
                let name = words.next().ok_or("property without a name")?.to_string();
                element.properties.push(Property { name, kind });
            }
            Some(other) => {
                return Err(format!(
                    "header line {}: unknown keyword {other}",
                    lineno + 2
                ));
            }
            None => {}
        }
    }
    let format = format.ok_or("no format line")?;
    Ok((format, elements, &bytes[body_start..], texture_file))
}

enum Body<'a> {
    Ascii(std::str::SplitAsciiWhitespace<'a>),
    Binary {
        bytes: &'a [u8],
        pos: usize,
        little_endian: bool,
    },
}

impl Body<'_> {
    fn read(&mut self, ty: Scalar) -> std::result::Result<f64, String> {
        match self {
            Body::Ascii(words) => {
                let w = words
                    .next()
                    .ok_or("unexpected end of data (truncated file?)")?;
                w.parse::<f64>()
                    .map_err(|_| format!("'{w}' is not a number"))
            }
            Body::Binary {
                bytes,
                pos,
                little_endian,
            } => {
                let n = ty.size();
                let end = pos
                    .checked_add(n)
                    .filter(|e| *e <= bytes.len())
                    .ok_or("unexpected end of data (truncated file?)")?;
                let mut buf = [0u8; 8];
                buf[..n].copy_from_slice(&bytes[*pos..end]);
                if !*little_endian {
                    buf[..n].reverse();
                }
                *pos = end;
                Ok(match ty {
                    Scalar::I8 => buf[0] as i8 as f64,
                    Scalar::U8 => buf[0] as f64,
                    Scalar::I16 => i16::from_le_bytes([buf[0], buf[1]]) as f64,
                    Scalar::U16 => u16::from_le_bytes([buf[0], buf[1]]) as f64,
                    Scalar::I32 => i32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
                    Scalar::U32 => u32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
                    Scalar::F32 => f32::from_le_bytes([buf[0], buf[1], buf[2], buf[3]]) as f64,
                    Scalar::F64 => f64::from_le_bytes(buf),
                })
            }
        }
    }

    /// Bytes left (binary) — bounds allocations by what the file can hold.
    fn remaining_hint(&self) -> usize {
        match self {
            Body::Ascii(_) => usize::MAX,
            Body::Binary { bytes, pos, .. } => bytes.len().saturating_sub(*pos),
        }
    }

    fn read_list_len(&mut self, ty: Scalar) -> std::result::Result<usize, String> {
        let v = self.read(ty)?;
        if v < 0.0 || v.fract() != 0.0 || v > 1e6 {
            return Err(format!("invalid list length {v}"));
        }
        Ok(v as usize)
    }
}

fn min_record_size(element: &Element) -> usize {
    element
        .properties
        .iter()
        .map(|p| match p.kind {
            PropertyKind::Scalar(s) => s.size(),
            PropertyKind::List { count, .. } => count.size(),
        })
        .sum::<usize>()
        .max(1)
}

fn check_count(element: &Element, body: &Body) -> std::result::Result<(), String> {
    if element.count.saturating_mul(min_record_size(element)) > body.remaining_hint() {
        return Err(format!(
            "element {} declares {} records, more than the file holds (truncated file?)",
            element.name, element.count
        ));
    }
    Ok(())
}

fn read_vertices(
    element: &Element,
    body: &mut Body,
    mesh: &mut Mesh,
) -> std::result::Result<(), String> {
    check_count(element, body)?;
    let find = |name: &str| element.properties.iter().position(|p| p.name == name);
    let (Some(ix), Some(iy), Some(iz)) = (find("x"), find("y"), find("z")) else {
        return Err("vertex element lacks x, y or z".into());
    };
    let normal_idx = match (find("nx"), find("ny"), find("nz")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let color_idx = match (
        find("red").or(find("r")).or(find("diffuse_red")),
        find("green").or(find("g")).or(find("diffuse_green")),
        find("blue").or(find("b")).or(find("diffuse_blue")),
    ) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    let uv_idx = match (
        find("texture_u").or(find("s")).or(find("u")),
        find("texture_v").or(find("t")).or(find("v")),
    ) {
        (Some(a), Some(b)) => Some([a, b]),
        _ => None,
    };
    let color_is_float = color_idx
        .map(|idx| {
            idx.iter().any(
                |&i| matches!(element.properties[i].kind, PropertyKind::Scalar(s) if s.is_float()),
            )
        })
        .unwrap_or(false);
    mesh.positions.reserve(element.count);
    let mut normals = normal_idx.map(|_| Vec::with_capacity(element.count));
    let mut colors = color_idx.map(|_| Vec::with_capacity(element.count));
    let mut uvs = uv_idx.map(|_| Vec::with_capacity(element.count));
    let mut values = vec![0.0; element.properties.len()];
    for _ in 0..element.count {
        for (slot, p) in values.iter_mut().zip(&element.properties) {
            *slot = match p.kind {
                PropertyKind::Scalar(s) => body.read(s)?,
                PropertyKind::List { count, item } => {
                    let n = body.read_list_len(count)?;
                    for _ in 0..n {
                        body.read(item)?;
                    }
                    0.0
                }
            };
        }
        mesh.positions
            .push(Point3::new(values[ix], values[iy], values[iz]));
        if let (Some(idx), Some(ns)) = (normal_idx, normals.as_mut()) {
            ns.push(Vector3::new(values[idx[0]], values[idx[1]], values[idx[2]]));
        }
        if let (Some(idx), Some(us)) = (uv_idx, uvs.as_mut()) {
            us.push([values[idx[0]], values[idx[1]]]);
        }
        if let (Some(idx), Some(cs)) = (color_idx, colors.as_mut()) {
            let to_u8 = |v: f64| {
                let v = if color_is_float { v * 255.0 } else { v };
                v.round().clamp(0.0, 255.0) as u8
            };
            cs.push([
                to_u8(values[idx[0]]),
                to_u8(values[idx[1]]),
                to_u8(values[idx[2]]),
            ]);
        }
    }
    mesh.normals = normals;
    mesh.colors = colors;
    mesh.uvs = uvs;
    Ok(())
}

fn read_faces(
    element: &Element,
    body: &mut Body,
    mesh: &mut Mesh,
) -> std::result::Result<(), String> {
    check_count(element, body)?;
    let index_prop = element
        .properties
        .iter()
        .position(|p| {
            (p.name == "vertex_indices" || p.name == "vertex_index")
                && matches!(p.kind, PropertyKind::List { .. })
        })
        .ok_or("face element lacks a vertex_indices list")?;
    mesh.faces.reserve(element.count);
    let mut polygon = Vec::new();
    for face in 0..element.count {
        for (k, p) in element.properties.iter().enumerate() {
            match p.kind {
                PropertyKind::Scalar(s) => {
                    body.read(s)?;
                }
                PropertyKind::List { count, item } => {
                    let n = body.read_list_len(count)?;
                    polygon.clear();
                    for _ in 0..n {
                        let v = body.read(item)?;
                        if k == index_prop {
                            if v < 0.0 || v.fract() != 0.0 || v > u32::MAX as f64 {
                                return Err(format!("face {face} has invalid vertex index {v}"));
                            }
                            polygon.push(v as u32);
                        }
                    }
                    if k == index_prop {
                        if polygon.len() < 3 {
                            return Err(format!(
                                "face {face} has {} vertices (need ≥ 3)",
                                polygon.len()
                            ));
                        }
                        for i in 1..polygon.len() - 1 {
                            mesh.faces.push([polygon[0], polygon[i], polygon[i + 1]]);
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

fn skip_element(element: &Element, body: &mut Body) -> std::result::Result<(), String> {
    check_count(element, body)?;
    for _ in 0..element.count {
        for p in &element.properties {
            match p.kind {
                PropertyKind::Scalar(s) => {
                    body.read(s)?;
                }
                PropertyKind::List { count, item } => {
                    let n = body.read_list_len(count)?;
                    for _ in 0..n {
                        body.read(item)?;
                    }
                }
            }
        }
    }
    Ok(())
}

/// Serialises a mesh as PLY bytes. Normals and colours are written when
/// present (and must then have one entry per vertex).
pub fn encode_ply(mesh: &Mesh, encoding: PlyEncoding) -> std::result::Result<Vec<u8>, String> {
    let n = mesh.positions.len();
    if mesh.normals.as_ref().is_some_and(|v| v.len() != n)
        || mesh.colors.as_ref().is_some_and(|v| v.len() != n)
    {
        return Err("normals/colours must have one entry per vertex".into());
    }
    let mut out = Vec::new();
    let fmt = match encoding {
        PlyEncoding::Ascii => "ascii",
        PlyEncoding::BinaryLittleEndian => "binary_little_endian",
    };
    let mut header = format!(
        "ply\nformat {fmt} 1.0\ncomment written by posekit\nelement vertex {n}\nproperty float x\nproperty float y\nproperty float z\n"
    );
    if mesh.normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if mesh.colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str(&format!(
        "element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.faces.len()
    ));
    out.extend_from_slice(header.as_bytes());
    for i in 0..n {
        let p = mesh.positions[i];
        let mut floats = vec![p.x as f32, p.y as f32, p.z as f32];
        if let Some(ns) = &mesh.normals {
            floats.extend([ns[i].x as f32, ns[i].y as f32, ns[i].z as f32]);
        }
        match encoding {
            PlyEncoding::Ascii => {
                let mut line: Vec<String> = floats.iter().map(|v| format!("{v}")).collect();
                if let Some(cs) = &mesh.colors {
                    line.extend(cs[i].iter().map(|c| c.to_string()));
                }
                out.extend_from_slice(line.join(" ").as_bytes());
                out.push(b'\n');
            }
            PlyEncoding::BinaryLittleEndian => {
                for v in floats {
                    out.extend_from_slice(&v.to_le_bytes());
                }
                if let Some(cs) = &mesh.colors {
                    out.extend_from_slice(&cs[i]);
                }
            }
        }
    }
    for f in &mesh.faces {
        if f.iter().any(|&v| v as usize >= n) {
            return Err(format!("face {f:?} refers to a vertex ≥ {n}"));
        }
        if f.iter().any(|&v| v > i32::MAX as u32) {
            return Err("vertex index exceeds the int range".into());
        }
        match encoding {
            PlyEncoding::Ascii => {
                out.extend_from_slice(format!("3 {} {} {}\n", f[0], f[1], f[2]).as_bytes())
            }
            PlyEncoding::BinaryLittleEndian => {
                out.push(3);
                for v in f {
                    out.extend_from_slice(&(*v as i32).to_le_bytes());
                }
            }
        }
    }
    Ok(out)
}

/// Writes a mesh as a PLY file (atomically).
pub fn write_ply(mesh: &Mesh, path: &Path, encoding: PlyEncoding) -> Result<()> {
    let bytes = encode_ply(mesh, encoding).map_err(|r| DatasetError::format(path, r))?;
    write_atomic(path, &bytes)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tetrahedron() -> Mesh {
        Mesh {
            positions: vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(10.5, 0.0, 0.0),
                Point3::new(0.0, 20.25, 0.0),
                Point3::new(0.0, 0.0, -30.125),
            ],
            normals: Some(vec![Vector3::new(0.0, 0.0, 1.0); 4]),
            colors: Some(vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [10, 20, 30]]),
            faces: vec![[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]],
            uvs: None,
            texture_file: None,
        }
    }

    #[test]
    fn ascii_and_binary_round_trips_are_exact_for_float_values() {
        // The test values are exact in f32, so both encodings round-trip exactly.
        for enc in [PlyEncoding::Ascii, PlyEncoding::BinaryLittleEndian] {
            let bytes = encode_ply(&tetrahedron(), enc).unwrap();
            let back = parse_ply(&bytes, Path::new("t.ply")).unwrap();
            assert_eq!(back, tetrahedron(), "{enc:?}");
        }
    }

    #[test]
    fn polygons_are_triangulated_and_extra_elements_skipped() {
        let text = "ply\nformat ascii 1.0\nelement vertex 4\nproperty double x\nproperty double y\nproperty double z\nproperty float confidence\n\
element face 1\nproperty uchar intensity\nproperty list uchar uint vertex_index\nelement edge 1\nproperty int a\nproperty int b\nend_header\n\
0 0 0 1\n1 0 0 1\n1 1 0 1\n0 1 0 1\n7 4 0 1 2 3\n0 1\n";
        let m = parse_ply(text.as_bytes(), Path::new("quad.ply")).unwrap();
        assert_eq!(m.faces, vec![[0, 1, 2], [0, 2, 3]]);
        assert_eq!(m.normals, None);
        assert_eq!(m.positions[2], Point3::new(1.0, 1.0, 0.0));
    }

    #[test]
    fn big_endian_and_float_colours() {
        let mut bytes = b"ply\nformat binary_big_endian 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nproperty float red\nproperty float green\nproperty float blue\nend_header\n".to_vec();
        for v in [1.5f32, -2.0, 3.25, 1.0, 0.5, 0.0] {
            bytes.extend_from_slice(&v.to_be_bytes());
        }
        let m = parse_ply(&bytes, Path::new("be.ply")).unwrap();
        assert_eq!(m.positions, vec![Point3::new(1.5, -2.0, 3.25)]);
        assert_eq!(m.colors, Some(vec![[255, 128, 0]]));
    }

    #[test]
    fn corrupt_files_are_errors_naming_the_file() {
        let good = encode_ply(&tetrahedron(), PlyEncoding::BinaryLittleEndian).unwrap();
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("not ply", b"hello".to_vec()),
            ("truncated body", good[..good.len() - 7].to_vec()),
            ("no vertex", b"ply\nformat ascii 1.0\nend_header\n".to_vec()),
            ("bad index", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n3 0 0 5\n".to_vec()),
            ("nan", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\nnan 0 0\n".to_vec()),
            ("huge count", b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec()),
            ("unknown type", b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quad x\nend_header\n".to_vec()),
        ];
        for (what, bytes) in cases {
            let e = parse_ply(&bytes, Path::new("models/obj_000001.ply")).unwrap_err();
            let msg = e.to_string();
            assert!(msg.starts_with("models/obj_000001.ply: "), "{what}: {msg}");
        }
    }
}
