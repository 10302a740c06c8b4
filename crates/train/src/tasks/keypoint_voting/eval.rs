use burn::tensor::Device;
use nalgebra::Point3;
use posekit_metrics::pose_errors::{add_or_add_s_m, proj_2d_px};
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
            each(s, poses, t.elapsed().as_secs_f64() / chunk.len() as f64);
        }
    }
    Ok(())
}

/// Estimates every sample of `data` with the object keypoints `keypoints`
/// and scores the instances against `data`'s models (one per object and
/// frame: the first of each; PVNet's single-instance setting).
pub fn evaluate(
    model: &KeypointVoting,
    data: &KeypointDataset,
    keypoints: &[Vec<Point3<f64>>],
    config: &KeypointInference,
    device: &Device,
) -> Result<KeypointReport> {
    let (mut n, mut add_ok, mut proj_ok, mut missed) = (0usize, 0usize, 0usize, 0usize);
    estimate_split(model, data, keypoints, config, device, |s, poses, _| {
        let mut seen = std::collections::BTreeSet::new();
        for inst in s.instances.iter().filter(|t| seen.insert(t.class)) {
            let class = usize::from(inst.class) - 1;
            let Some(model_m) = data.models.get(class) else {
                continue;
            };
            n += 1;
            match &poses[class] {
                Ok(est) => {
                    let d = add_or_add_s_m(&est.pose, &inst.pose, model_m);
                    add_ok += usize::from(d < 0.1 * model_m.diameter_m());
                    let px = proj_2d_px(&est.pose, &inst.pose, model_m, &s.intrinsics)
                        .unwrap_or(f64::INFINITY);
                    // Pixels of the input; the frame's are 1/scale.
                    proj_ok += usize::from(px / s.scale < 5.0);
                }
                Err(_) => missed += 1,
            }
        }
    })?;
    let frac = |k: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Ok(KeypointReport {
        instances: n,
        add_10: frac(add_ok),
        proj_5px: frac(proj_ok),
        not_found: missed,
    })
}
