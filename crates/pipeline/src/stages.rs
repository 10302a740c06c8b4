//! The UAV vision system's stage switching (the UAV-system paper):
//! which stage runs on the next frame, from the measured distance
//! to the target and whether the current stage found it.
//!
//! \[PAPER\]: detection (SSD on tiles of the whole frame) while the target is
//! "usually greater than 3 m" away, tracking (SSD in a crop around the last
//! box) "from 1 to 3 m", segmentation, classification and pose "within
//! 1 m"; the RGB-D camera measures the distance. \[VAGUE\]: how the stages
//! hand over. posekit's rules, each threshold a field of [`StageRules`]:
//!
//! - **Detect → Track** when a detection of the target is closer than
//!   `track_within_m` (the detection that triggers it is the one to start
//!   the track from).
//! - **Track → Segment** when the tracked box is closer than
//!   `segment_within_m`.
//! - **Back outwards** only once the distance exceeds the threshold by
//!   `hysteresis_m` (Segment → Track beyond `segment_within_m +
//!   hysteresis_m`, Track → Detect beyond `track_within_m + hysteresis_m`),
//!   so range noise at a threshold does not make the stages flicker.
//! - **Lost target**: `lost_after` frames in a row without the target
//!   (no tracked box, or no segmented pixel of its class) fall back one
//!   stage (Segment → Track around the last box, Track → Detect on the whole
//!   frame). A frame without a distance reading (no valid depth in the box)
//!   keeps the stage.

use posekit_models::ConfigError;
use serde::{Deserialize, Serialize};

use crate::error::Result;

/// A stage of the pipeline.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PipelineStage {
    /// Tiled detection over the whole frame.
    Detect,
    /// Detection in a crop around the last box.
    Track,
    /// Segmentation, look-alike classification and pose estimation.
    Segment,
}

/// The distances and counts that switch stages.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StageRules {
    /// Tracking starts closer than this, metres. \[PAPER\] 3 m.
    pub track_within_m: f64,
    /// Segmentation starts closer than this, metres. \[PAPER\] 1 m.
    pub segment_within_m: f64,
    /// How far past a threshold the target must go before the pipeline
    /// steps back outwards, metres. \[VAGUE\]; posekit: 0.15 m.
    pub hysteresis_m: f64,
    /// Frames in a row without the target before stepping back one stage.
    /// \[VAGUE\]; posekit: 2.
    pub lost_after: usize,
}

impl Default for StageRules {
    fn default() -> Self {
        Self {
            track_within_m: 3.0,
            segment_within_m: 1.0,
            hysteresis_m: 0.15,
            lost_after: 2,
        }
    }
}

impl StageRules {
    /// Checks the value ranges.
    pub fn validate(&self) -> std::result::Result<(), ConfigError> {
        if !(self.segment_within_m.is_finite()
            && self.track_within_m.is_finite()
            && 0.0 < self.segment_within_m
            && self.segment_within_m < self.track_within_m)
        {
            return Err(ConfigError::new(
                "stages.segment_within_m",
                format!(
                    "need 0 < segment_within_m ({}) < track_within_m ({})",
                    self.segment_within_m, self.track_within_m
                ),
            ));
        }
        if !(self.hysteresis_m.is_finite() && self.hysteresis_m >= 0.0) {
            return Err(ConfigError::new(
                "stages.hysteresis_m",
                format!("{} must be ≥ 0", self.hysteresis_m),
            ));
        }
        if self.lost_after == 0 {
            return Err(ConfigError::new("stages.lost_after", "must be at least 1"));
        }
        Ok(())
    }
}

/// What the stage that ran found on a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StageObservation {
    /// The target was found (a detection, a tracked box, segmented pixels).
    pub found: bool,
    /// The measured distance to the target, metres (`None`: no reading).
    pub distance_m: Option<f64>,
}

/// Why the stage changed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwitchReason {
    /// The target came closer than the next stage's threshold.
    Closer,
    /// The target went farther than the threshold plus the hysteresis.
    Farther,
    /// The target was missing for `lost_after` frames.
    Lost,
}

/// A change of stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct StageSwitch {
    /// The stage before.
    pub from: PipelineStage,
    /// The stage for the next frame.
    pub to: PipelineStage,
    /// Why.
    pub reason: SwitchReason,
}

/// The stage state machine.
#[derive(Debug, Clone, PartialEq)]
pub struct StageMachine {
    rules: StageRules,
    stage: PipelineStage,
    misses: usize,
}

impl StageMachine {
    /// A machine in [`PipelineStage::Detect`].
    pub fn new(rules: StageRules) -> Result<Self> {
        rules.validate()?;
        Ok(Self {
            rules,
            stage: PipelineStage::Detect,
            misses: 0,
        })
    }

    /// The stage that runs on the next frame.
    pub fn stage(&self) -> PipelineStage {
        self.stage
    }

    /// Frames in a row the current stage has missed the target.
    pub fn misses(&self) -> usize {
        self.misses
    }

    /// Takes what the current stage found on a frame and chooses the stage
    /// for the next one; returns the switch, if any.
    pub fn observe(&mut self, obs: StageObservation) -> Option<StageSwitch> {
        use PipelineStage::{Detect, Segment, Track};
        let r = self.rules;
        let d = obs.distance_m.filter(|d| d.is_finite() && *d > 0.0);
        let next = if !obs.found {
            self.misses += 1;
            match self.stage {
                Detect => None,
                Track if self.misses >= r.lost_after => Some((Detect, SwitchReason::Lost)),
                Segment if self.misses >= r.lost_after => Some((Track, SwitchReason::Lost)),
                _ => None,
            }
        } else {
            self.misses = 0;
            match (self.stage, d) {
                (_, None) => None,
                // A detection starts the track even when it is already
                // within the segmentation distance: segmentation needs the
                // tracked box, and starts on the track's next frame.
                (Detect, Some(d)) if d < r.track_within_m => Some((Track, SwitchReason::Closer)),
                (Track, Some(d)) if d < r.segment_within_m => Some((Segment, SwitchReason::Closer)),
                (Track, Some(d)) if d > r.track_within_m + r.hysteresis_m => {
                    Some((Detect, SwitchReason::Farther))
                }
                (Segment, Some(d)) if d > r.segment_within_m + r.hysteresis_m => {
                    Some((Track, SwitchReason::Farther))
                }
                _ => None,
            }
        };
        let (to, reason) = next?;
        let switch = StageSwitch {
            from: self.stage,
            to,
            reason,
        };
        self.stage = to;
        self.misses = 0;
        Some(switch)
    }
}

#[cfg(test)]
mod tests {
    use super::PipelineStage::{Detect, Segment, Track};
    use super::*;

    fn seen(d: f64) -> StageObservation {
        StageObservation {
            found: true,
            distance_m: Some(d),
        }
    }

    const MISSED: StageObservation = StageObservation {
        found: false,
        distance_m: None,
    };

    /// The stages after each observation.
    fn run(obs: &[StageObservation]) -> Vec<PipelineStage> {
        let mut m = StageMachine::new(StageRules::default()).unwrap();
        obs.iter()
            .map(|&o| {
                m.observe(o);
                m.stage()
            })
            .collect()
    }

    #[test]
    fn an_approach_switches_at_the_papers_distances() {
        let d = [6.0, 4.0, 3.1, 2.9, 2.0, 1.05, 0.95, 0.6];
        let obs: Vec<_> = d.iter().map(|&d| seen(d)).collect();
        assert_eq!(
            run(&obs),
            [
                Detect, Detect, Detect, Track, Track, Track, Segment, Segment
            ]
        );
    }

    #[test]
    fn hysteresis_keeps_the_stage_near_a_threshold() {
        // Into segmentation at 0.95 m; range noise up to 1.1 m keeps it
        // there; only beyond 1.15 m does the pipeline step back.
        let obs: Vec<_> = [2.0, 0.95, 1.05, 1.1, 0.98, 1.2, 1.1]
            .iter()
            .map(|&d| seen(d))
            .collect();
        assert_eq!(
            run(&obs),
            [Track, Segment, Segment, Segment, Segment, Track, Track]
        );
        let mut m = StageMachine::new(StageRules::default()).unwrap();
        m.observe(seen(2.0));
        assert_eq!(
            m.observe(seen(3.2)),
            Some(StageSwitch {
                from: Track,
                to: Detect,
                reason: SwitchReason::Farther
            })
        );
    }

    #[test]
    fn a_lost_target_steps_back_one_stage_after_lost_after_frames() {
        // Segment, then two misses → Track; two more → Detect. A single
        // miss between finds is forgiven.
        let obs = [
            seen(2.0),
            seen(0.8),
            MISSED,
            seen(0.8),
            MISSED,
            MISSED,
            MISSED,
            MISSED,
        ];
        assert_eq!(
            run(&obs),
            [
                Track, Segment, Segment, Segment, Segment, Track, Track, Detect
            ]
        );
        // The detector never loses anything: it keeps searching.
        assert_eq!(run(&[MISSED; 5]), [Detect; 5]);
    }

    #[test]
    fn no_distance_reading_keeps_the_stage() {
        let none = StageObservation {
            found: true,
            distance_m: None,
        };
        let nan = StageObservation {
            found: true,
            distance_m: Some(f64::NAN),
        };
        assert_eq!(
            run(&[seen(2.0), none, nan, seen(0.9)]),
            [Track, Track, Track, Segment]
        );
    }

    #[test]
    fn rules_are_checked() {
        let e = |r: StageRules| StageMachine::new(r).unwrap_err().to_string();
        let bad = StageRules {
            segment_within_m: 3.0,
            ..StageRules::default()
        };
        assert!(e(bad).contains("stages.segment_within_m"));
        let bad = StageRules {
            hysteresis_m: -0.1,
            ..StageRules::default()
        };
        assert!(e(bad).contains("stages.hysteresis_m"));
        let bad = StageRules {
            lost_after: 0,
            ..StageRules::default()
        };
        assert!(e(bad).contains("stages.lost_after"));
    }
}
