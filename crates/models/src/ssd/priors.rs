//! SSD's default boxes ("priors"), as torchvision's `DefaultBoxGenerator`.
//!
//! On map `k` of size `h × w` with scale `s_k` (and the next scale
//! `s_{k+1}`), each cell `(i, j)` carries, centred at
//! `((j + ½) / f_k, (i + ½) / f_k)` with `f_k = image / step_k`, the boxes
//! `s_k × s_k`, `√(s_k s_{k+1})` square, and for each aspect ratio `a`
//! `s_k√a × s_k/√a` and its transpose; widths and heights are clipped to
//! the image (`clip`). Order: map, row, column, box, the order of the head
//! outputs.

use burn::config::Config;
use posekit_geometry::boxes::BBox;

use super::SsdError;
use posekit_nn::config::{ConfigError, ensure};

/// Shapes of the default boxes. [`DefaultBoxConfig::ssd300`] is
/// torchvision's `ssd300_vgg16`.
#[derive(Config, Debug, PartialEq)]
pub struct DefaultBoxConfig {
    /// Aspect ratios per map besides 1 (each adds two boxes per cell).
    pub aspect_ratios: Vec<Vec<f64>>,
    /// Box scales relative to the image, one per map plus one (the last
    /// only enters the second square box of the last map).
    pub scales: Vec<f64>,
    /// Pixel step of each map's cells; `None` = the image over the map size.
    pub steps: Option<Vec<f64>>,
    /// Clip the boxes' width and height to the image.
    #[config(default = true)]
    pub clip: bool,
}

impl DefaultBoxConfig {
    /// torchvision's SSD300: ratios `[2], [2, 3], [2, 3], [2, 3], [2], [2]`,
    /// scales 0.07, 0.15, 0.33, 0.51, 0.69, 0.87, 1.05 and steps 8, 16, 32,
    /// 64, 100, 300 (\[EXT\]; the SSD paper spaces 0.2 … 0.9 evenly, and
    /// Caffe's SSD300 starts at 0.1).
    pub fn ssd300() -> Self {
        Self::new(
            vec![
                vec![2.0],
                vec![2.0, 3.0],
                vec![2.0, 3.0],
                vec![2.0, 3.0],
                vec![2.0],
                vec![2.0],
            ],
            vec![0.07, 0.15, 0.33, 0.51, 0.69, 0.87, 1.05],
        )
        .with_steps(Some(vec![8.0, 16.0, 32.0, 64.0, 100.0, 300.0]))
    }

    /// Default boxes per cell of each map: `2 + 2 · ratios`.
    pub fn boxes_per_cell(&self) -> Vec<usize> {
        self.aspect_ratios.iter().map(|r| 2 + 2 * r.len()).collect()
    }

    /// Checks the configuration.
    ///
    /// # Errors
    /// On scales that are not one more than the maps, non-positive scales,
    /// ratios or steps, or steps for another number of maps.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let maps = self.aspect_ratios.len();
        ensure(
            self.scales.len() == maps + 1,
            "scales",
            "one scale per map plus one is needed",
        )?;
        ensure(
            self.scales.iter().all(|s| s.is_finite() && *s > 0.0),
            "scales",
            "scales must be positive",
        )?;
        ensure(
            self.aspect_ratios
                .iter()
                .flatten()
                .all(|r| r.is_finite() && *r > 0.0),
            "aspect_ratios",
            "aspect ratios must be positive",
        )?;
        if let Some(steps) = &self.steps {
            ensure(steps.len() == maps, "steps", "one step per map")?;
            ensure(
                steps.iter().all(|s| s.is_finite() && *s > 0.0),
                "steps",
                "steps must be positive",
            )?;
        }
        Ok(())
    }

    /// Relative `(width, height)` of each map's boxes, in output order.
    pub fn wh_pairs(&self) -> Vec<Vec<(f64, f64)>> {
        (0..self.aspect_ratios.len())
            .map(|k| {
                let s = self.scales[k];
                let s_prime = (s * self.scales[k + 1]).sqrt();
                let mut pairs = vec![(s, s), (s_prime, s_prime)];
                for &ar in &self.aspect_ratios[k] {
                    let q = ar.sqrt();
                    pairs.push((s * q, s / q));
                    pairs.push((s / q, s * q));
                }
                if self.clip {
                    for p in &mut pairs {
                        *p = (p.0.clamp(0.0, 1.0), p.1.clamp(0.0, 1.0));
                    }
                }
                pairs
            })
            .collect()
    }
}

/// The default boxes of one input size, in pixels (`[x1, y1, x2, y2]`,
/// not clipped to the image, as torchvision).
#[derive(Debug, Clone, PartialEq)]
pub struct DefaultBoxes {
    /// The boxes in head-output order.
    pub boxes: Vec<BBox>,
    /// `[height, width]` of the image they are for.
    pub image_size: [usize; 2],
    /// Boxes per map.
    pub per_map: Vec<usize>,
}

impl DefaultBoxes {
    /// The default boxes for an `image_size = [height, width]` input whose
    /// maps have `feature_sizes` (`[height, width]` each, from
    /// [`super::SsdOutput::feature_sizes`]).
    pub fn generate(
        config: &DefaultBoxConfig,
        image_size: [usize; 2],
        feature_sizes: &[[usize; 2]],
    ) -> Result<Self, SsdError> {
        config
            .validate()
            .map_err(|e| SsdError::Config(e.to_string()))?;
        if feature_sizes.len() != config.aspect_ratios.len() {
            return Err(SsdError::Config(format!(
                "{} feature maps but default boxes for {}",
                feature_sizes.len(),
                config.aspect_ratios.len()
            )));
        }
        let [ih, iw] = image_size;
        let mut boxes = Vec::new();
        let mut per_map = Vec::with_capacity(feature_sizes.len());
        for (k, (&[fh, fw], pairs)) in feature_sizes.iter().zip(config.wh_pairs()).enumerate() {
            let (fx, fy) = match &config.steps {
                Some(steps) => (iw as f64 / steps[k], ih as f64 / steps[k]),
                None => (fw as f64, fh as f64),
            };
            for i in 0..fh {
                let cy = (i as f64 + 0.5) / fy;
                for j in 0..fw {
                    let cx = (j as f64 + 0.5) / fx;
                    for &(w, h) in &pairs {
                        let (bw, bh) = (w * iw as f64, h * ih as f64);
                        let (px, py) = (cx * iw as f64, cy * ih as f64);
                        boxes.push(BBox {
                            x1: px - 0.5 * bw,
                            y1: py - 0.5 * bh,
                            x2: px + 0.5 * bw,
                            y2: py + 0.5 * bh,
                        });
                    }
                }
            }
            per_map.push(fh * fw * pairs.len());
        }
        Ok(Self {
            boxes,
            image_size,
            per_map,
        })
    }

    /// The SSD300 feature sizes of a 300×300 input: 38, 19, 10, 5, 3, 1.
    pub fn ssd300_feature_sizes() -> Vec<[usize; 2]> {
        [38, 19, 10, 5, 3, 1].iter().map(|&s| [s, s]).collect()
    }

    /// Number of boxes.
    pub fn len(&self) -> usize {
        self.boxes.len()
    }

    /// No boxes.
    pub fn is_empty(&self) -> bool {
        self.boxes.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ssd300() -> DefaultBoxes {
        DefaultBoxes::generate(
            &DefaultBoxConfig::ssd300(),
            [300, 300],
            &DefaultBoxes::ssd300_feature_sizes(),
        )
        .unwrap()
    }

    #[test]
    fn ssd300_has_8732_boxes_in_4_6_6_6_4_4_per_cell() {
        assert_eq!(
            DefaultBoxConfig::ssd300().boxes_per_cell(),
            [4, 6, 6, 6, 4, 4]
        );
        let b = ssd300();
        // 38²·4 + 19²·6 + 10²·6 + 5²·6 + 3²·4 + 1²·4
        assert_eq!(b.per_map, [5776, 2166, 600, 150, 36, 4]);
        assert_eq!(b.len(), 8732);
    }

    fn close(b: &BBox, want: [f64; 4]) {
        for (g, w) in b.to_array().iter().zip(want) {
            assert!((g - w).abs() < 1e-9, "{b:?} vs {want:?}");
        }
    }

    #[test]
    fn hand_table_of_first_cell_and_last_map() {
        let b = ssd300();
        // Map 0, cell (0, 0): centre (0.5/37.5)·300 = 4 px; s = 0.07 → 21 px;
        // s' = √(0.07·0.15) = 0.102470 → 30.741 px; ratio 2: 21·√2 = 29.698
        // by 21/√2 = 14.849.
        close(
            &b.boxes[0],
            [4.0 - 10.5, 4.0 - 10.5, 4.0 + 10.5, 4.0 + 10.5],
        );
        let sp = (0.07f64 * 0.15).sqrt() * 300.0 / 2.0;
        close(&b.boxes[1], [4.0 - sp, 4.0 - sp, 4.0 + sp, 4.0 + sp]);
        let (w, h) = (21.0 * 2f64.sqrt() / 2.0, 21.0 / 2f64.sqrt() / 2.0);
        close(&b.boxes[2], [4.0 - w, 4.0 - h, 4.0 + w, 4.0 + h]);
        close(&b.boxes[3], [4.0 - h, 4.0 - w, 4.0 + h, 4.0 + w]);
        // Cell (0, 1) of map 0 starts 8 px right: centre x 12.
        close(
            &b.boxes[4],
            [12.0 - 10.5, 4.0 - 10.5, 12.0 + 10.5, 4.0 + 10.5],
        );
        // Last map, one cell centred at 150: s = 0.87 (261 px), s' = √(0.87·1.05)
        // = 0.955771 (286.73 px); ratio 2: 0.87·√2 = 1.230 clipped to 1 → 300 px
        // by 0.87/√2·300 = 184.55 px.
        let last = &b.boxes[8728..];
        close(
            &last[0],
            [150.0 - 130.5, 150.0 - 130.5, 150.0 + 130.5, 150.0 + 130.5],
        );
        let sp = (0.87f64 * 1.05).sqrt() * 150.0;
        close(&last[1], [150.0 - sp, 150.0 - sp, 150.0 + sp, 150.0 + sp]);
        let h = 0.87 / 2f64.sqrt() * 150.0;
        close(&last[2], [0.0, 150.0 - h, 300.0, 150.0 + h]);
        close(&last[3], [150.0 - h, 0.0, 150.0 + h, 300.0]);
    }

    #[test]
    fn wrong_number_of_maps_is_an_error() {
        let e = DefaultBoxes::generate(&DefaultBoxConfig::ssd300(), [300, 300], &[[38, 38]]);
        assert!(
            matches!(e, Err(SsdError::Config(m)) if m.contains("1 feature maps but default boxes for 6"))
        );
    }
}
