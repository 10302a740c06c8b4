use std::collections::BTreeMap;

use burn::tensor::Device;
use posekit_geometry::Pose;
use posekit_metrics::auc::ycb_auc;
use posekit_metrics::pose_errors::add_m;
use posekit_metrics::pose_eval::median;
use posekit_models::MultiTaskVgg;
use rand::{SeedableRng, rngs::StdRng};

use super::AUC_MAX_M;
use super::data::{MultiTaskDataset, make_batch};
use crate::error::{Result, TrainError};
use crate::trainer::host_values;
use posekit_models::multitask_vgg::decode::{NoPose, pose_from_output};

/// Samples per validation / inference batch.
const EVAL_BATCH: usize = 16;

/// What [`predict_samples`] returns, one entry per sample.
#[derive(Debug, Clone)]
pub struct Predictions {
    /// The pose, or why there is none.
    pub poses: Vec<std::result::Result<Pose, NoPose>>,
    /// ADD against the ground truth, metres (infinite for no pose).
    pub add_m: Vec<f64>,
    /// Mean IoU of the decoder's mask (logit > 0) with the ground-truth
    /// visible mask; NaN without the decoder.
    pub mask_iou: f64,
}

/// Predictions of every sample of `data` (unperturbed masks, no
/// augmentation).
pub fn predict_samples(
    model: &MultiTaskVgg,
    data: &MultiTaskDataset,
    device: &Device,
) -> Result<Predictions> {
    let mut poses = Vec::with_capacity(data.samples.len());
    let mut add = Vec::with_capacity(data.samples.len());
    let (mut iou_sum, mut iou_n) = (0.0, 0usize);
    let all: Vec<usize> = (0..data.samples.len()).collect();
    let mut rng = StdRng::seed_from_u64(0);
    for chunk in all.chunks(EVAL_BATCH) {
        let batch = make_batch(data, chunk, None, &mut rng, device);
        let target_mask = batch.target_mask.clone();
        let out = model.forward(batch.rgb, batch.mask);
        let t: Vec<f32> = host_values(out.translation.into_data(), "translations")?;
        let q: Vec<f32> = host_values(out.quaternion.into_data(), "quaternions")?;
        if let Some(logits) = out.mask_logits {
            let pred: Vec<f32> = host_values(logits.into_data(), "mask logits")?;
            let gt: Vec<f32> = host_values(target_mask.into_data(), "masks")?;
            let per = pred.len() / chunk.len();
            for (p, g) in pred.chunks(per).zip(gt.chunks(per)) {
                let (mut inter, mut union) = (0usize, 0usize);
                for (&a, &b) in p.iter().zip(g) {
                    let (a, b) = (a > 0.0, b > 0.5);
                    inter += usize::from(a && b);
                    union += usize::from(a || b);
                }
                iou_sum += if union == 0 {
                    1.0
                } else {
                    inter as f64 / union as f64
                };
                iou_n += 1;
            }
        }
        for (k, &i) in chunk.iter().enumerate() {
            let s = &data.samples[i];
            let pose = if s.mask.data.iter().any(|&v| v) {
                pose_from_output(&t[k * 3..k * 3 + 3], &q[k * 4..k * 4 + 4])
            } else {
                Err(NoPose::EmptyMask)
            };
            add.push(match &pose {
                Ok(p) => add_m(p, &s.pose, &data.objects[s.class]),
                Err(_) => f64::INFINITY,
            });
            poses.push(pose);
        }
    }
    Ok(Predictions {
        poses,
        add_m: add,
        mask_iou: if iou_n == 0 {
            f64::NAN
        } else {
            iou_sum / iou_n as f64
        },
    })
}

/// ADD AUC (0–10 cm, %) per class of `add` (one per sample), the mean over
/// classes with samples, and all samples pooled.
pub fn auc_of_add(
    data: &MultiTaskDataset,
    add: &[f64],
) -> Result<(BTreeMap<usize, f64>, f64, f64)> {
    let mut per: BTreeMap<usize, Vec<f64>> = BTreeMap::new();
    for (s, &d) in data.samples.iter().zip(add) {
        per.entry(s.class).or_default().push(d);
    }
    let auc = |v: &[f64]| {
        ycb_auc(v, AUC_MAX_M)
            .map(|a| 100.0 * a)
            .map_err(|e| TrainError::Tensor {
                what: "ADD AUC",
                reason: e.to_string(),
            })
    };
    let per_class = per
        .iter()
        .map(|(&c, v)| Ok((c, auc(v)?)))
        .collect::<Result<BTreeMap<usize, f64>>>()?;
    let mean = if per_class.is_empty() {
        f64::NAN
    } else {
        per_class.values().sum::<f64>() / per_class.len() as f64
    };
    Ok((per_class, mean, auc(add)?))
}

/// The rotation and the translation of a split's predictions scored apart:
/// each with the other half of the pose taken from the ground truth, so
/// that the ADD AUC of each says how far that half alone keeps the
/// network (the per-stage error budget of a direct regression).
#[derive(Debug, Clone)]
pub struct PoseErrorSplit {
    /// ADD of the network's translation with the true rotation, metres
    /// (infinite for no pose).
    pub add_true_rotation_m: Vec<f64>,
    /// ADD of the network's rotation with the true translation, metres.
    pub add_true_translation_m: Vec<f64>,
    /// Median rotation error over the samples with a pose, degrees (NaN
    /// for none; the mean of the middle two of an even count).
    pub median_rotation_deg: f64,
    /// Median translation error over the samples with a pose, metres.
    pub median_translation_m: f64,
    /// Median error of the depth alone (`|Δt_z|`), metres.
    pub median_depth_m: f64,
    /// Median error across the line of sight (`√(Δt_x² + Δt_y²)`), metres.
    pub median_lateral_m: f64,
}

impl PoseErrorSplit {
    /// The split of `poses` (one per sample of `data`, as
    /// [`predict_samples`] returns them).
    pub fn of(data: &MultiTaskDataset, poses: &[std::result::Result<Pose, NoPose>]) -> Self {
        let mut out = Self {
            add_true_rotation_m: Vec::with_capacity(poses.len()),
            add_true_translation_m: Vec::with_capacity(poses.len()),
            median_rotation_deg: f64::NAN,
            median_translation_m: f64::NAN,
            median_depth_m: f64::NAN,
            median_lateral_m: f64::NAN,
        };
        let (mut r_err, mut t_err) = (Vec::new(), Vec::new());
        let (mut z_err, mut xy_err) = (Vec::new(), Vec::new());
        for (pose, s) in poses.iter().zip(&data.samples) {
            let Ok(p) = pose else {
                out.add_true_rotation_m.push(f64::INFINITY);
                out.add_true_translation_m.push(f64::INFINITY);
                continue;
            };
            let model = &data.objects[s.class];
            let own_t = Pose::new(s.pose.rotation, p.translation);
            let own_r = Pose::new(p.rotation, s.pose.translation);
            out.add_true_rotation_m.push(add_m(&own_t, &s.pose, model));
            out.add_true_translation_m
                .push(add_m(&own_r, &s.pose, model));
            r_err.push(p.rotation_error_deg(&s.pose));
            t_err.push(p.translation_error_m(&s.pose));
            let d = p.translation - s.pose.translation;
            z_err.push(d.z.abs());
            xy_err.push(d.x.hypot(d.y));
        }
        out.median_rotation_deg = median(&r_err);
        out.median_translation_m = median(&t_err);
        out.median_depth_m = median(&z_err);
        out.median_lateral_m = median(&xy_err);
        out
    }
}
