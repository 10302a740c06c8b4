//! From head outputs to detections, as torchvision's
//! `SSD.postprocess_detections`: softmax over the classes, boxes decoded
//! against the priors and clipped to the image, then per class the scores
//! above `score_threshold`, at most `topk_candidates` of them, and a
//! class-aware NMS over all classes keeping the best `max_detections`.
//! A pure function outside `forward`.

use posekit_geometry::boxes::{BBox, Detection, nms};

use posekit_nn::ConfigError;

use super::{BoxCoder, DefaultBoxes, SsdError};

/// Settings of [`postprocess`]. Defaults are torchvision's (\[EXT\]; the
/// paper gives none, the UAV-system paper).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PostprocessConfig {
    /// Class scores at or below this are dropped. \[EXT\] 0.01.
    pub score_threshold: f64,
    /// NMS IoU threshold (a box is suppressed above it). \[EXT\] 0.45.
    pub nms_threshold: f64,
    /// Candidates kept per class before the NMS. \[EXT\] 400.
    pub topk_candidates: usize,
    /// Detections kept per image. \[EXT\] 200.
    pub max_detections: usize,
}

impl Default for PostprocessConfig {
    fn default() -> Self {
        Self {
            score_threshold: 0.01,
            nms_threshold: 0.45,
            topk_candidates: 400,
            max_detections: 200,
        }
    }
}

impl PostprocessConfig {
    /// Checks the value ranges.
    ///
    /// # Errors
    /// A threshold outside its range or a zero count, naming the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if !(self.score_threshold.is_finite() && (0.0..1.0).contains(&self.score_threshold)) {
            return Err(ConfigError::new(
                "score_threshold",
                format!("{} must be in [0, 1)", self.score_threshold),
            ));
        }
        if !(self.nms_threshold.is_finite() && (0.0..=1.0).contains(&self.nms_threshold)) {
            return Err(ConfigError::new(
                "nms_threshold",
                format!("{} must be in [0, 1]", self.nms_threshold),
            ));
        }
        if self.topk_candidates == 0 || self.max_detections == 0 {
            return Err(ConfigError::new(
                "topk_candidates",
                "topk_candidates and max_detections must be positive",
            ));
        }
        Ok(())
    }
}

/// Detections of one image from its head outputs: `offsets` `[P, 4]` and
/// `logits` `[P, C]` (row-major, background at class 0) against `priors`,
/// for an image of `priors.image_size`. Boxes in that image's pixels;
/// `class_id` is the class index (1 … C − 1), highest score first.
///
/// # Errors
/// Slices whose lengths do not fit `P` priors and `C ≥ 2` classes.
pub fn postprocess(
    offsets: &[f32],
    logits: &[f32],
    num_classes: usize,
    priors: &DefaultBoxes,
    coder: &BoxCoder,
    config: &PostprocessConfig,
) -> Result<Vec<Detection>, SsdError> {
    let p = priors.len();
    if num_classes < 2 || offsets.len() != p * 4 || logits.len() != p * num_classes {
        return Err(SsdError::Shape(format!(
            "{} offsets and {} logits do not fit {p} priors × 4 and × {num_classes} classes",
            offsets.len(),
            logits.len()
        )));
    }
    let [h, w] = priors.image_size;
    let (w, h) = (w as f64, h as f64);
    let boxes: Vec<BBox> = priors
        .boxes
        .iter()
        .enumerate()
        .map(|(a, prior)| {
            let o = &offsets[a * 4..a * 4 + 4];
            let b = coder.decode([o[0], o[1], o[2], o[3]].map(f64::from), prior);
            if b.is_valid() { b.clip(w, h) } else { b }
        })
        .collect();
    // Softmax per prior (max-subtracted).
    let mut scores = vec![0f64; p * num_classes];
    for a in 0..p {
        let row = &logits[a * num_classes..(a + 1) * num_classes];
        let m = row.iter().fold(f32::NEG_INFINITY, |m, &v| m.max(v)) as f64;
        let mut sum = 0.0;
        for (c, &v) in row.iter().enumerate() {
            let e = (v as f64 - m).exp();
            scores[a * num_classes + c] = e;
            sum += e;
        }
        for s in &mut scores[a * num_classes..(a + 1) * num_classes] {
            *s /= sum;
        }
    }
    let mut candidates: Vec<Detection> = Vec::new();
    for class in 1..num_classes {
        let mut of_class: Vec<(usize, f64)> = (0..p)
            .map(|a| (a, scores[a * num_classes + class]))
            .filter(|&(_, s)| s > config.score_threshold)
            .collect();
        of_class.sort_by(|x, y| y.1.total_cmp(&x.1));
        of_class.truncate(config.topk_candidates);
        candidates.extend(of_class.into_iter().map(|(a, score)| Detection {
            bbox: boxes[a],
            score,
            class_id: class,
        }));
    }
    let mut kept = nms(&candidates, config.nms_threshold, true);
    kept.truncate(config.max_detections);
    Ok(kept.into_iter().map(|i| candidates[i]).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn priors() -> DefaultBoxes {
        let b = |x: f64| BBox::new(x, 0.0, x + 10.0, 10.0).unwrap();
        DefaultBoxes {
            boxes: vec![b(0.0), b(2.0), b(50.0)],
            image_size: [100, 56],
            per_map: vec![3],
        }
    }

    #[test]
    fn hand_table() {
        // Three priors, classes {background, A, B}, zero offsets (boxes =
        // priors). Prior 0: logits (0, ln 8, 0) → A 0.8; prior 1: (0, ln 3,
        // 0) → A 0.6, overlaps prior 0 by IoU 80/120 = 0.667 > 0.45 and is
        // suppressed; prior 2: (0, 0, ln 18) → B 0.9, its box [50, 60]
        // clipped to the 56-px image.
        let l8 = 8f32.ln();
        let l3 = 3f32.ln();
        let l18 = 18f32.ln();
        let logits = [0.0, l8, 0.0, 0.0, l3, 0.0, 0.0, 0.0, l18];
        let d = postprocess(
            &[0.0; 12],
            &logits,
            3,
            &priors(),
            &BoxCoder::default(),
            &PostprocessConfig::default(),
        )
        .unwrap();
        let got: Vec<(usize, f64, [f64; 4])> = d
            .iter()
            .map(|d| (d.class_id, d.score, d.bbox.to_array()))
            .collect();
        // Candidates by score: B·P2 0.9, A·P0 0.8, A·P1 0.6 (suppressed by
        // A·P0), B·P1 0.2, B·P0 0.1 (suppressed by B·P1, IoU 0.667), A·P2
        // 0.05. Class B at P1 does not suppress class A: the NMS is per class.
        assert_eq!(got.len(), 4, "{got:?}");
        let want = [
            (2, 0.9, [50.0, 0.0, 56.0, 10.0]),
            (1, 0.8, [0.0, 0.0, 10.0, 10.0]),
            (2, 0.2, [2.0, 0.0, 12.0, 10.0]),
            (1, 0.05, [50.0, 0.0, 56.0, 10.0]),
        ];
        for (g, w) in got.iter().zip(want) {
            assert_eq!(g.0, w.0, "{got:?}");
            assert!((g.1 - w.1).abs() < 1e-6, "{got:?}");
            for (a, b) in g.2.iter().zip(w.2) {
                assert!((a - b).abs() < 1e-5, "{got:?}");
            }
        }
        // Fewer kept when asked; a wrong length is an error.
        let top1 = PostprocessConfig {
            max_detections: 1,
            ..PostprocessConfig::default()
        };
        let d = postprocess(
            &[0.0; 12],
            &logits,
            3,
            &priors(),
            &BoxCoder::default(),
            &top1,
        );
        assert_eq!(d.unwrap().len(), 1);
        let e = postprocess(
            &[0.0; 8],
            &logits,
            3,
            &priors(),
            &BoxCoder::default(),
            &PostprocessConfig::default(),
        );
        assert!(matches!(e, Err(SsdError::Shape(_))));
    }
}
