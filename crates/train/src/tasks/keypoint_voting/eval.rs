use burn::tensor::Device;
use nalgebra::Point3;
use posekit_metrics::pose_errors::{add_or_add_s_m, proj_2d_px};
use posekit_metrics::pose_eval::median;
use posekit_models::KeypointVoting;
use rand::{SeedableRng, rngs::StdRng};
use serde::Serialize;

use super::data::{KeypointDataset, KeypointSample, make_batch};
use crate::error::Result;
use crate::trainer::host_values;
use posekit_models::keypoint_voting::decode::{
    HostOutput, KeypointInference, KeypointPose, NotFound, estimate_poses,
};

/// Runs `model` on samples `indices` and moves its outputs to the host.
pub fn host_outputs(
    model: &KeypointVoting,
    data: &KeypointDataset,
    indices: &[usize],
    device: &Device,
) -> Result<Vec<HostOutput>> {
    let mut rng = StdRng::seed_from_u64(0);
    let batch = make_batch(data, indices, None, &mut rng, device);
    let out = model.forward(batch.rgb);
    let [b, c, h, w] = out.seg.dims();
    let v = out.vectors.dims()[1];
    let seg: Vec<f32> = host_values(out.seg.into_data(), "class logits")?;
    let vectors: Vec<f32> = host_values(out.vectors.into_data(), "direction vectors")?;
    Ok((0..b)
        .map(|n| HostOutput {
            size: [w, h],
            seg: seg[n * c * h * w..(n + 1) * c * h * w].to_vec(),
            vectors: vectors[n * v * h * w..(n + 1) * v * h * w].to_vec(),
        })
        .collect())
}

/// Accuracy of a set of estimates against the ground truth.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct KeypointReport {
    /// Instances scored.
    pub instances: usize,
    /// ADD(-S) below 10 % of the diameter, fraction.
    pub add_10: f64,
    /// 2D projection error below 5 px (at the frame's own resolution),
    /// fraction.
    pub proj_5px: f64,
    /// Instances with no pose.
    pub not_found: usize,
    /// Mean cosine between the predicted and the true direction to each
    /// keypoint over the scored instances' visible pixels (1 = every
    /// vector points at its keypoint; 0 = no better than chance).
    pub direction_cosine: f64,
    /// Median distance of a voted keypoint from its true position, pixels
    /// of the frame, over the found instances' keypoints (`NaN` when none
    /// was found).
    pub median_keypoint_px: f64,
    /// Share of the scored instances' visible pixels that the network gives
    /// their class.
    pub mask_recall: f64,
    /// Share of the pixels the network gives a scored instance's class that
    /// are that instance's.
    pub mask_precision: f64,
}

/// Runs `model` over every sample of `data` (batches of 4) and hands each
/// sample, its pose per class (from the object keypoints `keypoints`) and
/// its share of the batch's wall time to `each`.
pub fn estimate_split(
    model: &KeypointVoting,
    data: &KeypointDataset,
    keypoints: &[Vec<Point3<f64>>],
    config: &KeypointInference,
    device: &Device,
    mut each: impl FnMut(&KeypointSample, Vec<std::result::Result<KeypointPose, NotFound>>, f64),
) -> Result<()> {
    estimate_split_outputs(model, data, keypoints, config, device, |s, _, poses, t| {
        each(s, poses, t)
    })
}

/// [`estimate_split`], also handing `each` the network's outputs.
fn estimate_split_outputs(
    model: &KeypointVoting,
    data: &KeypointDataset,
    keypoints: &[Vec<Point3<f64>>],
    config: &KeypointInference,
    device: &Device,
    mut each: impl FnMut(
        &KeypointSample,
        &HostOutput,
        Vec<std::result::Result<KeypointPose, NotFound>>,
        f64,
    ),
) -> Result<()> {
    let all: Vec<usize> = (0..data.samples.len()).collect();
    for chunk in all.chunks(4) {
        let t = std::time::Instant::now();
        let outs = host_outputs(model, data, chunk, device)?;
        for (out, &i) in outs.iter().zip(chunk) {
            let s = &data.samples[i];
            // Seeded per frame, as `posekit_models::keypoint_voting::Trained`
            // is: a frame's poses do not depend on the frames before it.
            let mut rng = StdRng::seed_from_u64(0);
            let poses = estimate_poses(out, keypoints, &s.intrinsics, config, &mut rng);
            each(
                s,
                out,
                poses,
                t.elapsed().as_secs_f64() / chunk.len() as f64,
            );
        }
    }
    Ok(())
}

/// Estimates every sample of `data` with the object keypoints `keypoints`
/// and scores the instances against `data`'s models (one per object and
/// frame: the first of each; PVNet's single-instance setting), with the
/// direction field's agreement and the voted keypoints' error.
pub fn evaluate(
    model: &KeypointVoting,
    data: &KeypointDataset,
    keypoints: &[Vec<Point3<f64>>],
    config: &KeypointInference,
    device: &Device,
) -> Result<KeypointReport> {
    evaluate_each(model, data, keypoints, config, device, |_, _, _| {})
}

/// [`evaluate`], also handing each sample, its poses and its share of the
/// wall time to `each` (as [`estimate_split`] does), in one pass.
pub fn evaluate_each(
    model: &KeypointVoting,
    data: &KeypointDataset,
    keypoints: &[Vec<Point3<f64>>],
    config: &KeypointInference,
    device: &Device,
    mut each: impl FnMut(&KeypointSample, &[std::result::Result<KeypointPose, NotFound>], f64),
) -> Result<KeypointReport> {
    let (mut n, mut add_ok, mut proj_ok, mut missed) = (0usize, 0usize, 0usize, 0usize);
    let (mut cos_sum, mut cos_n) = (0.0f64, 0usize);
    // Visible pixels, pixels given the class, and both, pooled.
    let (mut visible, mut given, mut both) = (0usize, 0usize, 0usize);
    let mut kp_errors: Vec<f64> = Vec::new();
    estimate_split_outputs(
        model,
        data,
        keypoints,
        config,
        device,
        |s, out, poses, t| {
            each(s, &poses, t);
            let mut seen = std::collections::BTreeSet::new();
            for (slot, inst) in s.instances.iter().enumerate() {
                if !seen.insert(inst.class) {
                    continue;
                }
                let class = usize::from(inst.class) - 1;
                let Some(model_m) = data.models.get(class) else {
                    continue;
                };
                n += 1;
                let (sum, count) = direction_agreement(s, out, slot, class);
                cos_sum += sum;
                cos_n += count;
                let [v, g, b] = mask_overlap(s, out, slot, class);
                visible += v;
                given += g;
                both += b;
                match &poses[class] {
                    Ok(est) => {
                        let d = add_or_add_s_m(&est.pose, &inst.pose, model_m);
                        add_ok += usize::from(d < 0.1 * model_m.diameter_m());
                        let px = proj_2d_px(&est.pose, &inst.pose, model_m, &s.intrinsics)
                            .unwrap_or(f64::INFINITY);
                        // Pixels of the input; the frame's are 1/scale.
                        proj_ok += usize::from(px / s.scale < 5.0);
                        kp_errors.extend(
                            est.keypoints
                                .iter()
                                .zip(&inst.keypoints)
                                .map(|(a, b)| (a - b).norm() / s.scale),
                        );
                    }
                    Err(_) => missed += 1,
                }
            }
        },
    )?;
    let frac = |k: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Ok(KeypointReport {
        instances: n,
        add_10: frac(add_ok),
        proj_5px: frac(proj_ok),
        not_found: missed,
        direction_cosine: if cos_n == 0 {
            0.0
        } else {
            cos_sum / cos_n as f64
        },
        median_keypoint_px: median(&kp_errors),
        mask_recall: both as f64 / visible.max(1) as f64,
        mask_precision: both as f64 / given.max(1) as f64,
    })
}

/// Instance `slot`'s visible pixels, the pixels whose arg-max class is
/// `class + 1`, and the pixels in both.
pub(super) fn mask_overlap(
    s: &KeypointSample,
    out: &HostOutput,
    slot: usize,
    class: usize,
) -> [usize; 3] {
    let [w, h] = out.size;
    let plane = w * h;
    let classes = out.seg.len() / plane.max(1);
    let tag = u8::try_from(slot + 1).unwrap_or(u8::MAX);
    let mut counts = [0usize; 3];
    for q in 0..plane.min(s.instance_map.len()) {
        let arg = (0..classes)
            .max_by(|&a, &b| out.seg[a * plane + q].total_cmp(&out.seg[b * plane + q]))
            .unwrap_or(0);
        let (is, given) = (s.instance_map[q] == tag, arg == class + 1);
        counts[0] += usize::from(is);
        counts[1] += usize::from(given);
        counts[2] += usize::from(is && given);
    }
    counts
}

/// The sum and count of the cosines between the predicted vectors of
/// `class` and the true directions to instance `slot`'s keypoints, over
/// its visible pixels and keypoints (a zero vector counts 0).
pub(super) fn direction_agreement(
    s: &KeypointSample,
    out: &HostOutput,
    slot: usize,
    class: usize,
) -> (f64, usize) {
    let [w, h] = out.size;
    let plane = w * h;
    let kps = &s.instances[slot].keypoints;
    let k = kps.len();
    let (mut sum, mut count) = (0.0, 0);
    let tag = u8::try_from(slot + 1).unwrap_or(u8::MAX);
    for q in (0..plane.min(s.instance_map.len())).filter(|&q| s.instance_map[q] == tag) {
        let (px, py) = ((q % w) as f64, (q / w) as f64);
        for (j, kp) in kps.iter().enumerate() {
            let at = (class * 2 * k + 2 * j) * plane + q;
            let (vx, vy) = (
                f64::from(out.vectors[at]),
                f64::from(out.vectors[at + plane]),
            );
            let (dx, dy) = (kp.x - px, kp.y - py);
            let norms = (vx * vx + vy * vy).sqrt() * (dx * dx + dy * dy).sqrt();
            if norms > 1e-12 {
                sum += (vx * dx + vy * dy) / norms;
            }
            count += 1;
        }
    }
    (sum, count)
}
