//! The multi-task VGG16 pose net's weighted MSE (the multi-task VGG paper, Eqs. 1–3) with
//! per-axis weights computed once from the training labels.
//!
//! **NOTE:** the paper's equations are garbled (the multi-task VGG paper); this is
//! the corrected form: `ω_j = 1 / mean_k |x_kj|` per *component* j (Eq. 2
//! has no j on its right-hand side), normalised over the P components
//! (Eq. 3 sums over samples), and the weight inside the square as written,
//! `loss = 1/M Σ_i Σ_j (ω̃_j (x_ji − x̂_ji))²`. Translation (P = 3) and
//! rotation (P = 4) take separate weight sets; a joint 7-vector works the same.

use burn::tensor::{Tensor, TensorData};

use super::{LossError, shape_err};

/// Normalised per-component weights `ω̃` (they sum to 1) of the multi-task
/// VGG16 pose net's weighted MSE (the multi-task VGG paper, Eqs. 1–3), computed once from the
/// training labels.
///
/// **NOTE:** the paper's equations are garbled (the multi-task VGG paper); this is
/// the corrected form: `ω_j = 1 / mean_k |x_kj|` per *component* j (Eq. 2
/// has no j on its right-hand side), normalised over the P components
/// (Eq. 3 sums over samples), and the weight inside the square as written,
/// `loss = 1/M Σ_i Σ_j (ω̃_j (x_ji − x̂_ji))²`. Translation (P = 3) and
/// rotation (P = 4) take separate weight sets; a joint 7-vector works the same.
#[derive(Debug, Clone, PartialEq)]
pub struct AxisWeights {
    /// `ω̃_j`, one per component.
    pub weights: Vec<f64>,
}

impl AxisWeights {
    /// Weights from the training set's ground-truth labels (each of length P).
    ///
    /// # Errors
    /// No labels, labels of different lengths, a non-finite value, or a
    /// component whose mean absolute value is 0 (its weight would be infinite).
    pub fn from_labels<L: AsRef<[f64]>>(labels: &[L]) -> Result<Self, LossError> {
        Self::inverse_of(labels, "is zero in every label", |values| {
            values.iter().map(|v| v.abs()).sum::<f64>() / values.len() as f64
        })
    }

    /// Weights from the spread of the training labels instead of their
    /// size: `ω_j = 1 / σ_j` (the standard deviation of component j),
    /// normalised to sum to 1, so that each component's error counts in
    /// units of how much that component varies. \[EXT\]: the paper's
    /// [`Self::from_labels`] scores each component relative to its mean
    /// size, which for a component far from zero but narrow (an object's
    /// depth: 0.4–1.2 m) makes an error of several centimetres cheaper than
    /// one of a few millimetres across the image.
    ///
    /// # Errors
    /// As [`Self::from_labels`], and a component that never varies.
    pub fn from_label_spread<L: AsRef<[f64]>>(labels: &[L]) -> Result<Self, LossError> {
        Self::inverse_of(
            labels,
            "has one value in every label (standard deviation 0)",
            |values| {
                let n = values.len() as f64;
                let mean = values.iter().sum::<f64>() / n;
                (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n).sqrt()
            },
        )
    }

    /// `1 / stat(component j's values)`, normalised to sum to 1; a
    /// component whose `stat` is 0 is an error "component j `zero`".
    fn inverse_of<L: AsRef<[f64]>>(
        labels: &[L],
        zero: &str,
        stat: impl Fn(&[f64]) -> f64,
    ) -> Result<Self, LossError> {
        let loss = "AxisWeights";
        let Some(first) = labels.first() else {
            return Err(LossError::Degenerate {
                loss,
                message: "no training labels".into(),
            });
        };
        let p = first.as_ref().len();
        if p == 0 {
            return Err(LossError::Degenerate {
                loss,
                message: "labels have no components".into(),
            });
        }
        let mut columns = vec![Vec::with_capacity(labels.len()); p];
        for (i, l) in labels.iter().enumerate() {
            let l = l.as_ref();
            if l.len() != p {
                return Err(shape_err(
                    loss,
                    format!("label {i} has {} components, label 0 has {p}", l.len()),
                ));
            }
            if let Some(j) = l.iter().position(|v| !v.is_finite()) {
                return Err(LossError::Degenerate {
                    loss,
                    message: format!("label {i} component {j} is not finite"),
                });
            }
            for (c, &v) in columns.iter_mut().zip(l) {
                c.push(v);
            }
        }
        let raw: Vec<f64> = columns
            .iter()
            .enumerate()
            .map(|(j, c)| {
                let s = stat(c);
                if s > 0.0 {
                    Ok(1.0 / s)
                } else {
                    Err(LossError::Degenerate {
                        loss,
                        message: format!("component {j} {zero}"),
                    })
                }
            })
            .collect::<Result<_, _>>()?;
        let total: f64 = raw.iter().sum();
        Ok(AxisWeights {
            weights: raw.iter().map(|w| w / total).collect(),
        })
    }
}

/// `1/M Σ_i Σ_j (ω̃_j (x_ji − x̂_ji))²` with the weights of [`AxisWeights`].
///
/// # Shapes
/// - `pred`, `target` `[M, P]`, output `[1]`
///
/// # Errors
/// Shapes that do not fit each other or the weights, or an empty batch.
pub fn weighted_mse_loss(
    pred: Tensor<2>,
    target: Tensor<2>,
    weights: &AxisWeights,
) -> Result<Tensor<1>, LossError> {
    let m = pred.dims()[0];
    Ok(weighted_squared_errors(pred, target, weights)?
        .sum()
        .div_scalar(m as f64))
}

/// The per-sample terms of [`weighted_mse_loss`], `Σ_j (ω̃_j (x_ji −
/// x̂_ji))²` for each row `i` (for per-sample choices such as a quaternion's
/// sign before the batch mean).
///
/// # Shapes
/// - `pred`, `target` `[M, P]`, output `[M]`
///
/// # Errors
/// Shapes that do not fit each other or the weights, or an empty batch.
pub fn weighted_squared_errors(
    pred: Tensor<2>,
    target: Tensor<2>,
    weights: &AxisWeights,
) -> Result<Tensor<1>, LossError> {
    let [m, p] = pred.dims();
    if target.dims() != [m, p] || weights.weights.len() != p || m == 0 {
        return Err(shape_err(
            "weighted_mse_loss",
            format!(
                "pred {:?}, target {:?} and {} weights do not fit",
                pred.dims(),
                target.dims(),
                weights.weights.len()
            ),
        ));
    }
    let w: Vec<f32> = weights.weights.iter().map(|&w| w as f32).collect();
    let w = Tensor::<1>::from_data(TensorData::new(w, [p]), &pred.device()).reshape([1, p]);
    Ok(((pred - target) * w).square().sum_dim(1).reshape([m]))
}
