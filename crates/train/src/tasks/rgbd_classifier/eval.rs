use std::path::Path;

use burn::nn::loss::CrossEntropyLossConfig;
use burn::tensor::Device;
use posekit_models::RgbdClassifier;
use posekit_models::rgbd_classifier::ClassPrediction;
use serde::Serialize;

use super::data::{ClassifierDataset, make_batch};
use crate::error::Result;
use crate::trainer::host_values;

/// Accuracy figures of a classifier on a dataset.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ClassifierReport {
    /// Share of correct predictions.
    pub accuracy: f64,
    /// Per class: share of its samples predicted correctly (`NaN` for a
    /// class without samples).
    pub per_class: Vec<f64>,
    /// `confusion[truth][predicted]` counts.
    pub confusion: Vec<Vec<usize>>,
    /// Mean cross-entropy.
    pub loss: f64,
}

impl ClassifierReport {
    /// A Markdown table: one row per class (named by `names[class]`, or its
    /// index where `names` is short), then all samples.
    pub fn to_markdown(&self, names: &[String]) -> String {
        let mut s = String::from("| class | crops | accuracy |\n|---|---|---|\n");
        for (c, row) in self.confusion.iter().enumerate() {
            let name = names.get(c).cloned().unwrap_or_else(|| c.to_string());
            let n: usize = row.iter().sum();
            s.push_str(&format!(
                "| {name} | {n} | {:.1}% |\n",
                self.per_class[c] * 100.0
            ));
        }
        s.push_str(&format!(
            "| **all** | {} | {:.1}% |\n",
            self.confusion.iter().flatten().sum::<usize>(),
            self.accuracy * 100.0
        ));
        s
    }

    /// Accuracy over the samples of the classes in `classes`, counting a
    /// prediction as correct only when it is the true class.
    pub fn accuracy_over(&self, classes: &[usize]) -> f64 {
        let (mut right, mut all) = (0usize, 0usize);
        for &c in classes {
            if let Some(row) = self.confusion.get(c) {
                right += row.get(c).copied().unwrap_or(0);
                all += row.iter().sum::<usize>();
            }
        }
        if all == 0 {
            f64::NAN
        } else {
            right as f64 / all as f64
        }
    }
}

/// The predicted class of every crop of `data`, in order (batches of 64).
pub fn predict(
    model: &RgbdClassifier,
    data: &ClassifierDataset,
    device: &Device,
) -> Result<Vec<ClassPrediction>> {
    Ok(posekit_models::rgbd_classifier::predict(
        model,
        &data.samples,
        data.crop_size,
        device,
    )?)
}

/// Writes predictions as CSV: `scene_id,im_id,instance,obj_id,label_obj_id,
/// predicted_obj_id,probability` (`obj_id` = the annotated object,
/// `label_obj_id` = the object its view is labelled as, see
/// [`ViewLabels`](super::ViewLabels)).
pub fn write_predictions_csv(
    path: &Path,
    data: &ClassifierDataset,
    predictions: &[ClassPrediction],
    class_ids: &[u32],
) -> Result<()> {
    let id = |c: usize| class_ids.get(c).copied().unwrap_or(0);
    let mut text =
        String::from("scene_id,im_id,instance,obj_id,label_obj_id,predicted_obj_id,probability\n");
    for (s, p) in data.samples.iter().zip(predictions) {
        let (scene, im, inst) = s.source;
        text.push_str(&format!(
            "{scene},{im},{inst},{},{},{},{:.6}\n",
            s.obj_id,
            id(s.label),
            id(p.class),
            p.probability
        ));
    }
    crate::files::write_atomic(path, text.as_bytes())
}

/// Runs `model` over `data` in batches of 64.
pub fn evaluate(
    model: &RgbdClassifier,
    data: &ClassifierDataset,
    num_classes: usize,
    device: &Device,
) -> Result<ClassifierReport> {
    let mut confusion = vec![vec![0usize; num_classes]; num_classes];
    let mut loss_sum = 0.0;
    let ce = CrossEntropyLossConfig::new().init(device);
    let all: Vec<usize> = (0..data.samples.len()).collect();
    for chunk in all.chunks(64) {
        let batch = make_batch(data, chunk, None, device);
        let logits = model.forward(batch.color, batch.depth).logits;
        let loss = ce.forward(logits.clone(), batch.labels.clone());
        loss_sum += crate::trainer::scalar(&loss, "the validation loss")? * chunk.len() as f64;
        let predicted: Vec<i64> = host_values(logits.argmax(1).into_data(), "predictions")?;
        for (&i, &p) in chunk.iter().zip(&predicted) {
            let truth = data.samples[i].label;
            if truth < num_classes && (p as usize) < num_classes {
                confusion[truth][p as usize] += 1;
            }
        }
    }
    let total: usize = confusion.iter().flatten().sum();
    let right: usize = (0..num_classes).map(|c| confusion[c][c]).sum();
    let per_class = confusion
        .iter()
        .enumerate()
        .map(|(c, row)| {
            let n: usize = row.iter().sum();
            if n == 0 {
                f64::NAN
            } else {
                row[c] as f64 / n as f64
            }
        })
        .collect();
    Ok(ClassifierReport {
        accuracy: if total == 0 {
            f64::NAN
        } else {
            right as f64 / total as f64
        },
        per_class,
        confusion,
        loss: if total == 0 {
            f64::NAN
        } else {
            loss_sum / total as f64
        },
    })
}
