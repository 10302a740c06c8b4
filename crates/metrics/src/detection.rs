//! Detection average precision at an IoU threshold, PASCAL VOC style
//! (VOC2010+ all-point interpolation; Everingham et al., IJCV 2010):
//!
//! - detections of a class, over all images, are sorted by score;
//! - each is matched to the unmatched ground-truth box of its class and
//!   image with the highest IoU; it is a true positive if that IoU is
//!   greater than the threshold (`ovmax > ovthresh` in the devkit) and the
//!   box was not taken by a higher-scoring detection, else a false positive;
//!   boxes marked `difficult` are neither;
//! - `AP = Σ (r_{i+1} − r_i) · p_interp(r_{i+1})` with the precision
//!   envelope `p_interp(r) = max_{r' ≥ r} p(r')`.

use std::fmt::Write;

use posekit_geometry::boxes::{BBox, Detection};
use serde::{Deserialize, Serialize};

use crate::error::{MetricsError, Result};

/// A ground-truth box.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GroundTruthBox {
    /// The box, pixels.
    pub bbox: BBox,
    /// Class index.
    pub class_id: usize,
    /// Excluded from scoring (VOC "difficult").
    pub difficult: bool,
}

/// Accumulates detections and ground truth image by image.
#[derive(Debug, Clone)]
pub struct DetectionEvaluator {
    iou_threshold: f64,
    num_classes: usize,
    /// Per class: (score, is true positive).
    scored: Vec<Vec<(f64, bool)>>,
    /// Per class: number of non-difficult ground-truth boxes.
    positives: Vec<usize>,
}

impl DetectionEvaluator {
    /// An evaluator over `num_classes` classes at `iou_threshold` in (0, 1).
    pub fn new(num_classes: usize, iou_threshold: f64) -> Result<Self> {
        if !(iou_threshold > 0.0 && iou_threshold < 1.0) {
            return Err(MetricsError::InvalidParameter {
                name: "iou_threshold",
                reason: format!("must be in (0, 1), got {iou_threshold}"),
            });
        }
        Ok(Self {
            iou_threshold,
            num_classes,
            scored: vec![Vec::new(); num_classes],
            positives: vec![0; num_classes],
        })
    }

    /// Adds one image's detections and ground truth. Detections with a
    /// non-finite score or invalid box are rejected with an error, as are
    /// class ids outside `0..num_classes`.
    pub fn update(
        &mut self,
        detections: &[Detection],
        ground_truth: &[GroundTruthBox],
    ) -> Result<()> {
        let c = self.num_classes;
        for (index, d) in detections.iter().enumerate() {
            if d.class_id >= c {
                return Err(MetricsError::LabelOutOfRange {
                    what: "detection class",
                    label: d.class_id,
                    index,
                    num_classes: c,
                });
            }
            if !d.score.is_finite() || !d.bbox.is_valid() {
                return Err(MetricsError::InvalidParameter {
                    name: "detection",
                    reason: format!(
                        "detection {index} has score {} and box {:?}",
                        d.score, d.bbox
                    ),
                });
            }
        }
        for (index, g) in ground_truth.iter().enumerate() {
            if g.class_id >= c {
                return Err(MetricsError::LabelOutOfRange {
                    what: "ground-truth class",
                    label: g.class_id,
                    index,
                    num_classes: c,
                });
            }
        }
        for class in 0..c {
            let gts: Vec<&GroundTruthBox> = ground_truth
                .iter()
                .filter(|g| g.class_id == class)
                .collect();
            self.positives[class] += gts.iter().filter(|g| !g.difficult).count();
            let mut dets: Vec<&Detection> =
                detections.iter().filter(|d| d.class_id == class).collect();
            dets.sort_by(|a, b| b.score.total_cmp(&a.score));
            let mut taken = vec![false; gts.len()];
            for d in dets {
                let best = gts
                    .iter()
                    .enumerate()
                    .map(|(i, g)| (i, g.bbox.iou(&d.bbox)))
                    .max_by(|a, b| a.1.total_cmp(&b.1));
                match best {
                    Some((i, iou)) if iou > self.iou_threshold => {
                        if gts[i].difficult {
                            continue;
                        }
                        let tp = !taken[i];
                        taken[i] = true;
                        self.scored[class].push((d.score, tp));
                    }
                    _ => self.scored[class].push((d.score, false)),
                }
            }
        }
        Ok(())
    }

    /// AP per class (`None` for classes without ground truth) and their mean.
    pub fn compute(&self) -> DetectionReport {
        let per_class: Vec<Option<f64>> = (0..self.num_classes)
            .map(|k| {
                (self.positives[k] > 0)
                    .then(|| average_precision(&self.scored[k], self.positives[k]))
            })
            .collect();
        let defined: Vec<f64> = per_class.iter().flatten().copied().collect();
        DetectionReport {
            iou_threshold: self.iou_threshold,
            mean_ap: (!defined.is_empty())
                .then(|| defined.iter().sum::<f64>() / defined.len() as f64),
            per_class,
        }
    }
}

/// All-point interpolated AP from (score, is-TP) pairs and the number of
/// positives.
pub fn average_precision(scored: &[(f64, bool)], positives: usize) -> f64 {
    if positives == 0 {
        return 0.0;
    }
    let mut sorted = scored.to_vec();
    sorted.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut recall = vec![0.0];
    let mut precision = vec![0.0];
    let (mut tp, mut fp) = (0usize, 0usize);
    for (_, is_tp) in &sorted {
        if *is_tp {
            tp += 1;
        } else {
            fp += 1;
        }
        recall.push(tp as f64 / positives as f64);
        precision.push(tp as f64 / (tp + fp) as f64);
    }
    recall.push(1.0);
    precision.push(0.0);
    for i in (0..precision.len() - 1).rev() {
        precision[i] = precision[i].max(precision[i + 1]);
    }
    (1..recall.len())
        .filter(|&i| recall[i] != recall[i - 1])
        .map(|i| (recall[i] - recall[i - 1]) * precision[i])
        .sum()
}

/// Detection AP per class and mAP, fractions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionReport {
    /// The IoU threshold.
    pub iou_threshold: f64,
    /// AP per class (`None` without ground truth).
    pub per_class: Vec<Option<f64>>,
    /// Mean over classes with ground truth.
    pub mean_ap: Option<f64>,
}

impl DetectionReport {
    /// A Markdown table in percent.
    pub fn to_markdown(&self) -> String {
        let pct = |v: Option<f64>| v.map_or("—".to_string(), |x| format!("{:.2}", 100.0 * x));
        let mut s = format!("| class | AP@{} |\n|---|---:|\n", self.iou_threshold);
        for (k, ap) in self.per_class.iter().enumerate() {
            let _ = writeln!(s, "| {k} | {} |", pct(*ap));
        }
        let _ = writeln!(s, "| **mAP** | {} |", pct(self.mean_ap));
        s
    }

    /// Pretty-printed JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn b(x: f64) -> BBox {
        BBox::new(x, 0.0, x + 10.0, 10.0).unwrap()
    }

    #[test]
    fn hand_computed_ap() {
        // Ranked: TP, FP, TP with 3 positives.
        // recall:    1/3, 1/3, 2/3   precision: 1, 1/2, 2/3
        // envelope:  1,   2/3, 2/3
        // AP = 1/3·1 + (2/3 − 1/3)·2/3 = 1/3 + 2/9 = 5/9.
        let ap = average_precision(&[(0.9, true), (0.8, false), (0.7, true)], 3);
        assert!((ap - 5.0 / 9.0).abs() < 1e-15, "{ap}");
        assert_eq!(average_precision(&[(0.5, true)], 1), 1.0);
        assert_eq!(average_precision(&[], 2), 0.0);
    }

    #[test]
    fn matching_duplicates_and_difficult_boxes() {
        let mut ev = DetectionEvaluator::new(2, 0.5).unwrap();
        let gt = [
            GroundTruthBox {
                bbox: b(0.0),
                class_id: 0,
                difficult: false,
            },
            GroundTruthBox {
                bbox: b(100.0),
                class_id: 0,
                difficult: false,
            },
            GroundTruthBox {
                bbox: b(200.0),
                class_id: 0,
                difficult: true,
            },
        ];
        let det = |x: f64, score: f64| Detection {
            bbox: b(x),
            score,
            class_id: 0,
        };
        // 0.9 matches gt 0; 0.8 duplicates it (FP); 0.7 on the difficult box
        // is ignored; 0.6 matches gt 1 at IoU 9/11 > 0.5.
        ev.update(
            &[
                det(0.0, 0.9),
                det(0.5, 0.8),
                det(200.0, 0.7),
                det(101.0, 0.6),
            ],
            &gt,
        )
        .unwrap();
        let r = ev.compute();
        // Ranked TP, FP, TP over 2 positives: recall 1/2, 1/2, 1; precision 1, 1/2, 2/3.
        // AP = 1/2·1 + 1/2·2/3 = 5/6.
        assert!((r.per_class[0].unwrap() - 5.0 / 6.0).abs() < 1e-15);
        assert_eq!(r.per_class[1], None);
        assert!((r.mean_ap.unwrap() - 5.0 / 6.0).abs() < 1e-15);
        assert!(
            ev.update(
                &[Detection {
                    class_id: 7,
                    ..det(0.0, 0.1)
                }],
                &[]
            )
            .is_err()
        );
        assert!(ev.update(&[det(0.0, f64::NAN)], &[]).is_err());
        assert!(DetectionEvaluator::new(2, 1.5).is_err());
    }
}
