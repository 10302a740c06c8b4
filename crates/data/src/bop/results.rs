use std::path::Path;

use nalgebra::{Matrix3, Vector3};
use posekit_geometry::{LengthUnit, Pose};

use super::SceneGtEntry;
use crate::error::{DatasetError, Result, read_text, write_atomic};

/// One row of a BOP results CSV (`scene_id,im_id,obj_id,score,R,t,time`).
#[derive(Debug, Clone, PartialEq)]
pub struct BopResult {
    /// Scene id.
    pub scene_id: u32,
    /// Image id.
    pub im_id: u32,
    /// Object id.
    pub obj_id: u32,
    /// Confidence.
    pub score: f64,
    /// Estimated pose (metres; the file stores mm).
    pub pose: Pose,
    /// Run time for the image, seconds (−1 if unknown).
    pub time_s: f64,
}

const RESULTS_HEADER: &str = "scene_id,im_id,obj_id,score,R,t,time";

/// Reads a BOP results CSV.
pub fn read_results_csv(path: &Path) -> Result<Vec<BopResult>> {
    parse_results_csv(&read_text(path)?, path)
}

/// Parses BOP results CSV text; `path` names the source in errors.
///
/// A first line that names the columns (`scene_id,im_id,obj_id,score,R,t,
/// time` in any order; a byte-order mark and the names' case are ignored)
/// sets which column is which; without one the columns are in BOP's order.
pub fn parse_results_csv(text: &str, path: &Path) -> Result<Vec<BopResult>> {
    const NAMES: [&str; 7] = ["scene_id", "im_id", "obj_id", "score", "r", "t", "time"];
    let mut order: [usize; 7] = [0, 1, 2, 3, 4, 5, 6];
    let mut out = Vec::new();
    for (lineno, line) in text.lines().enumerate() {
        let line = line.trim().trim_start_matches('\u{feff}');
        let err = |r: String| DatasetError::format(path, format!("line {}: {r}", lineno + 1));
        let names: Vec<String> = if lineno == 0 {
            line.split(',').map(|n| n.trim().to_lowercase()).collect()
        } else {
            Vec::new()
        };
        // A first line that names any of the columns is the header.
        if names.iter().any(|n| NAMES.contains(&n.as_str())) {
            for (slot, name) in NAMES.iter().enumerate() {
                order[slot] = names.iter().position(|n| n == name).ok_or_else(|| {
                    err(format!(
                        "the header {line:?} has no column {name:?} (BOP's columns: \
                         scene_id,im_id,obj_id,score,R,t,time)"
                    ))
                })?;
            }
            if names.len() != 7 {
                return Err(err(format!(
                    "the header names {} columns; BOP results have 7",
                    names.len()
                )));
            }
            continue;
        }
        if line.is_empty() {
            continue;
        }
        let raw: Vec<&str> = line.split(',').collect();
        if raw.len() != 7 {
            return Err(err(format!("expected 7 columns, got {}", raw.len())));
        }
        let cols: Vec<&str> = order.iter().map(|&i| raw[i]).collect();
        let int = |s: &str, what: &str| {
            s.trim()
                .parse::<u32>()
                .map_err(|_| err(format!("{what} '{s}' is not an integer")))
        };
        let float = |s: &str, what: &str| -> Result<f64> {
            let v = s
                .trim()
                .parse::<f64>()
                .map_err(|_| err(format!("{what} '{s}' is not a number")))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(err(format!("{what} is not finite")))
            }
        };
        let floats = |s: &str, n: usize, what: &str| -> Result<Vec<f64>> {
            let v: Vec<f64> = s
                .split_whitespace()
                .map(|t| float(t, what))
                .collect::<Result<_>>()?;
            if v.len() != n {
                Err(err(format!("{what} has {} values, expected {n}", v.len())))
            } else {
                Ok(v)
            }
        };
        let r = floats(cols[4], 9, "R")?;
        let t = floats(cols[5], 3, "t")?;
        let pose = Pose::from_rotation_translation_in(
            &Matrix3::from_row_slice(&r),
            &Vector3::from_row_slice(&t),
            LengthUnit::Millimetre,
        )
        .map_err(|e| err(e.to_string()))?;
        out.push(BopResult {
            scene_id: int(cols[0], "scene_id")?,
            im_id: int(cols[1], "im_id")?,
            obj_id: int(cols[2], "obj_id")?,
            score: float(cols[3], "score")?,
            pose,
            time_s: float(cols[6], "time")?,
        });
    }
    Ok(out)
}

/// Writes a BOP results CSV (translations in mm; numbers in Rust's
/// shortest round-trip notation, so reading back gives the same pose).
pub fn write_results_csv(results: &[BopResult], path: &Path) -> Result<()> {
    let mut s = String::from(RESULTS_HEADER);
    s.push('\n');
    for r in results {
        let e = SceneGtEntry::from_pose(r.obj_id, &r.pose);
        let join = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{x:e}"))
                .collect::<Vec<_>>()
                .join(" ")
        };
        s.push_str(&format!(
            "{},{},{},{},{},{},{}\n",
            r.scene_id,
            r.im_id,
            r.obj_id,
            r.score,
            join(&e.cam_R_m2c),
            join(&e.cam_t_m2c),
            r.time_s
        ));
    }
    write_atomic(path, s.as_bytes())
}
