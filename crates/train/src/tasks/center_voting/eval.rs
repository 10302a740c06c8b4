use burn::tensor::Device;
use posekit_geometry::Pose;
use posekit_metrics::model::ObjectModel;
use posekit_metrics::pose_errors::add_or_add_s_m;
use posekit_metrics::pose_eval::median;
use posekit_models::CenterVoting;
use rand::{SeedableRng, rngs::StdRng};
use serde::Serialize;

use super::data::{CenterDataset, CenterSample, CenterSampleInstance, make_batch};
use posekit_models::center_voting::decode::{
    CenterHostOutput, CenterInference, CenterInstance, estimate_instances,
};

/// Accuracy of a set of estimates against the ground truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct CenterReport {
    /// Instances scored (every visible instance of the run's objects).
    pub instances: usize,
    /// ADD(-S) below 10 % of the diameter, fraction.
    pub add_10: f64,
    /// Instances with no estimate of their class near their centre.
    pub not_found: usize,
    /// Frames' pairs of instances of one object.
    pub pairs: usize,
    /// Share of those pairs whose two instances each got their own
    /// estimate (within `match_radius_px` of their centres).
    pub pairs_separated: f64,
    /// Share of the instances with an estimate of their class within
    /// `match_radius_px` of their centre.
    pub found: f64,
    /// Share of the object pixels (the ground truth's) whose arg-max is
    /// their own class.
    pub pixel_accuracy: f64,
    /// Mean cosine between the predicted centre direction (the pixel's
    /// own class's channels) and the true one, over the object pixels.
    pub direction_cosine: f64,
    /// Median centre-depth error of the found instances, metres (`None`
    /// when none was found).
    pub median_depth_error_m: Option<f64>,
    /// The same median for an estimate that always says the mean centre
    /// depth of this split's instances, metres: the error of a depth head
    /// that has learnt nothing.
    pub always_mean_depth_error_m: f64,
    /// Median distance of the found instances' voted centres from the
    /// true ones, pixels at the input scale (`None` when none was found).
    pub median_centre_error_px: Option<f64>,
    /// Median angle between the found instances' rotations and the true
    /// ones, degrees (plain geodesic angle: a symmetric object's
    /// equivalent rotations count as errors here; ADD-S does not).
    pub median_rotation_error_deg: Option<f64>,
    /// The per-stage error budget: [`Self::add_10`] with one part of each
    /// found instance's pose replaced by the truth (an instance not found
    /// still fails).
    pub budget: StageBudget,
}

/// ADD(-S) below 10 % of the diameter (fraction of every instance) with
/// one stage of the found instances' poses made exact.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct StageBudget {
    /// The true rotation, the estimated translation.
    pub true_rotation: f64,
    /// The estimated centre's ray at the true depth.
    pub true_depth: f64,
    /// The true centre's ray at the estimated depth.
    pub true_centre: f64,
    /// The true translation, the estimated rotation.
    pub true_translation: f64,
}

/// Matches a frame's estimates to its instances: per class, greedily by
/// centre distance, one estimate per instance, at most `radius` pixels
/// away. `out[i]` is the estimate of `instances[i]`.
pub fn match_instances(
    instances: &[CenterSampleInstance],
    found: &[CenterInstance],
    radius: f64,
) -> Vec<Option<usize>> {
    let mut pairs: Vec<(f64, usize, usize)> = Vec::new();
    for (i, inst) in instances.iter().enumerate() {
        for (j, f) in found.iter().enumerate() {
            let d = (f.centre - inst.centre).norm();
            if f.class == usize::from(inst.class) && d <= radius {
                pairs.push((d, i, j));
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut out = vec![None; instances.len()];
    let mut used = vec![false; found.len()];
    for (_, i, j) in pairs {
        if out[i].is_none() && !used[j] {
            out[i] = Some(j);
            used[j] = true;
        }
    }
    out
}

/// Runs `model` over `data` in batches of 4 and hands each sample, the
/// network's outputs for it, its instances and its share of the batch's
/// wall time to `each`.
pub fn estimate_split(
    model: &CenterVoting,
    data: &CenterDataset,
    config: &CenterInference,
    device: &Device,
    mut each: impl FnMut(&CenterSample, &CenterHostOutput, Vec<CenterInstance>, f64),
) -> crate::Result<()> {
    let mut rng = StdRng::seed_from_u64(7);
    let all: Vec<usize> = (0..data.samples.len()).collect();
    for chunk in all.chunks(4) {
        let t = std::time::Instant::now();
        let batch = make_batch(data, chunk, model.layout(), None, &mut rng, device);
        let outs = CenterHostOutput::from_batch(model.forward(batch.rgb))?;
        for (out, &i) in outs.iter().zip(chunk) {
            let s = &data.samples[i];
            let found = estimate_instances(out, &s.intrinsics, config, &mut rng)?;
            each(
                s,
                out,
                found,
                t.elapsed().as_secs_f64() / chunk.len() as f64,
            );
        }
    }
    Ok(())
}

/// Estimates every sample of `data` and scores every instance against
/// `data`'s models, the separation of same-object pairs, and the dense
/// outputs on the object pixels.
pub fn evaluate(
    model: &CenterVoting,
    data: &CenterDataset,
    config: &CenterInference,
    match_radius_px: f64,
    device: &Device,
) -> crate::Result<CenterReport> {
    evaluate_each(model, data, config, match_radius_px, device, |_, _, _| {})
}

/// [`evaluate`], handing each sample's estimates and its share of the
/// wall time to `on_found` too (one inference for the scores and the
/// result rows).
pub fn evaluate_each(
    model: &CenterVoting,
    data: &CenterDataset,
    config: &CenterInference,
    match_radius_px: f64,
    device: &Device,
    mut on_found: impl FnMut(&CenterSample, &[CenterInstance], f64),
) -> crate::Result<CenterReport> {
    let (mut n, mut ok, mut missed, mut pairs, mut separated) =
        (0usize, 0usize, 0usize, 0usize, 0usize);
    let (mut object_pixels, mut right_class, mut cosine) = (0usize, 0usize, 0.0f64);
    let mut budget = [0usize; 4];
    let mut depth_errors = Vec::new();
    let (mut centre_errors, mut rotation_errors) = (Vec::new(), Vec::new());
    let mut depths = Vec::new();
    estimate_split(model, data, config, device, |s, out, found, time_s| {
        on_found(s, &found, time_s);
        let dense = dense_scores(s, out);
        object_pixels += dense.pixels;
        right_class += dense.right_class;
        cosine += dense.cosine_sum;
        let matched = match_instances(&s.instances, &found, match_radius_px);
        for (inst, m) in s.instances.iter().zip(&matched) {
            let Some(model_m) = data.models.get(usize::from(inst.class) - 1) else {
                continue;
            };
            n += 1;
            depths.push(inst.pose.translation.z);
            match m {
                Some(j) => {
                    let est = found[*j].pose;
                    let [as_estimated, stages @ ..] = stage_hits(&est, &inst.pose, model_m);
                    ok += usize::from(as_estimated);
                    for (count, hit) in budget.iter_mut().zip(stages) {
                        *count += usize::from(hit);
                    }
                    depth_errors
                        .push((found[*j].pose.translation.z - inst.pose.translation.z).abs());
                    centre_errors.push((found[*j].centre - inst.centre).norm());
                    rotation_errors.push(est.rotation_error_deg(&inst.pose));
                }
                None => missed += 1,
            }
        }
        for a in 0..s.instances.len() {
            for b in a + 1..s.instances.len() {
                if s.instances[a].class == s.instances[b].class {
                    pairs += 1;
                    if matched[a].is_some() && matched[b].is_some() {
                        separated += 1;
                    }
                }
            }
        }
    })?;
    let frac = |a: usize, b: usize| if b == 0 { 0.0 } else { a as f64 / b as f64 };
    let mean_depth = depths.iter().sum::<f64>() / depths.len().max(1) as f64;
    let always_mean: Vec<f64> = depths.iter().map(|z| (z - mean_depth).abs()).collect();
    Ok(CenterReport {
        instances: n,
        add_10: frac(ok, n),
        not_found: missed,
        pairs,
        pairs_separated: frac(separated, pairs),
        found: frac(n - missed, n),
        pixel_accuracy: frac(right_class, object_pixels),
        direction_cosine: if object_pixels == 0 {
            0.0
        } else {
            cosine / object_pixels as f64
        },
        median_depth_error_m: (!depth_errors.is_empty()).then(|| median(&depth_errors)),
        median_centre_error_px: (!centre_errors.is_empty()).then(|| median(&centre_errors)),
        median_rotation_error_deg: (!rotation_errors.is_empty()).then(|| median(&rotation_errors)),
        always_mean_depth_error_m: if always_mean.is_empty() {
            0.0
        } else {
            median(&always_mean)
        },
        budget: StageBudget {
            true_rotation: frac(budget[0], n),
            true_depth: frac(budget[1], n),
            true_centre: frac(budget[2], n),
            true_translation: frac(budget[3], n),
        },
    })
}

/// Whether ADD(-S) of estimate `est` against `truth` is below 10 % of the
/// diameter: as estimated, then with the true rotation, the true depth
/// (along the estimated centre's ray), the true centre (its ray at the
/// estimated depth), and the true translation ([`StageBudget`]).
pub fn stage_hits(est: &Pose, truth: &Pose, model: &ObjectModel) -> [bool; 5] {
    let within = |p: &Pose| add_or_add_s_m(p, truth, model) < 0.1 * model.diameter_m();
    let (t, t_true) = (est.translation, truth.translation);
    [
        *est,
        Pose::new(truth.rotation, t),
        Pose::new(est.rotation, t * (t_true.z / t.z)),
        Pose::new(est.rotation, t_true * (t.z / t_true.z)),
        Pose::new(est.rotation, t_true),
    ]
    .map(|p| within(&p))
}

/// The dense outputs of one sample on its object pixels.
struct DenseScores {
    pixels: usize,
    right_class: usize,
    cosine_sum: f64,
}

fn dense_scores(s: &CenterSample, out: &CenterHostOutput) -> DenseScores {
    let [w, h] = out.size;
    let plane = w * h;
    let classes = out.seg.len() / plane.max(1);
    let mut d = DenseScores {
        pixels: 0,
        right_class: 0,
        cosine_sum: 0.0,
    };
    for q in 0..plane.min(s.instance_map.len()) {
        let Some(inst) = usize::from(s.instance_map[q])
            .checked_sub(1)
            .and_then(|i| s.instances.get(i))
        else {
            continue;
        };
        let class = usize::from(inst.class);
        d.pixels += 1;
        let logit = |c: usize| out.seg[c * plane + q];
        let best = (0..classes)
            .max_by(|&a, &b| logit(a).total_cmp(&logit(b)))
            .unwrap_or(0);
        if best == class {
            d.right_class += 1;
        }
        let block = match out.layout {
            posekit_models::CenterHeadLayout::ClassSpecific => class - 1,
            posekit_models::CenterHeadLayout::ClassAgnostic => 0,
        };
        let (vx, vy) = (
            f64::from(out.directions[2 * block * plane + q]),
            f64::from(out.directions[(2 * block + 1) * plane + q]),
        );
        let t = inst.centre - nalgebra::Point2::new((q % w) as f64, (q / w) as f64);
        let norm = (vx * vx + vy * vy).sqrt() * t.norm();
        if norm > 1e-12 && norm.is_finite() {
            d.cosine_sum += (vx * t.x + vy * t.y) / norm;
        }
    }
    d
}
