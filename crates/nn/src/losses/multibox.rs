//! SSD's multibox loss (Liu et al., ECCV 2016): smooth-L1 localisation over
//! the positive anchors plus softmax confidence over the positives and the
//! hardest negatives (3 negatives per positive), both divided by the number
//! of positives.

use burn::config::Config;
use burn::tensor::activation::log_softmax;
use burn::tensor::{Int, Tensor, TensorData};

use super::dense::smooth_l1;
use super::{LossError, host_labels, shape_err};

/// Configuration of [`MultiboxLoss`].
#[derive(Config, Debug)]
pub struct MultiboxLossConfig {
    /// Hard negatives per positive. \[PAPER\] SSD: 3.
    #[config(default = 3)]
    pub neg_pos_ratio: usize,
    /// Weight α of the localisation term. \[PAPER\] SSD: 1.
    #[config(default = 1.0)]
    pub alpha: f64,
    /// Smooth-L1 β. \[EXT\] 1 (Fast R-CNN).
    #[config(default = 1.0)]
    pub beta: f64,
}

impl MultiboxLossConfig {
    /// Builds the loss.
    ///
    /// # Panics
    /// On a negative or non-finite α or a non-positive β.
    pub fn init(&self) -> MultiboxLoss {
        assert!(
            self.alpha.is_finite() && self.alpha >= 0.0,
            "MultiboxLoss: alpha must be finite and non-negative"
        );
        assert!(self.beta > 0.0, "MultiboxLoss: beta must be positive");
        MultiboxLoss {
            neg_pos_ratio: self.neg_pos_ratio,
            alpha: self.alpha,
            beta: self.beta,
        }
    }
}

/// SSD multibox loss.
#[derive(Debug, Clone)]
pub struct MultiboxLoss {
    neg_pos_ratio: usize,
    alpha: f64,
    beta: f64,
}

/// Terms of [`MultiboxLoss::forward`].
#[derive(Debug, Clone)]
pub struct MultiboxLossOutput {
    /// `(L_conf + α L_loc) / N`, `[1]`.
    pub loss: Tensor<1>,
    /// `L_loc / N`, `[1]`.
    pub localization: Tensor<1>,
    /// `L_conf / N`, `[1]`.
    pub confidence: Tensor<1>,
    /// `N`, the positive anchors in the batch.
    pub positives: usize,
    /// Negatives selected by hard-negative mining.
    pub negatives: usize,
}

impl MultiboxLoss {
    /// Anchors are already matched: `labels` 0 is background, `1..C` an
    /// object class; `loc_targets` are the encoded offsets of the matched
    /// boxes (ignored for background). With no positive anchor the loss is 0.
    ///
    /// # Shapes
    /// - `loc`, `loc_targets` `[B, A, 4]`, `conf` `[B, A, C]` (logits),
    ///   `labels` `[B, A]`
    pub fn forward(
        &self,
        loc: Tensor<3>,
        conf: Tensor<3>,
        loc_targets: Tensor<3>,
        labels: Tensor<2, Int>,
    ) -> Result<MultiboxLossOutput, LossError> {
        let [b, a, c] = conf.dims();
        if loc.dims() != [b, a, 4] || loc_targets.dims() != [b, a, 4] || labels.dims() != [b, a] {
            return Err(shape_err(
                "MultiboxLoss",
                format!(
                    "loc {:?}, conf {:?}, targets {:?}, labels {:?} do not fit [B, A, 4], [B, A, C], [B, A]",
                    loc.dims(),
                    conf.dims(),
                    loc_targets.dims(),
                    labels.dims()
                ),
            ));
        }
        let device = conf.device();
        let host = host_labels("MultiboxLoss", labels.clone(), c, None)?;
        let ce = log_softmax(conf, 2)
            .gather(2, labels.reshape([b, a, 1]))
            .neg()
            .reshape([b, a]); // [B, A]
        let ce_host: Vec<f32> = ce
            .clone()
            .detach()
            .into_data()
            .convert::<f32>()
            .try_into_vec()
            .map_err(|e| shape_err("MultiboxLoss", format!("confidence loss: {e:?}")))?;
        let mut pos = vec![0.0f32; b * a];
        let mut selected = vec![0.0f32; b * a];
        let (mut positives, mut negatives) = (0, 0);
        for i in 0..b {
            let row = i * a..(i + 1) * a;
            let mut neg: Vec<usize> = Vec::new();
            for j in row.clone() {
                if host[j] > 0 {
                    pos[j] = 1.0;
                    selected[j] = 1.0;
                } else {
                    neg.push(j);
                }
            }
            let n_pos = a - neg.len();
            let n_neg = (self.neg_pos_ratio * n_pos).min(neg.len());
            // Hardest first (a NaN loss sorts first and shows in the total).
            neg.sort_by(|&x, &y| ce_host[y].total_cmp(&ce_host[x]));
            for &j in &neg[..n_neg] {
                selected[j] = 1.0;
            }
            positives += n_pos;
            negatives += n_neg;
        }
        let mask = |v: Vec<f32>| {
            Tensor::<1>::from_data(TensorData::new(v, [b * a]), &device).reshape([b, a])
        };
        let (pos_t, sel_t) = (mask(pos), mask(selected));
        let n = positives.max(1) as f64;
        let confidence = (ce * sel_t).sum().div_scalar(n);
        let localization = (smooth_l1(loc - loc_targets, self.beta)
            .sum_dim(2)
            .reshape([b, a])
            * pos_t)
            .sum()
            .div_scalar(n);
        Ok(MultiboxLossOutput {
            loss: confidence.clone() + localization.clone().mul_scalar(self.alpha),
            localization,
            confidence,
            positives,
            negatives,
        })
    }
}
