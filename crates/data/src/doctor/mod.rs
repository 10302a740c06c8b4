//! The dataset doctor: checks a dataset (BOP, or YCB-Video in its native
//! layout) and reports per check and per instance, so that wrong units,
//! axes, pose conventions or broken annotations show up before training.
//!
//! Checks (see `datasets-spec/doctor.md` for thresholds and what each catches):
//! - `depth_scale`: the median valid depth of a frame is plausible;
//! - `intrinsics`: principal point inside the image, focal lengths plausible;
//! - `translation_units`: the translation is consistent with the object size
//!   (mm read as m, or m as mm);
//! - `empty_mask`: an annotated instance has pixels;
//! - `degenerate_box`: `scene_gt_info` boxes have positive size and lie in the image;
//! - `zero_depth`: share of an instance's visible pixels without depth;
//! - `pose_consistency`: the median distance between the instance's
//!   back-projected masked depth and the model surface moved by the
//!   ground-truth pose. A loader with a wrong unit, axis or pose convention
//!   is off by centimetres; correct real data (YCB-Video) sits around 2 mm,
//!   the built-in synthetic data below 1 mm.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::{Point2, Point3};
use posekit_geometry::points::PointIndex;
use rand::{SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::bop::{BopDataset, Frame};
use crate::error::{DatasetError, Result};
use crate::ycbv::{YcbFrame, YcbSpec, read_points_xyz};

/// Thresholds of the doctor.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DoctorConfig {
    /// Pose consistency fails above this median distance, metres.
    pub max_pose_median_m: f64,
    /// Fewest depth points for a pose-consistency value.
    pub min_depth_points: usize,
    /// Plausible range of a frame's median depth, metres.
    pub depth_range_m: (f64, f64),
    /// An instance warns above this share of visible pixels without depth.
    pub max_zero_depth_share: f64,
    /// Surface sampling of mesh models, metres between samples.
    pub surface_spacing_m: f64,
    /// Check at most this many frames (spread evenly); `None` = all.
    pub max_frames: Option<usize>,
}

impl Default for DoctorConfig {
    fn default() -> Self {
        Self {
            max_pose_median_m: 0.005,
            min_depth_points: 30,
            depth_range_m: (0.1, 10.0),
            max_zero_depth_share: 0.5,
            surface_spacing_m: 0.001,
            max_frames: None,
        }
    }
}

/// The checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Check {
    /// Median frame depth plausible.
    DepthScale,
    /// Intrinsics plausible.
    Intrinsics,
    /// Translation consistent with the object size.
    TranslationUnits,
    /// Annotated instance has mask pixels.
    EmptyMask,
    /// `scene_gt_info` boxes valid.
    DegenerateBox,
    /// Share of visible pixels without depth.
    ZeroDepth,
    /// Depth agrees with the posed model.
    PoseConsistency,
}

/// Outcome of one check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Fine.
    Pass,
    /// Suspicious, not necessarily wrong (e.g. a fully occluded instance).
    Warn,
    /// Wrong.
    Fail,
}

/// One check on one frame or instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    /// Which check.
    pub check: Check,
    /// Its outcome.
    pub status: Status,
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Instance index within the frame (`None` for frame checks).
    pub instance: Option<usize>,
    /// Object id (`None` for frame checks).
    pub obj_id: Option<u32>,
    /// The measured value (metres, shares or pixels as the message says).
    pub value: Option<f64>,
    /// What was found.
    pub message: String,
}

/// Pass/warn/fail counts of one check.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Passed.
    pub pass: usize,
    /// Warned.
    pub warn: usize,
    /// Failed.
    pub fail: usize,
}

/// The doctor's report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DoctorReport {
    /// What was checked.
    pub dataset: String,
    /// The format detected.
    pub format: String,
    /// Frames checked.
    pub frames: usize,
    /// Instances checked.
    pub instances: usize,
    /// Counts per check.
    pub summary: BTreeMap<Check, Counts>,
    /// Median over instances of the pose-consistency medians, per object, metres.
    pub pose_consistency_by_object_m: BTreeMap<u32, f64>,
    /// How big and how visible each object's instances are.
    #[serde(default)]
    pub instances_by_object: BTreeMap<u32, InstanceStats>,
    /// Every finding, in frame order.
    pub findings: Vec<Finding>,
    /// Each object's (size, visible fraction) samples, summarised by
    /// [`finish`].
    #[serde(skip)]
    samples: BTreeMap<u32, Vec<(f64, f64)>>,
}

/// How big and how visible one object's instances are: the data regime a
/// dataset trains in.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InstanceStats {
    /// Instances with a silhouette.
    pub instances: usize,
    /// The larger side of the full silhouette's box, pixels: the 10th
    /// percentile, the median and the 90th.
    pub size_px: [f64; 3],
    /// The visible share of the silhouette: the 10th percentile, the
    /// median and the 90th.
    pub visible_fraction: [f64; 3],
    /// Share of the instances with less than 90 % of the silhouette
    /// visible.
    pub occluded_share: f64,
}

impl DoctorReport {
    /// Whether no check failed.
    pub fn passed(&self) -> bool {
        self.summary.values().all(|c| c.fail == 0)
    }

    /// Findings of one check with one status.
    pub fn findings_of(&self, check: Check, status: Status) -> impl Iterator<Item = &Finding> {
        self.findings
            .iter()
            .filter(move |f| f.check == check && f.status == status)
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// A Markdown summary with the failures listed (at most 20 per check).
    pub fn to_markdown(&self) -> String {
        let mut s = format!(
            "# Dataset doctor: {} ({})\n\n{} frames, {} instances — **{}**\n\n| check | pass | warn | fail |\n|---|---:|---:|---:|\n",
            self.dataset,
            self.format,
            self.frames,
            self.instances,
            if self.passed() { "PASSED" } else { "FAILED" }
        );
        for (check, c) in &self.summary {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} |",
                check_name(*check),
                c.pass,
                c.warn,
                c.fail
            );
        }
        if !self.instances_by_object.is_empty() {
            s.push_str("\n| object | instances | size, px (p10 / median / p90) | visible (p10 / median / p90) | under 90 % visible |\n|---|---:|---:|---:|---:|\n");
            for (obj, st) in &self.instances_by_object {
                let [a, b, c] = st.size_px;
                let [d, e, f] = st.visible_fraction;
                let _ = writeln!(
                    s,
                    "| {obj} | {} | {a:.0} / {b:.0} / {c:.0} | {d:.2} / {e:.2} / {f:.2} | {:.0} % |",
                    st.instances,
                    st.occluded_share * 100.0
                );
            }
        }
        if !self.pose_consistency_by_object_m.is_empty() {
            s.push_str("\n| object | pose consistency, median (mm) |\n|---|---:|\n");
            for (obj, m) in &self.pose_consistency_by_object_m {
                let _ = writeln!(s, "| {obj} | {:.2} |", m * 1000.0);
            }
        }
        for (check, _) in self.summary.iter().filter(|(_, c)| c.fail > 0) {
            let _ = writeln!(s, "\n## {} failures\n", check_name(*check));
            for f in self.findings_of(*check, Status::Fail).take(20) {
                let inst = f
                    .instance
                    .map(|i| format!(", instance {i} (obj {})", f.obj_id.unwrap_or(0)))
                    .unwrap_or_default();
                let _ = writeln!(
                    s,
                    "- scene {}, image {}{inst}: {}",
                    f.scene_id, f.im_id, f.message
                );
            }
        }
        s
    }

    fn add(&mut self, f: Finding) {
        let c = self.summary.entry(f.check).or_default();
        match f.status {
            Status::Pass => c.pass += 1,
            Status::Warn => c.warn += 1,
            Status::Fail => c.fail += 1,
        }
        self.findings.push(f);
    }
}

fn check_name(c: Check) -> &'static str {
    match c {
        Check::DepthScale => "depth_scale",
        Check::Intrinsics => "intrinsics",
        Check::TranslationUnits => "translation_units",
        Check::EmptyMask => "empty_mask",
        Check::DegenerateBox => "degenerate_box",
        Check::ZeroDepth => "zero_depth",
        Check::PoseConsistency => "pose_consistency",
    }
}

/// Evaluation points of one object (object frame, metres) with their index.
pub struct DoctorModel {
    index: PointIndex,
    diameter_m: f64,
}

impl DoctorModel {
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
pub fn check_frame(
    frame: &Frame,
    models: &BTreeMap<u32, DoctorModel>,
    config: &DoctorConfig,
    report: &mut DoctorReport,
) {
    let (w, h) = (frame.width(), frame.height());
    let (scene_id, im_id) = (frame.scene_id, frame.im_id);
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
    let frame_finding = |check, status, value, message: String| Finding {
        check,
        status,
        scene_id,
        im_id,
        instance: None,
        obj_id: None,
        value,
        message,
    };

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
        let finding = |check, status, value, message: String| Finding {
            check,
            status,
            scene_id,
            im_id,
            instance: Some(g),
            obj_id: Some(inst.obj_id),
            value,
            message,
        };
        report.instances += 1;
        let model = models.get(&inst.obj_id);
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
        let Some(mask) = visible else { continue };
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
        let Some(model) = model else { continue };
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

fn new_report(dataset: &Path, format: &str) -> DoctorReport {
    DoctorReport {
        dataset: dataset.display().to_string(),
        format: format.into(),
        frames: 0,
        instances: 0,
        summary: BTreeMap::new(),
        pose_consistency_by_object_m: BTreeMap::new(),
        instances_by_object: BTreeMap::new(),
        findings: Vec::new(),
        samples: BTreeMap::new(),
    }
}

/// The 10th percentile, median and 90th of `v` (sorted here).
fn deciles(v: &mut [f64]) -> [f64; 3] {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    [at(0.1), at(0.5), at(0.9)]
}

fn finish(mut report: DoctorReport) -> DoctorReport {
    let mut per_object: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
    for f in report
        .findings
        .iter()
        .filter(|f| f.check == Check::PoseConsistency)
    {
        if let (Some(obj), Some(v)) = (f.obj_id, f.value) {
            per_object.entry(obj).or_default().push(v);
        }
    }
    report.pose_consistency_by_object_m = per_object
        .into_iter()
        .map(|(k, mut v)| {
            v.sort_by(f64::total_cmp);
            (k, v[v.len() / 2])
        })
        .collect();
    report.instances_by_object = std::mem::take(&mut report.samples)
        .into_iter()
        .filter(|(_, v)| !v.is_empty())
        .map(|(obj, v)| {
            let (mut size, mut visible): (Vec<f64>, Vec<f64>) = v.into_iter().unzip();
            let occluded = visible.iter().filter(|&&f| f < 0.9).count();
            let stats = InstanceStats {
                instances: size.len(),
                size_px: deciles(&mut size),
                occluded_share: occluded as f64 / visible.len() as f64,
                visible_fraction: deciles(&mut visible),
            };
            (obj, stats)
        })
        .collect();
    report
}

/// Picks at most `max` items spread evenly.
fn spread<T: Clone>(items: Vec<T>, max: Option<usize>) -> Vec<T> {
    match max {
        Some(m) if m < items.len() && m > 0 => {
            (0..m).map(|i| items[i * items.len() / m].clone()).collect()
        }
        _ => items,
    }
}

/// Checks a BOP dataset (every split and scene).
pub fn doctor_bop(root: &Path, config: &DoctorConfig) -> Result<DoctorReport> {
    let ds = BopDataset::open(root)?;
    let mut models = BTreeMap::new();
    let mut rng = StdRng::seed_from_u64(0);
    for &obj in ds.models_info().keys() {
        let mesh = ds.load_model(obj)?;
        let pts: Vec<Point3<f64>> = mesh
            .surface_points(config.surface_spacing_m * 1000.0, 300_000, &mut rng)
            .iter()
            .map(|p| p * 1e-3)
            .collect();
        models.insert(
            obj,
            DoctorModel::new(&pts).map_err(|e| DatasetError::geometry(ds.model_path(obj), e))?,
        );
    }
    let mut frames = Vec::new();
    for split in ds.splits()? {
        for scene_id in ds.scene_ids(&split)? {
            let scene = ds.scene(&split, scene_id)?;
            for im in scene.image_ids() {
                frames.push((split.clone(), scene_id, im));
            }
        }
    }
    let mut report = new_report(root, "bop");
    let mut scene_cache: Option<(String, u32, crate::bop::BopScene)> = None;
    for (split, scene_id, im) in spread(frames, config.max_frames) {
        if scene_cache
            .as_ref()
            .is_none_or(|(s, id, _)| *s != split || *id != scene_id)
        {
            scene_cache = Some((split.clone(), scene_id, ds.scene(&split, scene_id)?));
        }
        let frame = scene_cache
            .as_ref()
            .map(|(_, _, s)| s.load_frame(im))
            .transpose()?
            .ok_or_else(|| DatasetError::missing(root, "scene"))?;
        check_frame(&frame, &models, config, &mut report);
    }
    Ok(finish(report))
}

/// Finds the frame prefixes (`…/000001` for `000001-meta.mat`) under a
/// YCB-Video `data/` folder (one level of scene folders, or flat).
pub fn ycbv_frame_prefixes(data_dir: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    let mut dirs = vec![data_dir.to_path_buf()];
    let io = |p: &Path| {
        let p = p.to_path_buf();
        move |source| DatasetError::Io { path: p, source }
    };
    for entry in std::fs::read_dir(data_dir).map_err(io(data_dir))? {
        let entry = entry.map_err(io(data_dir))?;
        if entry.file_type().map_err(io(data_dir))?.is_dir() {
            dirs.push(entry.path());
        }
    }
    for dir in dirs {
        for entry in std::fs::read_dir(&dir).map_err(io(&dir))? {
            let path = entry.map_err(io(&dir))?.path();
            if let Some(stem) = path
                .file_name()
                .and_then(|n| n.to_str())
                .and_then(|n| n.strip_suffix("-meta.mat"))
            {
                out.push(dir.join(stem));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Checks a native YCB-Video folder (`data/` and `models/`).
pub fn doctor_ycbv(root: &Path, config: &DoctorConfig) -> Result<DoctorReport> {
    let spec = YcbSpec::builtin()?;
    let mut models = BTreeMap::new();
    for class in &spec.classes {
        let path = root.join("models").join(&class.name).join("points.xyz");
        if path.exists() {
            let pts = read_points_xyz(&path)?;
            models.insert(
                class.id,
                DoctorModel::new(&pts).map_err(|e| DatasetError::geometry(&path, e))?,
            );
        }
    }
    let mut report = new_report(root, "ycbv");
    let prefixes = spread(ycbv_frame_prefixes(&root.join("data"))?, config.max_frames);
    if prefixes.is_empty() {
        return Err(DatasetError::missing(
            root.join("data"),
            "*-meta.mat frames",
        ));
    }
    for (i, prefix) in prefixes.iter().enumerate() {
        let frame = YcbFrame::read(prefix)?;
        let im_id = prefix
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.parse().ok())
            .unwrap_or(i as u32);
        let scene_id = prefix
            .parent()
            .and_then(|p| p.file_name())
            .and_then(|n| n.to_str())
            .and_then(|n| n.parse().ok())
            .unwrap_or(0);
        check_frame(
            &frame.to_frame(scene_id, im_id)?,
            &models,
            config,
            &mut report,
        );
    }
    Ok(finish(report))
}

/// Detects the format of `root` (BOP: `models/models_info.json`; YCB-Video
/// native: `data/` with `*-meta.mat` files) and checks it.
pub fn doctor(root: &Path, config: &DoctorConfig) -> Result<DoctorReport> {
    if root.join("models/models_info.json").exists() {
        doctor_bop(root, config)
    } else if root.join("data").is_dir() && root.join("models").is_dir() {
        doctor_ycbv(root, config)
    } else {
        Err(DatasetError::format(
            root,
            "neither a BOP dataset (models/models_info.json) nor a YCB-Video folder (data/, models/)",
        ))
    }
}
