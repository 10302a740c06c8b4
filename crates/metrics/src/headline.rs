//! The headline figures of one example run: `report.json`, written beside
//! the run's `report.md`, which `scripts/results.sh` compares with the
//! figures recorded in `docs/results.md`.
//!
//! The format is one flat map from a figure's name to its value, so a
//! script (or a person with `jq`) reads it without knowing the network:
//!
//! ```json
//! {
//!   "example": "train_densefusion",
//!   "seconds": 394.2,
//!   "figures": { "rrb.iter.add_s_auc": 81.1, "rrb.iter.add_s_2cm": 60.8 }
//! }
//! ```
//!
//! Names are lower-case words joined by `_`, groups (a run, a stage, an
//! object) joined by `.`; pose figures use the names of
//! [`HeadlineReport::pose_row`]. Non-finite values follow the
//! [`crate::report::json_float`] rule.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::MetricsError;
use crate::report::{PoseRow, json_float};

/// One figure (a newtype so that the map's values may be non-finite).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Figure(#[serde(with = "json_float")] pub f64);

/// The headline figures of an example run (see the module docs).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadlineReport {
    /// The example (its file stem, e.g. `train_densefusion`).
    pub example: String,
    /// Wall-clock time of the whole example, seconds.
    #[serde(with = "json_float")]
    pub seconds: f64,
    /// Figures by name.
    pub figures: BTreeMap<String, Figure>,
}

impl HeadlineReport {
    /// An empty report for `example`.
    pub fn new(example: &str) -> Self {
        Self {
            example: example.to_string(),
            seconds: f64::NAN,
            figures: BTreeMap::new(),
        }
    }

    /// Sets figure `name` (replacing an earlier value). The name is
    /// normalised: lower case, and every character other than a letter, a
    /// digit, `_` or `.` becomes `_` (`"cup/mug"` is stored as `cup_mug`).
    pub fn set(&mut self, name: impl AsRef<str>, value: f64) -> &mut Self {
        self.figures
            .insert(figure_name(name.as_ref()), Figure(value));
        self
    }

    /// The value of figure `name` (normalised as by [`Self::set`]).
    pub fn get(&self, name: &str) -> Option<f64> {
        self.figures.get(&figure_name(name)).map(|f| f.0)
    }

    /// Sets the pose figures of `row` under `prefix` (`prefix.add_s_auc`
    /// …), in the units the tables print: percentages, centimetres,
    /// degrees. The threshold in a name is the evaluation's default
    /// ([`PoseMetricsConfig`](crate::PoseMetricsConfig)), which every
    /// example uses:
    ///
    /// | name | figure |
    /// |---|---|
    /// | `instances` | test instances |
    /// | `add_s_auc` | YCB-Video AUC of ADD-S (0–10 cm) |
    /// | `add_s_2cm` | ADD-S < 2 cm, % |
    /// | `add_or_add_s_auc` | AUC of ADD(-S) |
    /// | `add_or_add_s_10pct` | ADD(-S) < 10 % of the diameter, % |
    /// | `add_auc`, `add_10pct` | the same for ADD on every object |
    /// | `proj_2d_5px` | 2D projection error < 5 px, % |
    /// | `deg_cm_5` | within 5° and 5 cm, % |
    /// | `median_add_s_cm` | median ADD-S, cm |
    /// | `median_rotation_deg` | median rotation error, degrees |
    /// | `median_translation_cm` | median translation error, cm |
    pub fn pose_row(&mut self, prefix: &str, row: &PoseRow) -> &mut Self {
        let figures = [
            ("instances", row.instances as f64),
            ("add_s_auc", row.auc_add_s),
            ("add_s_2cm", row.add_s_below_threshold),
            ("add_or_add_s_auc", row.auc_add_or_add_s),
            (
                "add_or_add_s_10pct",
                row.add_or_add_s_below_diameter_fraction,
            ),
            ("add_auc", row.auc_add),
            ("add_10pct", row.add_below_diameter_fraction),
            ("proj_2d_5px", row.proj_2d_below_threshold),
            ("deg_cm_5", row.deg_cm),
            ("median_add_s_cm", row.median_add_s_m * 100.0),
            ("median_rotation_deg", row.median_rotation_deg),
            ("median_translation_cm", row.median_translation_m * 100.0),
        ];
        for (name, value) in figures {
            self.set(format!("{prefix}.{name}"), value);
        }
        self
    }

    /// Pretty-printed JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }

    /// Writes the report to `path`.
    ///
    /// # Errors
    /// The file cannot be written (named).
    pub fn write(&self, path: &Path) -> Result<(), MetricsError> {
        std::fs::write(path, self.to_json() + "\n").map_err(|e| MetricsError::Io {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })
    }

    /// Reads a report written by [`Self::write`].
    ///
    /// # Errors
    /// The file cannot be read or is not such a report (named).
    pub fn read(path: &Path) -> Result<Self, MetricsError> {
        let text = std::fs::read_to_string(path).map_err(|e| MetricsError::Io {
            path: path.to_path_buf(),
            reason: e.to_string(),
        })?;
        serde_json::from_str(&text).map_err(|e| MetricsError::Io {
            path: path.to_path_buf(),
            reason: format!("not a headline report: {e}"),
        })
    }
}

/// `name` normalised as [`HeadlineReport::set`] stores it.
pub fn figure_name(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '_' {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row() -> PoseRow {
        PoseRow {
            name: "all".into(),
            object_id: None,
            instances: 186,
            auc_add_s: 81.1,
            auc_add_or_add_s: 54.0,
            auc_add: 40.0,
            add_s_below_threshold: 60.8,
            add_or_add_s_below_diameter_fraction: 1.6,
            add_below_diameter_fraction: 1.0,
            proj_2d_below_threshold: 12.5,
            deg_cm: 3.0,
            median_add_s_m: 0.017,
            median_rotation_deg: 42.0,
            median_translation_m: f64::INFINITY,
        }
    }

    #[test]
    fn pose_rows_are_named_in_the_tables_units_and_round_trip() {
        let mut r = HeadlineReport::new("train_densefusion");
        r.seconds = 394.0;
        r.pose_row("rrb.iter", &row()).set("nan_figure", f64::NAN);
        assert_eq!(r.get("rrb.iter.add_s_2cm"), Some(60.8));
        assert_eq!(r.get("rrb.iter.instances"), Some(186.0));
        assert!((r.get("rrb.iter.median_add_s_cm").unwrap() - 1.7).abs() < 1e-12);
        assert_eq!(r.figures.len(), 13);
        r.set("Cup/Mug.IoU", 94.5);
        assert_eq!(r.get("cup_mug.iou"), Some(94.5));
        let json = r.to_json();
        assert!(
            json.contains("\"rrb.iter.median_translation_cm\": \"inf\""),
            "{json}"
        );
        assert!(json.contains("\"nan_figure\": null"), "{json}");
        let dir = std::env::temp_dir().join(format!("posekit-headline-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("report.json");
        r.write(&path).unwrap();
        let back = HeadlineReport::read(&path).unwrap();
        assert_eq!(back.example, "train_densefusion");
        assert_eq!(back.get("rrb.iter.add_s_auc"), Some(81.1));
        assert!(back.get("nan_figure").unwrap().is_nan());
        assert_eq!(
            back.get("rrb.iter.median_translation_cm"),
            Some(f64::INFINITY)
        );
        std::fs::write(&path, "{\"example\": 3}").unwrap();
        let e = HeadlineReport::read(&path).unwrap_err().to_string();
        assert!(e.contains("report.json") && e.contains("headline"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
