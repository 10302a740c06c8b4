//! Pictures of what the pipeline found on a frame: the detections, the
//! target's box, the segmented regions, and each estimated pose as the
//! object's model points projected into the image.

use std::collections::BTreeMap;
use std::path::Path;

use image::RgbImage;
use nalgebra::Point3;
use plotters::prelude::*;
use posekit_geometry::Intrinsics;

use super::FrameResult;
use crate::error::{PipelineError, Result};

/// Colour of object `obj_id` in the pictures.
fn object_color(obj_id: u32) -> [u8; 3] {
    const COLORS: [[u8; 3]; 8] = [
        [230, 25, 75],
        [60, 180, 75],
        [0, 130, 200],
        [245, 130, 48],
        [145, 30, 180],
        [70, 240, 240],
        [240, 50, 230],
        [210, 245, 60],
    ];
    COLORS[obj_id as usize % COLORS.len()]
}

/// What [`write_annotated`] labels and projects.
#[derive(Debug, Clone, Default)]
pub struct AnnotationSources {
    /// Object names by id (ids without one show as `#ID`).
    pub names: BTreeMap<u32, String>,
    /// Model points by object id, metres, drawn at each estimated pose.
    pub points: BTreeMap<u32, Vec<Point3<f64>>>,
}

/// Writes `rgb` with `result` drawn over it to the PNG `path`: regions
/// tinted in their object's colour, the projected model points of each
/// pose in white, every detection in yellow, the target's box in green, and
/// a caption (frame, stage, distance).
pub fn write_annotated(
    path: &Path,
    rgb: &RgbImage,
    result: &FrameResult,
    intrinsics: &Intrinsics,
    sources: &AnnotationSources,
) -> Result<()> {
    crate::font::register_font();
    let err = |e: &dyn std::fmt::Display| PipelineError::Picture {
        path: path.to_path_buf(),
        reason: e.to_string(),
    };
    let (w, h) = (rgb.width(), rgb.height());
    let mut img = rgb.clone();
    for o in &result.objects {
        let c = object_color(o.obj_id);
        for (i, _) in o.mask.data.iter().enumerate().filter(|p| *p.1) {
            let p = img.get_pixel_mut((i % o.mask.width) as u32, (i / o.mask.width) as u32);
            for (v, &tint) in p.0.iter_mut().zip(&c) {
                *v = (*v as f32 * 0.55 + tint as f32 * 0.45) as u8;
            }
        }
    }
    let mut buf = img.into_raw();
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        let font = |size: u32| ("sans-serif", size as f64).into_font();
        let scale = (w.max(h) as f64 / 640.0).max(1.0);
        let text_size = (16.0 * scale) as u32;
        for o in &result.objects {
            let [r, g, b] = object_color(o.obj_id);
            let color = RGBColor(r, g, b);
            if let (Some(Ok(est)), Some(points)) = (&o.pose, sources.points.get(&o.obj_id)) {
                for p in points {
                    let q = est.pose.transform_point(p);
                    if q.z <= 0.0 {
                        continue;
                    }
                    let uv = intrinsics.project_unchecked(&q);
                    if uv.x >= 0.0 && uv.y >= 0.0 && uv.x < w as f64 && uv.y < h as f64 {
                        root.draw(&Circle::new(
                            (uv.x as i32, uv.y as i32),
                            scale.round() as i32,
                            WHITE.filled(),
                        ))
                        .map_err(|e| err(&e))?;
                    }
                }
            }
            let name = sources
                .names
                .get(&o.obj_id)
                .cloned()
                .unwrap_or_else(|| format!("#{}", o.obj_id));
            let label = match (&o.pose, o.class_probability) {
                (Some(Ok(est)), _) => format!("{name} (pose {:.2})", est.confidence),
                (_, Some(p)) => format!("{name} ({p:.2})"),
                _ => name,
            };
            root.draw(&Text::new(
                label,
                (
                    o.bbox.x1 as i32,
                    (o.bbox.y2 as i32 + 2).min(h as i32 - text_size as i32),
                ),
                font(text_size).color(&color),
            ))
            .map_err(|e| err(&e))?;
        }
        let rect = |b: &posekit_geometry::boxes::BBox| {
            [
                (b.x1 as i32, b.y1 as i32),
                (b.x2 as i32 - 1, b.y2 as i32 - 1),
            ]
        };
        for d in &result.detections {
            root.draw(&Rectangle::new(rect(&d.bbox), YELLOW.stroke_width(1)))
                .map_err(|e| err(&e))?;
        }
        if let Some(b) = &result.target_box {
            root.draw(&Rectangle::new(
                rect(b),
                RGBColor(0, 255, 0).stroke_width((2.0 * scale) as u32),
            ))
            .map_err(|e| err(&e))?;
        }
        let caption = format!(
            "frame {} · {:?} · {}",
            result.index,
            result.stage,
            result
                .distance_m
                .map_or("no range".to_string(), |d| format!("{d:.2} m"))
        );
        root.draw(&Rectangle::new(
            [(0, 0), (w as i32, (text_size as f64 * 1.6) as i32)],
            BLACK.mix(0.6).filled(),
        ))
        .map_err(|e| err(&e))?;
        root.draw(&Text::new(
            caption,
            (6, (text_size as f64 * 0.25) as i32),
            font(text_size).color(&WHITE),
        ))
        .map_err(|e| err(&e))?;
        root.present().map_err(|e| err(&e))?;
    }
    let img =
        RgbImage::from_raw(w, h, buf).ok_or_else(|| err(&"picture buffer of the wrong size"))?;
    Ok(posekit_data::image_io::write_rgb(&img, path)?)
}
