//! Pose losses on 3D model points: ADD / ADD-S, DenseFusion's
//! confidence-weighted loss and refiner loss, the shape-match loss, QLoss.

use burn::config::Config;
use burn::tensor::{IndexingUpdateOp, Int, Tensor, TensorData};

use super::geometry::{nearest_distance, quaternion_to_rotation, transform_points};
use super::{LossError, shape_err};

/// Elements of one chunk of the nearest-neighbour search (`N · chunk · K`):
/// 16 Mi floats, 64 MiB. DenseFusion's 500 hypotheses × 500 × 500 points run
/// in 8 chunks.
const KNN_BUDGET: usize = 1 << 24;

fn knn_chunk(n: usize, k: usize) -> usize {
    (KNN_BUDGET / (n * k).max(1)).max(1)
}

fn check_points(
    loss: &'static str,
    pred: &Tensor<3>,
    target: &Tensor<3>,
    symmetric: &[bool],
) -> Result<(), LossError> {
    let (p, t) = (pred.dims(), target.dims());
    if p[2] != 3 || t[2] != 3 || p[0] != t[0] {
        return Err(shape_err(
            loss,
            format!("point sets {p:?} and {t:?} must be [N, M, 3] with the same N"),
        ));
    }
    if symmetric.len() != p[0] {
        return Err(shape_err(
            loss,
            format!("{} symmetry flags for {} samples", symmetric.len(), p[0]),
        ));
    }
    if p[1] == 0 || t[1] == 0 {
        return Err(shape_err(loss, "empty point set"));
    }
    Ok(())
}

/// Mean point distance per sample: `mean_m ‖p_m − t_m‖` (ADD) where
/// `symmetric` is false, `mean_m min_k ‖p_m − t_k‖` (ADD-S) where true.
///
/// # Shapes
/// - `pred`, `target` `[N, M, 3]` (ADD needs equal `M`; ADD-S allows any `K`)
/// - output `[N]`
pub fn point_matching_distance(
    pred: Tensor<3>,
    target: Tensor<3>,
    symmetric: &[bool],
) -> Result<Tensor<1>, LossError> {
    check_points("point_matching_distance", &pred, &target, symmetric)?;
    let [n, m, _] = pred.dims();
    let k = target.dims()[1];
    let device = pred.device();
    let sym: Vec<i64> = (0..n).filter(|&i| symmetric[i]).map(|i| i as i64).collect();
    let asym: Vec<i64> = (0..n)
        .filter(|&i| !symmetric[i])
        .map(|i| i as i64)
        .collect();
    if !asym.is_empty() && k != m {
        return Err(shape_err(
            "point_matching_distance",
            format!("ADD needs the same points in prediction and target ({m} vs {k})"),
        ));
    }
    let index =
        |v: &[i64]| Tensor::<1, Int>::from_data(TensorData::new(v.to_vec(), [v.len()]), &device);
    let mut out = Tensor::<1>::zeros([n], &device);
    if !asym.is_empty() {
        let idx = index(&asym);
        let d = (pred.clone().select(0, idx.clone()) - target.clone().select(0, idx.clone()))
            .square()
            .sum_dim(2)
            .add_scalar(1e-12)
            .sqrt()
            .mean_dim(1)
            .reshape([asym.len()]);
        out = out.select_assign(0, idx, d, IndexingUpdateOp::Add);
    }
    if !sym.is_empty() {
        let idx = index(&sym);
        let chunk = knn_chunk(sym.len(), k);
        let d = nearest_distance(
            pred.select(0, idx.clone()),
            target.select(0, idx.clone()),
            chunk,
        )
        .mean_dim(1)
        .reshape([sym.len()]);
        out = out.select_assign(0, idx, d, IndexingUpdateOp::Add);
    }
    Ok(out)
}

fn pose_distance(
    pred: (Tensor<3>, Tensor<2>),
    gt: (Tensor<3>, Tensor<2>),
    points: Tensor<3>,
    symmetric: bool,
) -> Result<Tensor<1>, LossError> {
    let n = points.dims()[0];
    point_matching_distance(
        transform_points(pred.0, pred.1, points.clone()),
        transform_points(gt.0, gt.1, points),
        &vec![symmetric; n],
    )
}

/// ADD per sample: mean distance between the model points under the
/// predicted and the true pose.
///
/// # Shapes
/// - rotations `[N, 3, 3]`, translations `[N, 3]`, `points` `[N, M, 3]`
/// - output `[N]`
pub fn add_distance(
    pred_r: Tensor<3>,
    pred_t: Tensor<2>,
    gt_r: Tensor<3>,
    gt_t: Tensor<2>,
    points: Tensor<3>,
) -> Result<Tensor<1>, LossError> {
    pose_distance((pred_r, pred_t), (gt_r, gt_t), points, false)
}

/// ADD-S per sample: mean distance from each predicted model point to the
/// nearest true one (chunked, see [`nearest_distance`]).
///
/// # Shapes
/// - as [`add_distance`]
pub fn add_s_distance(
    pred_r: Tensor<3>,
    pred_t: Tensor<2>,
    gt_r: Tensor<3>,
    gt_t: Tensor<2>,
    points: Tensor<3>,
) -> Result<Tensor<1>, LossError> {
    pose_distance((pred_r, pred_t), (gt_r, gt_t), points, true)
}

/// Configuration of [`DenseFusionLoss`].
#[derive(Config, Debug)]
pub struct DenseFusionLossConfig {
    /// Weight of the confidence regulariser `−w log c`. \[DF\] 0.015.
    #[config(default = 0.015)]
    pub w: f64,
}

impl DenseFusionLossConfig {
    /// Builds the loss.
    ///
    /// # Panics
    /// If `w` is negative or not finite.
    pub fn init(&self) -> DenseFusionLoss {
        assert!(
            self.w.is_finite() && self.w >= 0.0,
            "DenseFusionLoss: w must be finite and non-negative"
        );
        DenseFusionLoss { w: self.w }
    }
}

/// DenseFusion's per-pixel, confidence-weighted ADD(-S) loss
/// (Wang et al., CVPR 2019): `mean_i (L_i c_i − w log c_i)` over the `P`
/// per-pixel pose hypotheses of each sample.
#[derive(Debug, Clone)]
pub struct DenseFusionLoss {
    w: f64,
}

/// Terms of [`DenseFusionLoss::forward`].
#[derive(Debug, Clone)]
pub struct DenseFusionLossOutput {
    /// `mean(L·c − w·log c)`, `[1]`.
    pub loss: Tensor<1>,
    /// ADD(-S) of every hypothesis, `[B, P]` (metres if the points are).
    pub distance: Tensor<2>,
    /// ADD(-S) of the most confident hypothesis per sample, `[B]`.
    pub best_distance: Tensor<1>,
    /// Index of the most confident hypothesis per sample.
    pub best: Vec<usize>,
    /// Its rotation (detached), `[B, 3, 3]`: the refiner's starting pose.
    pub best_rotation: Tensor<3>,
    /// Its translation (detached), `[B, 3]`.
    pub best_translation: Tensor<2>,
}

impl DenseFusionLoss {
    /// `pred_t` holds absolute translations: DenseFusion's network predicts
    /// an offset per pixel that is added to that pixel's 3D point before this
    /// loss (`points + pred_t` in the reference code).
    ///
    /// # Shapes
    /// - `pred_q` `[B, P, 4]` (`[w, x, y, z]`, normalised here), `pred_t`
    ///   `[B, P, 3]`, `confidence` `[B, P]` in `(0, 1]`
    /// - `model_points` `[B, M, 3]`, `target` `[B, M, 3]` (model points under
    ///   the true pose), `symmetric` one flag per sample
    pub fn forward(
        &self,
        pred_q: Tensor<3>,
        pred_t: Tensor<3>,
        confidence: Tensor<2>,
        model_points: Tensor<3>,
        target: Tensor<3>,
        symmetric: &[bool],
    ) -> Result<DenseFusionLossOutput, LossError> {
        let [b, p, q4] = pred_q.dims();
        let [bm, m, _] = model_points.dims();
        if q4 != 4
            || pred_t.dims() != [b, p, 3]
            || confidence.dims() != [b, p]
            || bm != b
            || target.dims()[0] != b
        {
            return Err(shape_err(
                "DenseFusionLoss",
                format!(
                    "pred_q {:?}, pred_t {:?}, confidence {:?}, model_points {:?}, target {:?} do not fit [B, P, 4], [B, P, 3], [B, P], [B, M, 3]",
                    pred_q.dims(),
                    pred_t.dims(),
                    confidence.dims(),
                    model_points.dims(),
                    target.dims()
                ),
            ));
        }
        if symmetric.len() != b {
            return Err(shape_err(
                "DenseFusionLoss",
                format!("{} symmetry flags for {b} samples", symmetric.len()),
            ));
        }
        let k = target.dims()[1];
        let r = quaternion_to_rotation(pred_q.reshape([b * p, 4]));
        let t = pred_t.reshape([b * p, 3]);
        let pts = model_points
            .unsqueeze_dim::<4>(1)
            .expand([b, p, m, 3])
            .reshape([b * p, m, 3]);
        let tgt = target
            .unsqueeze_dim::<4>(1)
            .expand([b, p, k, 3])
            .reshape([b * p, k, 3]);
        let sym: Vec<bool> = symmetric
            .iter()
            .flat_map(|&s| std::iter::repeat_n(s, p))
            .collect();
        let distance =
            point_matching_distance(transform_points(r.clone(), t.clone(), pts), tgt, &sym)?
                .reshape([b, p]);
        let loss = (distance.clone() * confidence.clone()
            - confidence.clone().log().mul_scalar(self.w))
        .mean();
        let best_idx = confidence.detach().argmax(1); // [B, 1]
        let best: Vec<usize> = best_idx
            .clone()
            .into_data()
            .convert::<i64>()
            .try_into_vec::<i64>()
            .map_err(|e| shape_err("DenseFusionLoss", format!("confidence argmax: {e:?}")))?
            .into_iter()
            .map(|i| i as usize)
            .collect();
        let best_distance = distance.clone().gather(1, best_idx.clone()).reshape([b]);
        let flat: Vec<i64> = best
            .iter()
            .enumerate()
            .map(|(i, &j)| (i * p + j) as i64)
            .collect();
        let flat = Tensor::<1, Int>::from_data(TensorData::new(flat, [b]), &r.device());
        Ok(DenseFusionLossOutput {
            loss,
            distance,
            best_distance,
            best,
            best_rotation: r.detach().select(0, flat.clone()),
            best_translation: t.detach().select(0, flat),
        })
    }
}

/// Terms of [`refiner_loss`].
#[derive(Debug, Clone)]
pub struct RefinerLossOutput {
    /// Mean ADD(-S) over the batch, `[1]`.
    pub loss: Tensor<1>,
    /// ADD(-S) per sample, `[B]`.
    pub distance: Tensor<1>,
    /// The refined rotation (detached) for re-framing, `[B, 3, 3]`.
    pub rotation: Tensor<3>,
    /// The refined translation (detached), `[B, 3]`.
    pub translation: Tensor<2>,
}

/// DenseFusion's refiner loss: the ADD(-S) of one pose correction per sample
/// against the target expressed in the current estimate's frame. Re-frame
/// the cloud and the target for the next iteration with
/// [`super::inverse_transform_points`] and the returned pose.
///
/// # Shapes
/// - `pred_q` `[B, 4]`, `pred_t` `[B, 3]`, `model_points` `[B, M, 3]`,
///   `target` `[B, M, 3]`
pub fn refiner_loss(
    pred_q: Tensor<2>,
    pred_t: Tensor<2>,
    model_points: Tensor<3>,
    target: Tensor<3>,
    symmetric: &[bool],
) -> Result<RefinerLossOutput, LossError> {
    let b = model_points.dims()[0];
    if pred_q.dims() != [b, 4] || pred_t.dims() != [b, 3] {
        return Err(shape_err(
            "refiner_loss",
            format!(
                "pred_q {:?} / pred_t {:?} for {b} samples",
                pred_q.dims(),
                pred_t.dims()
            ),
        ));
    }
    let r = quaternion_to_rotation(pred_q);
    let distance = point_matching_distance(
        transform_points(r.clone(), pred_t.clone(), model_points),
        target,
        symmetric,
    )?;
    Ok(RefinerLossOutput {
        loss: distance.clone().mean(),
        distance,
        rotation: r.detach(),
        translation: pred_t.detach(),
    })
}

/// PoseCNN's shape-match loss as EfficientPose uses it: PLoss
/// `1/(2m) Σ ‖(R̂x + t̂) − (Rx + t)‖²` for asymmetric samples, SLoss (the
/// same with the nearest true point) for symmetric ones, averaged over the
/// batch. Without `with_translation` both translations are dropped
/// (PoseCNN's original rotation-only form).
///
/// # Shapes
/// - `pred_q`, `gt_q` `[N, 4]`, `pred_t`, `gt_t` `[N, 3]`, `points` `[N, M, 3]`
#[allow(clippy::too_many_arguments)]
pub fn shape_match_loss(
    pred_q: Tensor<2>,
    pred_t: Tensor<2>,
    gt_q: Tensor<2>,
    gt_t: Tensor<2>,
    points: Tensor<3>,
    symmetric: &[bool],
    with_translation: bool,
) -> Result<Tensor<1>, LossError> {
    let n = points.dims()[0];
    if pred_q.dims() != [n, 4]
        || gt_q.dims() != [n, 4]
        || pred_t.dims() != [n, 3]
        || gt_t.dims() != [n, 3]
    {
        return Err(shape_err(
            "shape_match_loss",
            format!("poses do not fit {n} samples"),
        ));
    }
    let (pred_t, gt_t) = if with_translation {
        (pred_t, gt_t)
    } else {
        (pred_t.zeros_like(), gt_t.zeros_like())
    };
    let pred = transform_points(quaternion_to_rotation(pred_q), pred_t, points.clone());
    let gt = transform_points(quaternion_to_rotation(gt_q), gt_t, points);
    check_points("shape_match_loss", &pred, &gt, symmetric)?;
    let [_, m, _] = pred.dims();
    let device = pred.device();
    let sym_mask = Tensor::<1>::from_data(
        TensorData::new(
            symmetric
                .iter()
                .map(|&s| if s { 1.0f32 } else { 0.0 })
                .collect(),
            [n],
        ),
        &device,
    )
    .reshape([n, 1]);
    let plain = (pred.clone() - gt.clone())
        .square()
        .sum_dim(2)
        .squeeze_dim::<2>(2); // [N, M]
    let per_point = if symmetric.iter().any(|&s| s) {
        let nearest = nearest_distance(pred, gt, knn_chunk(n, m)).square();
        plain * sym_mask.clone().neg().add_scalar(1.0) + nearest * sym_mask
    } else {
        plain
    };
    Ok(per_point.sum_dim(1).div_scalar(2.0 * m as f64).mean())
}

/// QLoss (SilhoNet; EfficientPose eq. 5): `mean log(ε + 1 − |q̂·q|)` with
/// `q̂` normalised. Its minimum, at `q̂ = ±q`, is `log ε` (≈ −9.21 for the
/// default ε), not zero. \[PAPER\] ε written "e^-4", read as 1e-4.
///
/// # Shapes
/// - `pred`, `target` `[N, 4]` (target unit quaternions), output `[1]`
pub fn q_loss(pred: Tensor<2>, target: Tensor<2>, eps: f64) -> Result<Tensor<1>, LossError> {
    let [n, c] = pred.dims();
    if c != 4 || target.dims() != [n, 4] || n == 0 {
        return Err(shape_err(
            "q_loss",
            format!(
                "pred {:?} and target {:?} must be equal non-empty [N, 4]",
                pred.dims(),
                target.dims()
            ),
        ));
    }
    let norm = pred.clone().square().sum_dim(1).add_scalar(1e-12).sqrt();
    let dot = (pred / norm * target).sum_dim(1).abs();
    Ok(dot.neg().add_scalar(1.0 + eps).log().mean())
}
