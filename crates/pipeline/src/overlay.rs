//! Pictures of estimated poses a person can judge at a glance: each
//! object's posed model drawn over the image as its silhouette's outline,
//! its axes (x red, y green, z blue) and its name and score; and a contact
//! sheet of several such pictures.

use std::collections::BTreeMap;
use std::path::Path;

use image::{Rgb, RgbImage};
use nalgebra::{Point2, Point3};
use plotters::prelude::*;
use posekit_data::ply::Mesh;
use posekit_geometry::Intrinsics;
use posekit_models::Estimate;

use crate::error::{PipelineError, Result};

/// An object as the pictures draw it.
#[derive(Debug, Clone)]
pub struct OverlayModel {
    /// Its name.
    pub name: String,
    /// Its mesh, metres, in the object frame.
    pub mesh: Mesh,
    /// Length of the drawn axes, metres (half the model's diameter).
    pub axis_m: f64,
}

impl OverlayModel {
    /// From a mesh in millimetres (BOP's unit).
    pub fn from_mm(name: impl Into<String>, mut mesh: Mesh) -> Self {
        for p in &mut mesh.positions {
            *p = Point3::from(p.coords * 1e-3);
        }
        let (lo, hi) = mesh.positions.iter().fold(
            (Point3::from([f64::MAX; 3]), Point3::from([f64::MIN; 3])),
            |(lo, hi), p| (lo.inf(p), hi.sup(p)),
        );
        let axis_m = if mesh.positions.is_empty() {
            0.05
        } else {
            0.5 * (hi - lo).norm()
        };
        Self {
            name: name.into(),
            mesh,
            axis_m,
        }
    }
}

/// Colour of object `obj_id`.
fn color(obj_id: u32) -> [u8; 3] {
    const COLORS: [[u8; 3]; 8] = [
        [255, 60, 60],
        [60, 220, 90],
        [40, 150, 255],
        [255, 160, 40],
        [200, 80, 255],
        [60, 240, 240],
        [255, 70, 230],
        [220, 250, 70],
    ];
    COLORS[obj_id as usize % COLORS.len()]
}

/// The pixels the posed mesh covers (row-major, `w × h`).
pub fn silhouette(
    model: &OverlayModel,
    pose: &posekit_geometry::Pose,
    intrinsics: &Intrinsics,
    w: usize,
    h: usize,
) -> Vec<bool> {
    let mut mask = vec![false; w * h];
    let projected: Vec<Option<Point2<f64>>> = model
        .mesh
        .positions
        .iter()
        .map(|p| {
            let q = pose.transform_point(p);
            (q.z > 1e-3).then(|| intrinsics.project_unchecked(&q))
        })
        .collect();
    for f in &model.mesh.faces {
        let Some([a, b, c]) = f
            .iter()
            .map(|&i| projected.get(i as usize).copied().flatten())
            .collect::<Option<Vec<_>>>()
            .map(|v| [v[0], v[1], v[2]])
        else {
            continue;
        };
        let area = (b.x - a.x) * (c.y - a.y) - (b.y - a.y) * (c.x - a.x);
        if area.abs() < 1e-12 {
            continue;
        }
        let x0 = a.x.min(b.x).min(c.x).floor().max(0.0) as usize;
        let x1 = (a.x.max(b.x).max(c.x).ceil().max(0.0) as usize).min(w.saturating_sub(1));
        let y0 = a.y.min(b.y).min(c.y).floor().max(0.0) as usize;
        let y1 = (a.y.max(b.y).max(c.y).ceil().max(0.0) as usize).min(h.saturating_sub(1));
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (px, py) = (x as f64, y as f64);
                let e = |p: Point2<f64>, q: Point2<f64>| {
                    ((q.x - p.x) * (py - p.y) - (q.y - p.y) * (px - p.x)) / area
                };
                if e(b, c) >= 0.0 && e(c, a) >= 0.0 && e(a, b) >= 0.0 {
                    mask[y * w + x] = true;
                }
            }
        }
    }
    mask
}

/// `rgb` with every estimate of an object in `models` drawn over it.
///
/// # Errors
/// When the text cannot be drawn.
pub fn draw_overlay(
    rgb: &RgbImage,
    estimates: &[Estimate],
    intrinsics: &Intrinsics,
    models: &BTreeMap<u32, OverlayModel>,
) -> Result<RgbImage> {
    crate::font::register_font();
    let (w, h) = (rgb.width() as usize, rgb.height() as usize);
    let mut img = rgb.clone();
    let mut labels = Vec::new();
    for e in estimates {
        let Some(model) = models.get(&e.obj_id) else {
            continue;
        };
        let mask = silhouette(model, &e.pose, intrinsics, w, h);
        let c = color(e.obj_id);
        let inside = |x: i64, y: i64| {
            x >= 0
                && y >= 0
                && (x as usize) < w
                && (y as usize) < h
                && mask[y as usize * w + x as usize]
        };
        let (mut top, mut left) = (usize::MAX, usize::MAX);
        for y in 0..h {
            for x in 0..w {
                if !mask[y * w + x] {
                    continue;
                }
                top = top.min(y);
                left = left.min(x);
                let (xi, yi) = (x as i64, y as i64);
                let edge = [(1, 0), (-1, 0), (0, 1), (0, -1)]
                    .iter()
                    .any(|(dx, dy)| !inside(xi + dx, yi + dy));
                if edge {
                    // Two pixels wide: the edge and the one inside it.
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (-1, 0), (0, -1)] {
                        let (u, v) = (xi + dx, yi + dy);
                        if inside(u, v) {
                            img.put_pixel(u as u32, v as u32, Rgb(c));
                        }
                    }
                }
            }
        }
        if top != usize::MAX {
            labels.push((e, left, top));
        }
    }
    let mut buf = img.into_raw();
    {
        let err = |e: &dyn std::fmt::Display| PipelineError::Picture {
            path: "overlay".into(),
            reason: e.to_string(),
        };
        let root = BitMapBackend::with_buffer(&mut buf, (w as u32, h as u32)).into_drawing_area();
        let scale = (w.max(h) as f64 / 640.0).max(0.5);
        for e in estimates {
            let Some(model) = models.get(&e.obj_id) else {
                continue;
            };
            let origin = e.pose.transform_point(&Point3::origin());
            if origin.z <= 1e-3 {
                continue;
            }
            let o = intrinsics.project_unchecked(&origin);
            for (axis, rgb) in [(0, RED), (1, GREEN), (2, BLUE)] {
                let mut end = Point3::origin();
                end[axis] = model.axis_m;
                let q = e.pose.transform_point(&end);
                if q.z <= 1e-3 {
                    continue;
                }
                let p = intrinsics.project_unchecked(&q);
                root.draw(&PathElement::new(
                    vec![(o.x as i32, o.y as i32), (p.x as i32, p.y as i32)],
                    rgb.stroke_width((2.0 * scale).round().max(1.0) as u32),
                ))
                .map_err(|e| err(&e))?;
            }
        }
        let size = (14.0 * scale).round().max(9.0);
        for (e, left, top) in labels {
            let [r, g, b] = color(e.obj_id);
            let name = models.get(&e.obj_id).map_or("", |m| m.name.as_str());
            let y = (top as f64 - size * 1.3).max(0.0) as i32;
            let text = format!("{name} {:.2}", e.score);
            let style = ("sans-serif", size).into_font().color(&RGBColor(r, g, b));
            // A dark halo under the text keeps it legible on any image.
            for (dx, dy) in [(-1, 0), (1, 0), (0, -1), (0, 1)] {
                root.draw(&Text::new(
                    text.clone(),
                    (left as i32 + dx, y + dy),
                    ("sans-serif", size).into_font().color(&BLACK),
                ))
                .map_err(|e| err(&e))?;
            }
            root.draw(&Text::new(text, (left as i32, y), style))
                .map_err(|e| err(&e))?;
        }
        root.present().map_err(|e| err(&e))?;
    }
    RgbImage::from_raw(w as u32, h as u32, buf).ok_or_else(|| PipelineError::Picture {
        path: "overlay".into(),
        reason: "the drawing has the wrong size".into(),
    })
}

/// Saves a picture as PNG.
///
/// # Errors
/// When it cannot be written (the error names the file).
pub fn save_png(image: &RgbImage, path: &Path) -> Result<()> {
    image.save(path).map_err(|e| PipelineError::Picture {
        path: path.to_path_buf(),
        reason: match e {
            image::ImageError::IoError(io) => io.to_string(),
            other => other.to_string(),
        },
    })
}

/// The pictures side by side, `columns` a row, each scaled to
/// `cell_width` pixels wide (keeping its aspect), on a dark background.
pub fn contact_sheet(pictures: &[RgbImage], columns: usize, cell_width: u32) -> RgbImage {
    let columns = columns.max(1).min(pictures.len().max(1));
    let cell_h = pictures
        .iter()
        .map(|p| (p.height() as f64 * cell_width as f64 / p.width().max(1) as f64).ceil() as u32)
        .max()
        .unwrap_or(1)
        .max(1);
    let rows = pictures.len().div_ceil(columns).max(1);
    let gap = 4;
    let mut sheet = RgbImage::from_pixel(
        columns as u32 * (cell_width + gap) + gap,
        rows as u32 * (cell_h + gap) + gap,
        Rgb([30, 30, 30]),
    );
    for (i, p) in pictures.iter().enumerate() {
        let h = (p.height() as f64 * cell_width as f64 / p.width().max(1) as f64).round() as u32;
        let small = image::imageops::resize(
            p,
            cell_width,
            h.max(1),
            image::imageops::FilterType::Triangle,
        );
        let (col, row) = ((i % columns) as u32, (i / columns) as u32);
        image::imageops::overlay(
            &mut sheet,
            &small,
            i64::from(gap + col * (cell_width + gap)),
            i64::from(gap + row * (cell_h + gap)),
        );
    }
    sheet
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Vector3};
    use posekit_geometry::Pose;

    fn square_model() -> OverlayModel {
        // A 4 cm square in the object's xy plane (mm), two triangles.
        let mesh = Mesh {
            positions: vec![
                Point3::new(-20.0, -20.0, 0.0),
                Point3::new(20.0, -20.0, 0.0),
                Point3::new(20.0, 20.0, 0.0),
                Point3::new(-20.0, 20.0, 0.0),
            ],
            faces: vec![[0, 1, 2], [0, 2, 3]],
            ..Mesh::default()
        };
        OverlayModel::from_mm("square", mesh)
    }

    #[test]
    fn the_silhouette_covers_the_projected_square() {
        let k = Intrinsics::new(500.0, 500.0, 100.0, 80.0).unwrap();
        let pose = Pose::new(Rotation3::identity(), Vector3::new(0.0, 0.0, 0.5));
        let mask = silhouette(&square_model(), &pose, &k, 200, 160);
        // 4 cm at 0.5 m with f = 500: 40 px across, centred on (100, 80).
        let n = mask.iter().filter(|&&m| m).count();
        assert!((1600..=1700).contains(&n), "{n} pixels");
        assert!(mask[80 * 200 + 100] && !mask[80 * 200 + 125] && !mask[50 * 200 + 100]);
    }

    #[test]
    fn the_overlay_draws_the_outline_in_the_objects_colour_and_leaves_the_rest() {
        let k = Intrinsics::new(500.0, 500.0, 100.0, 80.0).unwrap();
        let pose = Pose::new(Rotation3::identity(), Vector3::new(0.0, 0.0, 0.5));
        let rgb = RgbImage::from_pixel(200, 160, Rgb([128, 128, 128]));
        let models = BTreeMap::from([(3, square_model())]);
        let estimate = Estimate {
            obj_id: 3,
            pose,
            score: 0.8,
        };
        let out = draw_overlay(&rgb, &[estimate], &k, &models).unwrap();
        // The square's left edge at x = 80: the object's colour.
        assert_eq!(out.get_pixel(80, 90).0, color(3));
        // Far from the object nothing changes.
        assert_eq!(out.get_pixel(190, 150).0, [128, 128, 128]);
        // The x axis is drawn from the centre towards +x in red.
        let red = (104..118)
            .filter(|&x| out.get_pixel(x, 80).0[0] > 200)
            .count();
        assert!(red > 8, "{red}");
    }

    #[test]
    fn the_contact_sheet_has_a_cell_per_picture() {
        let pictures = vec![RgbImage::from_pixel(64, 48, Rgb([200, 10, 10])); 5];
        let sheet = contact_sheet(&pictures, 3, 32);
        assert_eq!((sheet.width(), sheet.height()), (3 * 36 + 4, 2 * 28 + 4));
        assert_eq!(sheet.get_pixel(4 + 10, 4 + 10).0, [200, 10, 10]);
        // The sixth cell is empty.
        assert_eq!(
            sheet.get_pixel(4 + 2 * 36 + 10, 4 + 28 + 10).0,
            [30, 30, 30]
        );
    }
}
