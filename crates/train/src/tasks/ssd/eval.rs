use burn::tensor::Device;
use posekit_metrics::{DetectionEvaluator, DetectionReport};
use posekit_models::ssd::{DefaultBoxes, PostprocessConfig, Ssd300};

use posekit_models::ssd::{detect_batch, image_tensor};

use super::data::{DetectionDataConfig, DetectionDataset, DetectionSample, DetectionWindow};
use crate::error::{Result, TrainError};

/// AP at IoU 0.5 of `model` on the evaluation windows of `data`
/// ([`DetectionSample::tiles`]), in batches of `batch_size`.
pub fn evaluate_detections(
    model: &Ssd300,
    data: &DetectionDataset,
    config: &DetectionDataConfig,
    priors: &DefaultBoxes,
    post: &PostprocessConfig,
    batch_size: usize,
    device: &Device,
) -> Result<DetectionReport> {
    let metric_err = |e: posekit_metrics::MetricsError| TrainError::Config {
        field: "evaluation".into(),
        reason: e.to_string(),
    };
    let mut ev = DetectionEvaluator::new(model.num_classes, 0.5).map_err(metric_err)?;
    // Windows are cut a batch at a time, not all at once.
    let corners: Vec<(&DetectionSample, (usize, usize))> = data
        .samples
        .iter()
        .flat_map(|s| s.tile_corners().into_iter().map(move |c| (s, c)))
        .collect();
    for chunk in corners.chunks(batch_size.max(1)) {
        let windows: Vec<DetectionWindow> = chunk
            .iter()
            .map(|(s, (x, y))| s.window(*x, *y, config))
            .collect();
        let rgb: Vec<&[u8]> = windows.iter().map(|w| w.rgb.as_slice()).collect();
        let dets = detect_batch(model, image_tensor(&rgb, None, device), priors, post)?;
        for (w, d) in windows.iter().zip(dets) {
            ev.update(&d, &w.targets).map_err(metric_err)?;
        }
    }
    let mut report = ev.compute();
    // The background has no ground truth; drop its empty slot.
    if !report.per_class.is_empty() {
        report.per_class.remove(0);
    }
    Ok(report)
}
