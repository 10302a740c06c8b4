//! What several training tasks share: the colour input's ImageNet
//! normalisation, the cross-entropy's class weights, the display names of
//! a run's classes, and whole frames resampled to the input size with
//! their instances.

use std::path::Path;

use posekit_data::bop::BopDataset;
use serde::{Deserialize, Serialize};

use crate::error::Result;

pub use posekit_models::input::{IMAGENET_MEAN, IMAGENET_STD, extend_imagenet_planes};

/// Class weights of the cross-entropy.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ClassWeighting {
    /// Every pixel counts the same. \[PAPER\] Eq. (1) has no weights.
    #[default]
    Uniform,
    /// SegNet's median-frequency balancing: `w_c = median(f) / f_c`, with
    /// `f_c` the share of class `c` among the pixels of the training frames
    /// where `c` appears. \[EXT\]
    MedianFrequency,
    /// The square root of the median-frequency weights,
    /// `w_c = √(median(f) / f_c)`: the rare classes still weigh more than
    /// the background, but by far less, so the network trades fewer false
    /// positives for its recall (with the full weights the background of
    /// these frames counts 1/40 of an object pixel, and the objects'
    /// masks come out too large). \[EXT\]
    SqrtMedianFrequency,
}

/// The class weights of `labels` (one label map per frame) over
/// `num_classes` classes; a class that never appears gets weight 1.
pub fn class_weights(weighting: ClassWeighting, labels: &[&[u8]], num_classes: usize) -> Vec<f32> {
    if weighting == ClassWeighting::Uniform {
        return vec![1.0; num_classes];
    }
    let mut pixels = vec![0u64; num_classes];
    let mut present_in = vec![0u64; num_classes];
    for map in labels {
        let mut here = vec![0u64; num_classes];
        for &l in *map {
            if let Some(h) = here.get_mut(usize::from(l)) {
                *h += 1;
            }
        }
        for c in 0..num_classes {
            if here[c] > 0 {
                pixels[c] += here[c];
                present_in[c] += map.len() as u64;
            }
        }
    }
    let freq: Vec<Option<f64>> = (0..num_classes)
        .map(|c| (pixels[c] > 0).then(|| pixels[c] as f64 / present_in[c] as f64))
        .collect();
    let mut seen: Vec<f64> = freq.iter().flatten().copied().collect();
    if seen.is_empty() {
        return vec![1.0; num_classes];
    }
    seen.sort_by(f64::total_cmp);
    let median = if seen.len() % 2 == 1 {
        seen[seen.len() / 2]
    } else {
        0.5 * (seen[seen.len() / 2 - 1] + seen[seen.len() / 2])
    };
    let power = if weighting == ClassWeighting::SqrtMedianFrequency {
        0.5
    } else {
        1.0
    };
    freq.iter()
        .map(|f| f.map_or(1.0, |f| (median / f).powf(power) as f32))
        .collect()
}

/// Whether the dataset at `root` has frames in `split`: the one rule every
/// task applies to its validation split. An empty name, or a split the
/// dataset does not have, means no validation (the latest checkpoint is
/// then also the best).
pub fn has_split(root: &Path, split: &str) -> bool {
    !split.is_empty()
        && BopDataset::open(root)
            .and_then(|ds| ds.scene_ids(split))
            .is_ok_and(|s| !s.is_empty())
}

/// Display names of classes: the dataset catalog's name of each object id
/// (`posekit_objects.json`), else `object ID`.
pub fn class_names(data: &Path, class_ids: &[u32]) -> Result<Vec<String>> {
    let catalog = BopDataset::open(data)?.catalog()?.unwrap_or_default();
    Ok(class_ids.iter().map(|&id| catalog.name(id)).collect())
}

/// A whole frame resampled to the network's input size with its visible
/// instances of the run's objects: the keypoint- and centre-voting tasks'
/// samples.
pub(crate) struct ResampledFrame<T> {
    /// Colour, depth, masks and intrinsics at the input size.
    pub crop: posekit_data::targets::Crop,
    /// Instance of every pixel (0 = none, `i + 1` = `kept[i]`).
    pub instance_map: Vec<u8>,
    /// The kept instances: class (1-based), visible pixels, and what
    /// `payload` made of them.
    pub kept: Vec<(u8, usize, T)>,
}

/// Resamples `frame` to `width × height` and keeps each instance of an
/// object of `class_ids` with a visible mask of at least `min_pixels`
/// pixels for which `payload(class index, instance, crop intrinsics)`
/// gives a value (at most 254, the instance map's range).
pub(crate) fn resample_frame<T>(
    frame: &posekit_data::bop::Frame,
    class_ids: &[u32],
    [width, height]: [usize; 2],
    min_pixels: usize,
    mut payload: impl FnMut(
        usize,
        &posekit_data::bop::Instance,
        &posekit_geometry::Intrinsics,
    ) -> Option<T>,
) -> crate::Result<ResampledFrame<T>> {
    let crop = posekit_data::targets::resize_frame(frame, width, height)?;
    let mut instance_map = vec![0u8; width * height];
    let mut kept = Vec::new();
    for (inst, mask) in frame.instances.iter().zip(&crop.masks) {
        let Some(class) = class_ids.iter().position(|&o| o == inst.obj_id) else {
            continue;
        };
        let pixels = mask.count();
        if inst.mask_visib.is_none() || pixels < min_pixels {
            continue;
        }
        if kept.len() == 254 {
            break;
        }
        let Some(value) = payload(class, inst, &crop.intrinsics) else {
            continue;
        };
        let slot = kept.len() as u8 + 1;
        for (v, _) in instance_map.iter_mut().zip(&mask.data).filter(|p| *p.1) {
            *v = slot;
        }
        kept.push((class as u8 + 1, pixels, value));
    }
    Ok(ResampledFrame {
        crop,
        instance_map,
        kept,
    })
}

/// The class of every pixel of an instance map (0 = none, `i + 1` =
/// instance `i`, whose class is `classes[i]`).
pub(crate) fn instance_classes(instance_map: &[u8], classes: &[u8]) -> Vec<u8> {
    instance_map
        .iter()
        .map(|&v| match usize::from(v) {
            0 => 0,
            t => classes[t - 1],
        })
        .collect()
}

/// One loss term of a batch and the size of its gradient.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LossTermGradient {
    /// The term's name, as the task's loss names it.
    pub term: &'static str,
    /// Its weighted value.
    pub value: f64,
    /// The L2 norm of its gradient on the feature map the heads share.
    pub feature_grad_norm: f64,
}

/// Each of `terms` on the shared feature map `features` (detached; on an
/// autodiff device) and the L2 norm of its gradient there: `loss_of(leaf,
/// term)` computes the weighted term from the heads on `leaf`, and says
/// whether it depends on them (a term switched off is a constant).
///
/// # Errors
/// The first error `loss_of` returns.
pub fn term_gradients<E>(
    features: burn::tensor::Tensor<4>,
    terms: &[&'static str],
    mut loss_of: impl FnMut(
        burn::tensor::Tensor<4>,
        &str,
    ) -> std::result::Result<(burn::tensor::Tensor<1>, bool), E>,
) -> std::result::Result<Vec<LossTermGradient>, E> {
    terms
        .iter()
        .map(|&term| {
            let leaf = features.clone().require_grad();
            let (t, depends) = loss_of(leaf.clone(), term)?;
            let value = f64::from(t.clone().into_scalar::<f32>());
            let feature_grad_norm = if depends {
                let grads = t.backward();
                leaf.grad(&grads).map_or(0.0, |g| {
                    f64::from(g.square().sum().sqrt().into_scalar::<f32>())
                })
            } else {
                0.0
            };
            Ok(LossTermGradient {
                term,
                value,
                feature_grad_norm,
            })
        })
        .collect()
}
