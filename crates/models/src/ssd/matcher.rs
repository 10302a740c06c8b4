//! Matching ground-truth boxes to default boxes, as SSD and torchvision's
//! `SSDMatcher`: a prior takes the ground truth it overlaps most when that
//! IoU is at least the threshold, and then every ground truth takes its own
//! best prior whatever the IoU (so no object goes unmatched; when two
//! objects share a best prior, the later one keeps it).

use posekit_geometry::boxes::BBox;

use super::{BoxCoder, DefaultBoxes, SsdError};

/// Settings of [`match_priors`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MatchConfig {
    /// A prior matches a ground truth at IoU ≥ this. \[BACKGROUND\] SSD: 0.5.
    pub iou_threshold: f64,
    /// Every ground truth keeps its best prior. \[BACKGROUND\] SSD: on.
    pub best_prior_per_target: bool,
}

impl Default for MatchConfig {
    fn default() -> Self {
        Self {
            iou_threshold: 0.5,
            best_prior_per_target: true,
        }
    }
}

/// Training targets of one image.
#[derive(Debug, Clone, PartialEq)]
pub struct SsdTargets {
    /// Class of each prior: 0 background, else the matched box's class.
    pub labels: Vec<i64>,
    /// Encoded offsets of each prior's matched box (zero for background).
    pub offsets: Vec<[f32; 4]>,
    /// The ground truth each prior matched.
    pub matched: Vec<Option<usize>>,
}

impl SsdTargets {
    /// Priors matched to an object.
    pub fn positives(&self) -> usize {
        self.labels.iter().filter(|&&l| l > 0).count()
    }
}

/// Matches `targets` (box in pixels, class ≥ 1) to `priors`.
///
/// # Errors
/// A target whose box is not finite or has no area, or whose class is 0
/// (the background); the error gives its index.
pub fn match_priors(
    priors: &DefaultBoxes,
    targets: &[(BBox, usize)],
    config: &MatchConfig,
    coder: &BoxCoder,
) -> Result<SsdTargets, SsdError> {
    for (i, (b, class)) in targets.iter().enumerate() {
        if !b.is_valid() || b.area() <= 0.0 {
            return Err(SsdError::Target {
                index: i,
                reason: format!("box {:?} is not finite with a positive area", b.to_array()),
            });
        }
        if *class == 0 {
            return Err(SsdError::Target {
                index: i,
                reason: "class 0 is the background".into(),
            });
        }
    }
    let p = priors.len();
    let mut matched: Vec<Option<usize>> = vec![None; p];
    let mut best_iou = vec![f64::NEG_INFINITY; p];
    let mut best_prior = vec![(0usize, f64::NEG_INFINITY); targets.len()];
    for (g, (b, _)) in targets.iter().enumerate() {
        for (a, prior) in priors.boxes.iter().enumerate() {
            let iou = b.iou(prior);
            // Strictly greater: the first maximum wins, as torch's argmax.
            if iou > best_iou[a] {
                best_iou[a] = iou;
                matched[a] = Some(g);
            }
            if iou > best_prior[g].1 {
                best_prior[g] = (a, iou);
            }
        }
    }
    for (a, m) in matched.iter_mut().enumerate() {
        if best_iou[a] < config.iou_threshold {
            *m = None;
        }
    }
    if config.best_prior_per_target {
        for (g, &(a, _)) in best_prior.iter().enumerate() {
            matched[a] = Some(g);
        }
    }
    let mut labels = vec![0i64; p];
    let mut offsets = vec![[0f32; 4]; p];
    for (a, m) in matched.iter().enumerate() {
        if let Some(g) = *m {
            let (b, class) = &targets[g];
            labels[a] = *class as i64;
            offsets[a] = coder.encode(b, &priors.boxes[a]).map(|v| v as f32);
        }
    }
    Ok(SsdTargets {
        labels,
        offsets,
        matched,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn bx(x1: f64, y1: f64, x2: f64, y2: f64) -> BBox {
        BBox::new(x1, y1, x2, y2).unwrap()
    }

    /// Four priors: two squares side by side, one over both, one far away.
    fn priors() -> DefaultBoxes {
        DefaultBoxes {
            boxes: vec![
                bx(0.0, 0.0, 10.0, 10.0),
                bx(10.0, 0.0, 20.0, 10.0),
                bx(0.0, 0.0, 20.0, 10.0),
                bx(100.0, 100.0, 110.0, 110.0),
            ],
            image_size: [200, 200],
            per_map: vec![4],
        }
    }

    #[test]
    fn hand_table() {
        // Target A = [0, 0, 12, 10]: IoU 100/120 = 0.833 with prior 0,
        // 20/120 = 0.167 with prior 1, 120/200 = 0.6 with prior 2.
        // Target B = [104, 104, 106, 106] (4 px²): IoU 4/100 = 0.04 with
        // prior 3 only — below 0.5, matched as its best prior.
        let t = vec![
            (bx(0.0, 0.0, 12.0, 10.0), 1),
            (bx(104.0, 104.0, 106.0, 106.0), 2),
        ];
        let m = match_priors(&priors(), &t, &MatchConfig::default(), &BoxCoder::default()).unwrap();
        assert_eq!(m.matched, [Some(0), None, Some(0), Some(1)]);
        assert_eq!(m.labels, [1, 0, 1, 2]);
        assert_eq!(m.positives(), 3);
        // Prior 0 centre (5, 5), 10 × 10; A centre (6, 5), 12 × 10:
        // (1/10)/0.1 = 1, 0, ln 1.2/0.2 = 0.9116, 0.
        let want = [1.0, 0.0, (1.2f64).ln() / 0.2, 0.0];
        for (g, w) in m.offsets[0].iter().zip(want) {
            assert!((*g as f64 - w).abs() < 1e-6, "{:?}", m.offsets[0]);
        }
        assert_eq!(m.offsets[1], [0.0; 4]);
        // Without the best-prior rule B is lost.
        let strict = MatchConfig {
            best_prior_per_target: false,
            ..MatchConfig::default()
        };
        let m = match_priors(&priors(), &t, &strict, &BoxCoder::default()).unwrap();
        assert_eq!(m.matched, [Some(0), None, Some(0), None]);
    }

    #[test]
    fn a_prior_takes_the_object_it_overlaps_most() {
        // A = [0, 0, 11, 10] (IoU 0.909 with prior 0, 0.55 with prior 2);
        // B = [0, 0, 20, 10] equals prior 2 (IoU 1) and overlaps prior 0 by 0.5.
        let t = vec![(bx(0.0, 0.0, 11.0, 10.0), 1), (bx(0.0, 0.0, 20.0, 10.0), 3)];
        let m = match_priors(&priors(), &t, &MatchConfig::default(), &BoxCoder::default()).unwrap();
        assert_eq!(m.matched, [Some(0), Some(1), Some(1), None]);
        assert_eq!(m.labels, [1, 3, 3, 0]);
    }

    #[test]
    fn degenerate_targets_are_errors() {
        let c = (MatchConfig::default(), BoxCoder::default());
        let flat = vec![(bx(1.0, 1.0, 1.0, 5.0), 1)];
        let e = match_priors(&priors(), &flat, &c.0, &c.1).unwrap_err();
        assert!(e.to_string().contains("target 0"), "{e}");
        let bg = vec![(bx(1.0, 1.0, 4.0, 5.0), 1), (bx(1.0, 1.0, 4.0, 5.0), 0)];
        let e = match_priors(&priors(), &bg, &c.0, &c.1).unwrap_err();
        assert!(e.to_string().contains("target 1: class 0"), "{e}");
        let nan = vec![(
            BBox {
                x1: f64::NAN,
                y1: 0.0,
                x2: 1.0,
                y2: 1.0,
            },
            1,
        )];
        assert!(match_priors(&priors(), &nan, &c.0, &c.1).is_err());
        // No targets: all background.
        let m = match_priors(&priors(), &[], &c.0, &c.1).unwrap();
        assert_eq!(m.positives(), 0);
    }
}
