//! SSD's box coder: centre-size offsets of a box against its prior, scaled
//! by the variances (torchvision's `BoxCoder` with weights 10, 10, 5, 5).
//!
//! For a prior of centre `(px, py)` and size `(pw, ph)` and a box of centre
//! `(gx, gy)` and size `(gw, gh)`:
//! `t = ((gx − px) / pw / σc, (gy − py) / ph / σc, ln(gw / pw) / σs, ln(gh / ph) / σs)`.

use posekit_geometry::boxes::BBox;

/// Encoder/decoder of box offsets.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxCoder {
    /// Variance of the centre offsets. \[BACKGROUND\] SSD: 0.1.
    pub center_variance: f64,
    /// Variance of the log-size offsets. \[BACKGROUND\] SSD: 0.2.
    pub size_variance: f64,
    /// Decoded log-size offsets are clamped to this (torchvision:
    /// `ln(1000 / 16)`), so a wild prediction cannot overflow `exp`.
    pub max_log_scale: f64,
}

impl Default for BoxCoder {
    fn default() -> Self {
        Self {
            center_variance: 0.1,
            size_variance: 0.2,
            max_log_scale: (1000.0f64 / 16.0).ln(),
        }
    }
}

fn center_size(b: &BBox) -> [f64; 4] {
    let (w, h) = (b.x2 - b.x1, b.y2 - b.y1);
    [b.x1 + 0.5 * w, b.y1 + 0.5 * h, w, h]
}

impl BoxCoder {
    /// Offsets of `target` against `prior`. Both need a positive area
    /// (the matcher checks the targets; priors always have one).
    pub fn encode(&self, target: &BBox, prior: &BBox) -> [f64; 4] {
        let [gx, gy, gw, gh] = center_size(target);
        let [px, py, pw, ph] = center_size(prior);
        [
            (gx - px) / pw / self.center_variance,
            (gy - py) / ph / self.center_variance,
            (gw / pw).ln() / self.size_variance,
            (gh / ph).ln() / self.size_variance,
        ]
    }

    /// The box that offsets `t` give against `prior`. Non-finite offsets
    /// give a non-finite box, which [`BBox::is_valid`] rejects.
    pub fn decode(&self, t: [f64; 4], prior: &BBox) -> BBox {
        let [px, py, pw, ph] = center_size(prior);
        let cx = t[0] * self.center_variance * pw + px;
        let cy = t[1] * self.center_variance * ph + py;
        let w = (t[2] * self.size_variance).min(self.max_log_scale).exp() * pw;
        let h = (t[3] * self.size_variance).min(self.max_log_scale).exp() * ph;
        BBox {
            x1: cx - 0.5 * w,
            y1: cy - 0.5 * h,
            x2: cx + 0.5 * w,
            y2: cy + 0.5 * h,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_table() {
        let c = BoxCoder::default();
        // Prior centre (50, 50), 20 × 40; target centre (54, 40), 40 × 20.
        let prior = BBox::new(40.0, 30.0, 60.0, 70.0).unwrap();
        let target = BBox::new(34.0, 30.0, 74.0, 50.0).unwrap();
        let t = c.encode(&target, &prior);
        // (54 − 50)/20/0.1 = 2; (40 − 50)/40/0.1 = −2.5; ln 2/0.2 = 3.4657;
        // ln ½/0.2 = −3.4657.
        let want = [2.0, -2.5, 2f64.ln() / 0.2, -(2f64.ln()) / 0.2];
        for (g, w) in t.iter().zip(want) {
            assert!((g - w).abs() < 1e-12, "{t:?}");
        }
        let back = c.decode(t, &prior);
        for (g, w) in back.to_array().iter().zip(target.to_array()) {
            assert!((g - w).abs() < 1e-9);
        }
    }

    #[test]
    fn decode_clamps_the_scale_and_passes_nan_on() {
        let c = BoxCoder::default();
        let prior = BBox::new(0.0, 0.0, 16.0, 16.0).unwrap();
        let huge = c.decode([0.0, 0.0, 1e6, 1e6], &prior);
        // exp(ln(1000/16)) · 16 = 1000 px.
        assert!((huge.width() - 1000.0).abs() < 1e-9);
        assert!(!c.decode([f64::NAN, 0.0, 0.0, 0.0], &prior).is_valid());
    }
}
