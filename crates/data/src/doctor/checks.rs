//! The checks on one frame and its instances.

use std::collections::BTreeMap;

use nalgebra::{Point2, Point3};
use posekit_geometry::points::PointIndex;

use super::{Check, DoctorConfig, DoctorReport, Finding, Status};
use crate::bop::Frame;

/// Why an instance without masks is not checked.
const NO_MASK: &str = "no mask_visib/ or mask/ file for the instance";

/// Why an instance of an object without a usable model is not checked.
pub(crate) fn no_model(obj_id: u32) -> String {
    format!("object {obj_id} has no model the doctor could read")
}

/// Where findings are: a split, scene and image, each when known.
#[derive(Debug, Clone, Default)]
pub(crate) struct Place {
    pub split: Option<String>,
    pub scene_id: Option<u32>,
    pub im_id: Option<u32>,
}

impl Place {
    pub fn frame(split: Option<&str>, scene_id: u32, im_id: u32) -> Self {
        Self {
            split: split.map(str::to_string),
            scene_id: Some(scene_id),
            im_id: Some(im_id),
        }
    }

    /// A finding here, on instance `(index, obj_id)` when given.
    pub fn finding(
        &self,
        check: Check,
        status: Status,
        instance: Option<(usize, u32)>,
        value: Option<f64>,
        message: String,
    ) -> Finding {
        Finding {
            check,
            status,
            split: self.split.clone(),
            scene_id: self.scene_id,
            im_id: self.im_id,
            instance: instance.map(|(i, _)| i),
            obj_id: instance.map(|(_, o)| o),
            value,
            message,
        }
    }

    /// A finding about object `obj_id` as a whole (its model).
    pub fn object_finding(
        &self,
        obj_id: u32,
        check: Check,
        status: Status,
        value: Option<f64>,
        message: String,
    ) -> Finding {
        Finding {
            obj_id: Some(obj_id),
            ..self.finding(check, status, None, value, message)
        }
    }

    /// Counts every check of a frame that could not be loaded as not
    /// checked, for the reason `why`: the frame checks, and the instance
    /// checks of each of `objects` (the frame's instances' object ids).
    pub fn unchecked_frame(
        &self,
        objects: &[u32],
        has_gt_info: bool,
        why: &str,
        report: &mut DoctorReport,
    ) {
        for check in [Check::DepthScale, Check::Intrinsics] {
            report.add(self.finding(check, Status::Unchecked, None, None, why.into()));
        }
        for (g, &obj) in objects.iter().enumerate() {
            report.instances += 1;
            let mut checks = vec![
                Check::TranslationUnits,
                Check::EmptyMask,
                Check::ZeroDepth,
                Check::PoseConsistency,
            ];
            if has_gt_info {
                checks.push(Check::DegenerateBox);
            }
            for check in checks {
                report.add(self.finding(
                    check,
                    Status::Unchecked,
                    Some((g, obj)),
                    None,
                    why.into(),
                ));
            }
        }
        report.frames += 1;
    }
}

/// Evaluation points of one object (object frame, metres) with their index.
pub struct DoctorModel {
    index: PointIndex,
    diameter_m: f64,
}

impl DoctorModel {
    /// The model's diameter, metres.
    pub fn diameter_m(&self) -> f64 {
        self.diameter_m
    }

    /// From model points in metres.
    pub fn new(
        points_m: &[Point3<f64>],
    ) -> std::result::Result<Self, posekit_geometry::GeometryError> {
        Ok(Self {
            index: PointIndex::new(points_m)?,
            diameter_m: posekit_geometry::points::diameter(points_m)?,
        })
    }
}

/// The median distance (metres) between the back-projected depth under
/// `mask` and the model moved by `pose`, with the number of depth points;
/// `None` when no pixel has depth.
pub fn pose_consistency_median(
    frame: &Frame,
    mask: &crate::image_io::Mask,
    pose: &posekit_geometry::Pose,
    model: &DoctorModel,
) -> Option<(f64, usize)> {
    let to_object = pose.inverse();
    let (w, scale) = (frame.width(), frame.depth_scale.metres_per_unit);
    let mut d: Vec<f64> = mask
        .data
        .iter()
        .enumerate()
        .filter(|(i, m)| **m && frame.depth.data[*i] > 0)
        .map(|(i, _)| {
            let z = frame.depth.data[i] as f64 * scale;
            let p = frame
                .intrinsics
                .back_project(&Point2::new((i % w) as f64, (i / w) as f64), z);
            model.index.nearest(&to_object.transform_point(&p)).1
        })
        .collect();
    if d.is_empty() {
        return None;
    }
    let n = d.len();
    let mid = n / 2;
    d.select_nth_unstable_by(mid, f64::total_cmp);
    Some((d[mid], n))
}

/// Runs every check on one frame.
///
/// An instance without a mask is not checked by the mask checks, one whose
/// object is not in `models` not by the model checks; the report counts
/// both with the reason. `degenerate_box` runs on instances with a
/// `scene_gt_info` record.
pub fn check_frame(
    frame: &Frame,
    split: Option<&str>,
    models: &BTreeMap<u32, DoctorModel>,
    config: &DoctorConfig,
    report: &mut DoctorReport,
) {
    let (w, h) = (frame.width(), frame.height());
    let place = Place::frame(split, frame.scene_id, frame.im_id);
    for inst in &frame.instances {
        let sample = match (&inst.info, &inst.mask, &inst.mask_visib) {
            (Some(info), _, _) if info.px_count_all > 0 => Some((
                info.bbox_obj[2].max(info.bbox_obj[3]) as f64,
                info.visib_fract,
            )),
            (_, Some(full), visib) => full.bbox_xywh().map(|[_, _, bw, bh]| {
                let shown = visib.as_ref().map_or(full.count(), |m| m.count());
                (bw.max(bh) as f64, shown as f64 / full.count().max(1) as f64)
            }),
            _ => None,
        };
        if let Some(sample) = sample {
            report.samples.entry(inst.obj_id).or_default().push(sample);
        }
    }
    let frame_finding =
        |check, status, value, message: String| place.finding(check, status, None, value, message);

    // depth_scale
    let mut depths: Vec<f64> = frame
        .depth
        .data
        .iter()
        .filter(|&&v| v > 0)
        .map(|&v| v as f64 * frame.depth_scale.metres_per_unit)
        .collect();
    if depths.is_empty() {
        report.add(frame_finding(
            Check::DepthScale,
            Status::Fail,
            None,
            "no pixel has depth".into(),
        ));
    } else {
        let mid = depths.len() / 2;
        depths.select_nth_unstable_by(mid, f64::total_cmp);
        let median = depths[mid];
        let (lo, hi) = config.depth_range_m;
        let ok = (lo..=hi).contains(&median);
        report.add(frame_finding(
            Check::DepthScale,
            if ok { Status::Pass } else { Status::Fail },
            Some(median),
            if ok {
                format!("median depth {median:.3} m")
            } else {
                format!("median depth {median:.3} m is outside {lo}–{hi} m: wrong depth scale ({} m per unit)?", frame.depth_scale.metres_per_unit)
            },
        ));
    }

    // intrinsics
    let k = &frame.intrinsics;
    let inside = k.principal_point_inside(w, h);
    let focal_ok = [k.fx, k.fy]
        .iter()
        .all(|f| (0.1 * w as f64..=20.0 * w as f64).contains(f));
    report.add(frame_finding(
        Check::Intrinsics,
        if inside && focal_ok {
            Status::Pass
        } else {
            Status::Fail
        },
        None,
        format!(
            "fx {:.1}, fy {:.1}, principal point ({:.1}, {:.1}) in a {w}×{h} image{}",
            k.fx,
            k.fy,
            k.cx,
            k.cy,
            if !inside {
                ": principal point outside the image"
            } else if !focal_ok {
                ": implausible focal length"
            } else {
                ""
            }
        ),
    ));

    for (g, inst) in frame.instances.iter().enumerate() {
        let finding = |check, status, value, message: String| {
            place.finding(check, status, Some((g, inst.obj_id)), value, message)
        };
        report.instances += 1;
        let model = models.get(&inst.obj_id);
        if model.is_none() {
            report.add(finding(
                Check::TranslationUnits,
                Status::Unchecked,
                None,
                no_model(inst.obj_id),
            ));
        }
        // translation_units
        let t = inst.pose.translation;
        if let Some(m) = model {
            let (dist, diam) = (t.norm(), m.diameter_m);
            let (status, msg) = if t.z <= 0.0 {
                (
                    Status::Fail,
                    format!("object centre at z = {:.4} m is behind the camera", t.z),
                )
            } else if dist > 50.0 {
                (
                    Status::Fail,
                    format!(
                        "object at {dist:.1} m with a {:.0} mm diameter: millimetres read as metres?",
                        diam * 1000.0
                    ),
                )
            } else if dist < 0.5 * diam {
                (
                    Status::Fail,
                    format!(
                        "object at {:.4} m, closer than half its {:.4} m diameter: metres read as millimetres?",
                        dist, diam
                    ),
                )
            } else {
                (
                    Status::Pass,
                    format!("object at {dist:.3} m, diameter {:.1} mm", diam * 1000.0),
                )
            };
            report.add(finding(Check::TranslationUnits, status, Some(dist), msg));
        }
        // empty_mask and degenerate_box
        let visible = inst.mask_visib.as_ref().or(inst.mask.as_ref());
        if let Some(mask) = visible {
            let n = mask.count();
            let expected = inst.info.as_ref().map(|i| i.px_count_visib);
            let (status, msg) = match (n, expected) {
                (0, Some(e)) if e > 0 => (
                    Status::Fail,
                    format!("mask is empty but scene_gt_info says {e} visible pixels"),
                ),
                (0, _) => (
                    Status::Warn,
                    "mask is empty (fully occluded or outside the image)".to_string(),
                ),
                (n, Some(e)) if n as u64 != e && inst.mask_visib.is_some() => (
                    Status::Fail,
                    format!("mask has {n} pixels, scene_gt_info says {e}"),
                ),
                (n, _) => (Status::Pass, format!("{n} visible pixels")),
            };
            report.add(finding(Check::EmptyMask, status, Some(n as f64), msg));
        }
        if let Some(info) = &inst.info {
            let bad = |b: &[i64; 4], px: u64| {
                px > 0
                    && (b[2] <= 0
                        || b[3] <= 0
                        || b[0] < 0
                        || b[1] < 0
                        || b[0] + b[2] > w as i64
                        || b[1] + b[3] > h as i64)
            };
            let (status, msg) = if bad(&info.bbox_visib, info.px_count_visib) {
                (
                    Status::Fail,
                    format!(
                        "bbox_visib {:?} is degenerate or outside the {w}×{h} image",
                        info.bbox_visib
                    ),
                )
            } else if info.px_count_all > 0 && (info.bbox_obj[2] <= 0 || info.bbox_obj[3] <= 0) {
                (
                    Status::Fail,
                    format!("bbox_obj {:?} is degenerate", info.bbox_obj),
                )
            } else {
                (Status::Pass, format!("bbox_visib {:?}", info.bbox_visib))
            };
            report.add(finding(Check::DegenerateBox, status, None, msg));
        }
        // zero_depth and pose_consistency
        let Some(mask) = visible else {
            for check in [Check::EmptyMask, Check::ZeroDepth, Check::PoseConsistency] {
                report.add(finding(check, Status::Unchecked, None, NO_MASK.into()));
            }
            continue;
        };
        let n = mask.count();
        if n == 0 {
            continue;
        }
        let zero = mask
            .data
            .iter()
            .zip(&frame.depth.data)
            .filter(|(m, d)| **m && **d == 0)
            .count();
        let share = zero as f64 / n as f64;
        let status = if zero == n {
            Status::Fail
        } else if share > config.max_zero_depth_share {
            Status::Warn
        } else {
            Status::Pass
        };
        report.add(finding(
            Check::ZeroDepth,
            status,
            Some(share),
            format!("{:.1}% of {n} visible pixels have no depth", share * 100.0),
        ));
        let Some(model) = model else {
            report.add(finding(
                Check::PoseConsistency,
                Status::Unchecked,
                None,
                no_model(inst.obj_id),
            ));
            continue;
        };
        match pose_consistency_median(frame, mask, &inst.pose, model) {
            Some((median, count)) if count >= config.min_depth_points => {
                let ok = median <= config.max_pose_median_m;
                report.add(finding(
                    Check::PoseConsistency,
                    if ok { Status::Pass } else { Status::Fail },
                    Some(median),
                    format!(
                        "median depth-to-model distance {:.2} mm over {count} pixels{}",
                        median * 1000.0,
                        if ok {
                            String::new()
                        } else {
                            format!(
                                " (limit {:.1} mm): wrong unit, axis or pose convention?",
                                config.max_pose_median_m * 1000.0
                            )
                        }
                    ),
                ));
            }
            other => report.add(finding(
                Check::PoseConsistency,
                Status::Warn,
                None,
                format!(
                    "only {} pixels with depth, too few to check",
                    other.map_or(0, |(_, c)| c)
                ),
            )),
        }
    }
    report.frames += 1;
}
