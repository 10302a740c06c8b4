use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::Device;
use posekit_data::bop::BopDataset;
use posekit_metrics::confusion::{ConfusionMatrix, SegmentationReport};
use posekit_metrics::mask_similarity::{MaskSimilarity, MaskSimilarityMean, mask_similarity};
use posekit_models::segmentation::class_map;
use rand::{SeedableRng, rngs::StdRng};

use super::RgbdSegmenter;
use super::data::{SegDataset, SegFrame, make_batch};
use crate::error::{Result, TrainError};
use crate::tasks::common::class_names;

const EVAL_BATCH: usize = 4;

/// Class maps of frames `indices` at their own size (logits resized
/// bilinearly before the arg-max).
pub fn predict_frames<M: RgbdSegmenter>(
    model: &M,
    data: &SegDataset,
    indices: &[usize],
    device: &Device,
) -> Result<Vec<Vec<u8>>> {
    let mut out = Vec::with_capacity(indices.len());
    let mut rng = StdRng::seed_from_u64(0);
    for chunk in indices.chunks(EVAL_BATCH) {
        let batch = make_batch(data, chunk, None, &mut rng, device);
        let logits = model.logits(batch.rgb, batch.depth);
        let [_, c, h, w] = logits.dims();
        if c != data.num_classes() {
            return Err(TrainError::Config {
                field: "model.num_classes".into(),
                reason: format!(
                    "the network has {c} classes, the frames {} (objects + background)",
                    data.num_classes()
                ),
            });
        }
        for (k, &i) in chunk.iter().enumerate() {
            let [fw, fh] = data.frames[i].full_size;
            let one = logits.clone().slice([k..k + 1, 0..c, 0..h, 0..w]);
            out.push(class_map(one, [fw, fh])?);
        }
    }
    Ok(out)
}

/// Runs `model` over every frame of `data` (which must keep its full-size
/// labels), counts the confusion of each class map with the labels, and
/// hands each frame and its class map to `each`.
pub(super) fn confusion_over<M: RgbdSegmenter>(
    model: &M,
    data: &SegDataset,
    device: &Device,
    mut each: impl FnMut(&SegFrame, &[u8]) -> Result<()>,
) -> Result<ConfusionMatrix> {
    let mut cm = ConfusionMatrix::new(data.num_classes()).map_err(|e| TrainError::Config {
        field: "objects".into(),
        reason: e.to_string(),
    })?;
    let all: Vec<usize> = (0..data.frames.len()).collect();
    for chunk in all.chunks(EVAL_BATCH * 4) {
        let preds = predict_frames(model, data, chunk, device)?;
        for (&i, pred) in chunk.iter().zip(preds) {
            let f = &data.frames[i];
            let Some(gt) = &f.full_labels else {
                return Err(TrainError::Config {
                    field: "evaluation".into(),
                    reason: format!(
                        "scene {} image {}: the set was loaded without full-size labels",
                        f.source.0, f.source.1
                    ),
                });
            };
            let gt: Vec<usize> = gt.iter().map(|&v| usize::from(v)).collect();
            let p: Vec<usize> = pred.iter().map(|&v| usize::from(v)).collect();
            cm.update(&gt, &p, None).map_err(|e| TrainError::Tensor {
                what: "class maps",
                reason: e.to_string(),
            })?;
            each(f, &pred)?;
        }
    }
    Ok(cm)
}

/// mIoU / mPA of `model` on every frame of `data` (which must keep its
/// full-size labels), with `names` for the report's rows.
pub fn evaluate<M: RgbdSegmenter>(
    model: &M,
    data: &SegDataset,
    names: &[String],
    device: &Device,
) -> Result<SegmentationReport> {
    Ok(confusion_over(model, data, device, |_, _| Ok(()))?.segmentation_report(names))
}

/// [`evaluate`] and the mean label-image similarity scores of the frames
/// (the three-stream paper's segmentation metrics, on the class maps at the
/// frames' own size; `None` for an empty set).
pub fn evaluate_with_similarity<M: RgbdSegmenter>(
    model: &M,
    data: &SegDataset,
    names: &[String],
    device: &Device,
) -> Result<(SegmentationReport, Option<MaskSimilarity>)> {
    let mut similarity = MaskSimilarityMean::default();
    let cm = confusion_over(model, data, device, |f, pred| {
        similarity.push(&frame_similarity(f, pred)?);
        Ok(())
    })?;
    Ok((cm.segmentation_report(names), similarity.mean()))
}

/// The similarity scores of one predicted class map against the frame's
/// full-size labels.
pub(super) fn frame_similarity(f: &SegFrame, pred: &[u8]) -> Result<MaskSimilarity> {
    let [w, h] = f.full_size;
    let truth = f.full_labels.as_deref().unwrap_or_default();
    mask_similarity(pred, truth, w, h).map_err(|e| TrainError::Tensor {
        what: "class maps",
        reason: format!("scene {} image {}: {e}", f.source.0, f.source.1),
    })
}

/// Report row names: `background`, then the objects' names.
/// Row names of a report: the background, then each class's object, with
/// the objects merged into it (`mug/cup`).
pub(crate) fn report_names(
    data: &Path,
    class_ids: &[u32],
    aliases: &BTreeMap<u32, u32>,
) -> Result<Vec<String>> {
    let mut names = vec!["background".to_string()];
    for (&id, name) in class_ids.iter().zip(class_names(data, class_ids)?) {
        let merged: Vec<u32> = aliases
            .iter()
            .filter(|(_, t)| **t == id)
            .map(|(o, _)| *o)
            .collect();
        let mut name = name;
        for other in class_names(data, &merged)? {
            name = format!("{name}/{other}");
        }
        names.push(name);
    }
    Ok(names)
}

/// The look-alike pairs of a dataset's catalogue among `class_ids`, as
/// aliases: the object with the part → its twin without it.
pub fn look_alike_aliases(ds: &BopDataset, class_ids: &[u32]) -> Result<BTreeMap<u32, u32>> {
    let catalog = ds.catalog()?.unwrap_or_default();
    Ok(catalog
        .look_alikes
        .iter()
        .filter(|l| class_ids.contains(&l.object) && class_ids.contains(&l.twin))
        .map(|l| (l.object, l.twin))
        .collect())
}
