//! The dataset doctor: checks a dataset (BOP, or YCB-Video in its native
//! layout) and reports per check and per instance, so that wrong units,
//! axes, pose conventions or broken annotations show up before training.
//!
//! Checks (see `datasets-spec/doctor.md` for thresholds and what each catches):
//! - `frames`: the dataset has frames to check at all;
//! - `files`: every file the dataset names can be read (scene JSON files,
//!   images, masks, meshes): an unreadable one is a failure that names it,
//!   and the doctor goes on with the rest;
//! - `coverage`: the files agree with each other: every image of
//!   `scene_gt.json` has its `scene_camera.json` entry, its colour and depth
//!   images, a mask per instance where the scene has mask folders, and a
//!   `scene_gt_info.json` entry with one record per instance;
//! - `model_diameter`: `models_info.json`'s diameter agrees with the mesh;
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
//!
//! An item a check needs an input for that the dataset lacks (an instance
//! without a mask, an object without a readable mesh, a frame that does not
//! load) is counted as not checked, with the reason. The verdict is
//! [`Verdict::Failed`] when a check failed, [`Verdict::Incomplete`] when
//! none failed but some could not run on every item, and
//! [`Verdict::Passed`] only when every check ran on everything it applies
//! to and none failed.

mod checks;
mod walk;

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::Path;

use serde::{Deserialize, Serialize};

pub use checks::{DoctorModel, check_frame, pose_consistency_median};
pub use walk::{doctor, doctor_bop, doctor_ycbv, ycbv_frame_prefixes};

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
    /// Check at most this many frames (spread evenly); `None` = all. The
    /// `coverage` check still sees every frame.
    pub max_frames: Option<usize>,
    /// Stop after this many unreadable files (`files` failures); the frames
    /// after them are counted as not checked.
    pub max_errors: usize,
    /// `model_diameter` warns when `models_info.json`'s diameter and the
    /// mesh's differ by more than this share of the mesh's, and fails
    /// above five times it.
    pub diameter_tolerance: f64,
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
            max_errors: 100,
            diameter_tolerance: 0.02,
        }
    }
}

/// The checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Check {
    /// The dataset has frames to check.
    Frames,
    /// Every file the dataset names reads.
    Files,
    /// The files agree with each other (cameras, images, masks,
    /// `scene_gt_info.json` against `scene_gt.json`).
    Coverage,
    /// `models_info.json`'s diameter agrees with the mesh.
    ModelDiameter,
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

impl Check {
    /// The check's name, as the report and the JSON write it.
    pub fn name(self) -> &'static str {
        match self {
            Check::Frames => "frames",
            Check::Files => "files",
            Check::Coverage => "coverage",
            Check::ModelDiameter => "model_diameter",
            Check::DepthScale => "depth_scale",
            Check::Intrinsics => "intrinsics",
            Check::TranslationUnits => "translation_units",
            Check::EmptyMask => "empty_mask",
            Check::DegenerateBox => "degenerate_box",
            Check::ZeroDepth => "zero_depth",
            Check::PoseConsistency => "pose_consistency",
        }
    }
}

/// Outcome of one check on one item.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Status {
    /// Fine.
    Pass,
    /// Suspicious, not necessarily wrong (e.g. a fully occluded instance).
    Warn,
    /// Wrong.
    Fail,
    /// Could not be checked: an input the check needs is missing (the
    /// finding's message says which).
    Unchecked,
}

/// One check on one frame or instance.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Finding {
    /// Which check.
    pub check: Check,
    /// Its outcome.
    pub status: Status,
    /// The split (`None` for dataset-wide and object findings).
    #[serde(default)]
    pub split: Option<String>,
    /// Scene id (`None` for dataset-wide and object findings).
    pub scene_id: Option<u32>,
    /// Image id (`None` for dataset-, object- and scene-wide findings).
    pub im_id: Option<u32>,
    /// Instance index within the frame (`None` for frame checks).
    pub instance: Option<usize>,
    /// Object id (`None` for frame checks).
    pub obj_id: Option<u32>,
    /// The measured value (metres, shares or pixels as the message says).
    pub value: Option<f64>,
    /// What was found; for [`Status::Unchecked`], why it could not be
    /// checked.
    pub message: String,
}

/// What one check found, counted.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Passed.
    pub pass: usize,
    /// Warned.
    pub warn: usize,
    /// Failed.
    pub fail: usize,
    /// Could not be checked.
    #[serde(default)]
    pub unchecked: usize,
    /// Why not, with the number of items for each reason.
    #[serde(default)]
    pub unchecked_why: BTreeMap<String, usize>,
}

impl Counts {
    /// Items the check ran on (passed, warned or failed).
    pub fn checked(&self) -> usize {
        self.pass + self.warn + self.fail
    }
}

/// The doctor's conclusion.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Verdict {
    /// Every check ran on every item it applies to, and none failed
    /// (warnings may remain).
    Passed,
    /// No check failed, but some could not run on every item.
    Incomplete,
    /// A check failed.
    Failed,
}

/// The doctor's report.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DoctorReport {
    /// What was checked.
    pub dataset: String,
    /// The format detected.
    pub format: String,
    /// The conclusion (see [`Verdict`]).
    pub verdict: Verdict,
    /// Frames the dataset's ground truth names (checked or not).
    pub frames: usize,
    /// Annotated instances of those frames (checked or not).
    pub instances: usize,
    /// Counts per check.
    pub summary: BTreeMap<Check, Counts>,
    /// Why the doctor stopped before the end, if it did.
    #[serde(default)]
    pub stopped_early: Option<String>,
    /// Median over instances of the pose-consistency medians, per object, metres.
    pub pose_consistency_by_object_m: BTreeMap<u32, f64>,
    /// How big and how visible each object's instances are.
    #[serde(default)]
    pub instances_by_object: BTreeMap<u32, InstanceStats>,
    /// Every finding, in the order the doctor made them.
    pub findings: Vec<Finding>,
    /// Each object's (size, visible fraction) samples, summarised by
    /// [`DoctorReport::finish`].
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

/// How many findings of one check and status the Markdown report lists.
const LISTED: usize = 20;

impl DoctorReport {
    pub(crate) fn new(dataset: &Path, format: &str) -> Self {
        Self {
            dataset: dataset.display().to_string(),
            format: format.into(),
            verdict: Verdict::Failed,
            frames: 0,
            instances: 0,
            summary: BTreeMap::new(),
            stopped_early: None,
            pose_consistency_by_object_m: BTreeMap::new(),
            instances_by_object: BTreeMap::new(),
            findings: Vec::new(),
            samples: BTreeMap::new(),
        }
    }

    /// Whether every check ran on everything it applies to and none failed
    /// ([`Verdict::Passed`]).
    pub fn passed(&self) -> bool {
        self.verdict == Verdict::Passed
    }

    /// The conclusion from the counts: failed when a check failed or the
    /// doctor stopped early, incomplete when an item could not be checked.
    fn conclude(&self) -> Verdict {
        if self.stopped_early.is_some() || self.summary.values().any(|c| c.fail > 0) {
            Verdict::Failed
        } else if self.summary.values().any(|c| c.unchecked > 0) {
            Verdict::Incomplete
        } else {
            Verdict::Passed
        }
    }

    /// Findings of one check with one status.
    pub fn findings_of(&self, check: Check, status: Status) -> impl Iterator<Item = &Finding> {
        self.findings
            .iter()
            .filter(move |f| f.check == check && f.status == status)
    }

    /// The counts of one check (zero when it found nothing to check).
    pub fn counts(&self, check: Check) -> Counts {
        self.summary.get(&check).cloned().unwrap_or_default()
    }

    /// Pretty JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// A Markdown summary: the verdict, the counts per check, why items
    /// could not be checked, and the failures and warnings (at most 20 of
    /// each per check).
    pub fn to_markdown(&self) -> String {
        let warnings: usize = self.summary.values().map(|c| c.warn).sum();
        let verdict = match self.verdict {
            Verdict::Passed if warnings > 0 => format!("PASSED, {warnings} warnings"),
            Verdict::Passed => "PASSED".to_string(),
            Verdict::Incomplete => {
                "INCOMPLETE: some checks could not run (below); nothing failed".to_string()
            }
            Verdict::Failed => "FAILED".to_string(),
        };
        let mut s = format!(
            "# Dataset doctor: {} ({})\n\n{} frames, {} instances — **{verdict}**\n",
            self.dataset, self.format, self.frames, self.instances,
        );
        if let Some(why) = &self.stopped_early {
            let _ = writeln!(s, "\nStopped early: {why}.");
        }
        s.push_str(
            "\n| check | checked | pass | warn | fail | not checked |\n|---|---:|---:|---:|---:|---:|\n",
        );
        for (check, c) in &self.summary {
            let _ = writeln!(
                s,
                "| {} | {} | {} | {} | {} | {} |",
                check.name(),
                c.checked(),
                c.pass,
                c.warn,
                c.fail,
                c.unchecked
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
        let unchecked: Vec<_> = self
            .summary
            .iter()
            .filter(|(_, c)| c.unchecked > 0)
            .collect();
        if !unchecked.is_empty() {
            s.push_str("\n## Not checked\n\n");
            for (check, c) in unchecked {
                for (why, n) in &c.unchecked_why {
                    let _ = writeln!(s, "- {}, {n} not checked: {why}", check.name());
                }
            }
        }
        for (status, title) in [(Status::Fail, "failures"), (Status::Warn, "warnings")] {
            for check in self.summary.keys() {
                let mut listed = self.findings_of(*check, status).peekable();
                if listed.peek().is_none() {
                    continue;
                }
                let _ = writeln!(s, "\n## {} {title}\n", check.name());
                for f in listed.take(LISTED) {
                    let _ = writeln!(s, "- {}{}", where_(f), f.message);
                }
            }
        }
        s
    }

    pub(crate) fn add(&mut self, f: Finding) {
        let c = self.summary.entry(f.check).or_default();
        match f.status {
            Status::Pass => c.pass += 1,
            Status::Warn => c.warn += 1,
            Status::Fail => c.fail += 1,
            Status::Unchecked => {
                c.unchecked += 1;
                *c.unchecked_why.entry(f.message.clone()).or_default() += 1;
            }
        }
        self.findings.push(f);
    }

    /// Unreadable files so far.
    pub(crate) fn file_errors(&self) -> usize {
        self.summary.get(&Check::Files).map_or(0, |c| c.fail)
    }

    /// Summarises the per-object figures and concludes.
    pub(crate) fn finish(mut self) -> Self {
        let mut per_object: BTreeMap<u32, Vec<f64>> = BTreeMap::new();
        for f in self.findings.iter().filter(|f| {
            f.check == Check::PoseConsistency && matches!(f.status, Status::Pass | Status::Fail)
        }) {
            if let (Some(obj), Some(v)) = (f.obj_id, f.value) {
                per_object.entry(obj).or_default().push(v);
            }
        }
        self.pose_consistency_by_object_m = per_object
            .into_iter()
            .map(|(k, mut v)| {
                v.sort_by(f64::total_cmp);
                (k, v[v.len() / 2])
            })
            .collect();
        self.instances_by_object = std::mem::take(&mut self.samples)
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
        self.verdict = self.conclude();
        self
    }
}

/// Where a finding is, as "train scene 0, image 3, instance 1 (obj 4): ",
/// "object 4: " or nothing for the whole dataset.
fn where_(f: &Finding) -> String {
    let mut at = Vec::new();
    if let Some(split) = &f.split {
        at.push(split.clone());
    }
    if let Some(scene) = f.scene_id {
        at.push(format!("scene {scene}"));
    }
    let mut s = at.join(" ");
    if let Some(im) = f.im_id {
        s.push_str(&format!(", image {im}"));
    }
    match (f.instance, f.obj_id) {
        (Some(i), obj) => s.push_str(&format!(", instance {i} (obj {})", obj.unwrap_or(0))),
        (None, Some(obj)) if s.is_empty() => s = format!("object {obj}"),
        _ => {}
    }
    if s.is_empty() { s } else { s + ": " }
}

/// The 10th percentile, median and 90th of `v` (sorted here).
fn deciles(v: &mut [f64]) -> [f64; 3] {
    v.sort_by(f64::total_cmp);
    let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
    [at(0.1), at(0.5), at(0.9)]
}
