//! Training and evaluating the two-branch RGB-D segmentation U-Net
//! ([`posekit_models::RgbdUnet`], shared/specs/seed-000-spec.md §3.3), and
//! through the same functions and types any [`RgbdSegmenter`]: the
//! seed-001 three-stream network trains here too
//! ([`super::three_stream`]).
//!
//! A sample is one whole frame resampled to the input size: colour
//! (bilinear), depth (nearest: depth is never interpolated across edges)
//! and the label map built from the visible masks (nearest). Class 0 is the
//! background; class `k ≥ 1` is the `k`-th object of the run (objects of the
//! frame that are not in the run count as background).
//!
//! Depth goes to the network as one channel, `(z − offset) / scale` with `z`
//! in metres ([`SegInputConfig`]); pixels without depth are 0. \[VAGUE\]: the
//! paper does not give its depth encoding.
//!
//! The loss is per-pixel softmax cross-entropy, optionally class-weighted
//! ([`ClassWeighting`]). **NOTE:** the paper's Eq. (1) takes the log of the
//! ground truth and is a plain sum; this is the corrected, standard one-hot
//! cross-entropy with the mean over pixels (spec §4.1, erratum 1).
//!
//! Evaluation is the paper's: mIoU and mPA over all classes, background
//! included (spec §7.1), at the frame's own resolution: the logits are
//! resized bilinearly to the frame size before the arg-max, so the figures
//! do not depend on the input size the network ran at.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::tensor::activation::softmax;
use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, Frame};
use posekit_data::image_io::{RgbImage, write_labels};
use posekit_data::targets::{crop_frame, label_map};
use posekit_metrics::confusion::{ConfusionMatrix, SegmentationReport};
use posekit_metrics::mask_similarity::{MaskSimilarity, MaskSimilarityMean, mask_similarity};
use posekit_models::{RgbdUnet, RgbdUnetConfig, ThreeStreamSeg, ThreeStreamSegConfig};
use posekit_nn::blocks::{ResizeMode, resize};
use posekit_nn::losses::{CrossEntropy2dConfig, cross_entropy_2d, soft_dice_loss};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use super::densefusion::{IMAGENET_MEAN, IMAGENET_STD};
use super::rgbd_classifier::class_names;
use crate::error::{Result, TrainError};
use crate::trainer::{LrSchedule, Stage, TrainConfig, TrainTask, host_values};

/// The validation metric that selects the best checkpoint: mIoU (fraction).
pub const MIOU_METRIC: &str = "miou";

/// A network that segments RGB-D frames: ImageNet-normalised colour and
/// one depth channel in, per-pixel class logits out. Every function and
/// type of this module works with any of them: the two-branch U-Net
/// (seed 000) and the three-stream CM/CL network (seed 001).
pub trait RgbdSegmenter: Module {
    /// # Shapes
    /// - rgb `[B, 3, H, W]`, depth `[B, 1, H, W]`
    /// - output `[B, C, H, W]`
    fn logits(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<4>;
}

impl RgbdSegmenter for RgbdUnet {
    fn logits(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<4> {
        self.forward(rgb, depth)
    }
}

impl RgbdSegmenter for ThreeStreamSeg {
    fn logits(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<4> {
        self.forward(rgb, depth)
    }
}

/// The config of an [`RgbdSegmenter`] as a run stores it: its class count
/// is set from the run's objects.
pub trait SegmenterConfig:
    Clone + std::fmt::Debug + Serialize + serde::de::DeserializeOwned + Send + Sync + 'static
{
    /// The network it builds.
    type Model: RgbdSegmenter;
    /// Classes, background included (0: not set yet).
    fn num_classes(&self) -> usize;
    /// The same config for `classes` classes.
    fn with_classes(&self, classes: usize) -> Self;
    /// The config's problems, as one message.
    fn check(&self) -> std::result::Result<(), String>;
    /// Builds the network.
    fn build(&self, device: &Device) -> Self::Model;
    /// The name runs of this network are stored under (`config.json`'s
    /// task kind, in error messages).
    fn kind() -> &'static str;
    /// The smallest input side the network takes (default 1).
    fn min_input_side(&self) -> usize {
        1
    }
}

impl SegmenterConfig for RgbdUnetConfig {
    type Model = RgbdUnet;
    fn num_classes(&self) -> usize {
        self.num_classes
    }
    fn with_classes(&self, classes: usize) -> Self {
        let mut c = self.clone();
        c.num_classes = classes;
        c
    }
    fn check(&self) -> std::result::Result<(), String> {
        RgbdUnetConfig::check(self)
    }
    fn build(&self, device: &Device) -> RgbdUnet {
        self.init(device)
    }
    fn kind() -> &'static str {
        "an rgbd-unet"
    }
}

impl SegmenterConfig for ThreeStreamSegConfig {
    type Model = ThreeStreamSeg;
    fn num_classes(&self) -> usize {
        self.num_classes
    }
    fn with_classes(&self, classes: usize) -> Self {
        let mut c = self.clone();
        c.num_classes = classes;
        c
    }
    fn check(&self) -> std::result::Result<(), String> {
        ThreeStreamSegConfig::check(self)
    }
    fn build(&self, device: &Device) -> ThreeStreamSeg {
        self.init(device)
    }
    fn kind() -> &'static str {
        "a three-stream-seg"
    }
    fn min_input_side(&self) -> usize {
        self.size_multiple()
    }
}

/// How frames become network inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegInputConfig {
    /// Width the frame is resampled to. \[VAGUE\] in the paper.
    pub width: usize,
    /// Height the frame is resampled to.
    pub height: usize,
    /// Depth offset, metres: the network sees `(z − offset) / scale`.
    /// \[VAGUE\]; posekit: 1 m, the middle of the range the segmentation
    /// stage runs at (within about 1 m of the target, background behind).
    pub depth_offset_m: f64,
    /// Depth scale, metres.
    pub depth_scale_m: f64,
}

impl Default for SegInputConfig {
    fn default() -> Self {
        Self {
            width: 320,
            height: 240,
            depth_offset_m: 1.0,
            depth_scale_m: 0.5,
        }
    }
}

impl SegInputConfig {
    /// Checks the value ranges.
    pub fn validate(&self) -> Result<()> {
        let bad = |field: &str, reason: String| {
            Err(TrainError::Config {
                field: format!("input.{field}"),
                reason,
            })
        };
        if self.width < 8 || self.height < 8 || self.width > 4096 || self.height > 4096 {
            return bad(
                "width",
                format!("{}×{} must be within 8..=4096", self.width, self.height),
            );
        }
        if !self.depth_offset_m.is_finite() {
            return bad(
                "depth_offset_m",
                format!("{} is not finite", self.depth_offset_m),
            );
        }
        if !(self.depth_scale_m.is_finite() && self.depth_scale_m > 0.0) {
            return bad(
                "depth_scale_m",
                format!("{} must be a positive number of metres", self.depth_scale_m),
            );
        }
        Ok(())
    }

    /// Checks that the input holds a network whose smallest input side
    /// (2 per pooling stage) is `side` pixels.
    pub fn fits(&self, side: usize) -> Result<()> {
        if self.width < side || self.height < side {
            return Err(TrainError::Config {
                field: "input".into(),
                reason: format!(
                    "{}×{} is smaller than the network's {side} pixels (2 per pooling stage)",
                    self.width, self.height
                ),
            });
        }
        Ok(())
    }

    /// The network's depth channel of a raw depth map: `(z − offset) /
    /// scale`, 0 where there is no depth.
    pub fn encode_depth(&self, raw: &[u16], metres_per_unit: f64) -> Vec<f32> {
        raw.iter()
            .map(|&d| {
                if d == 0 {
                    0.0
                } else {
                    ((f64::from(d) * metres_per_unit - self.depth_offset_m) / self.depth_scale_m)
                        as f32
                }
            })
            .collect()
    }
}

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

/// One frame at the input size.
#[derive(Debug, Clone)]
pub struct SegFrame {
    /// Colour at the input size.
    pub rgb: RgbImage,
    /// The network's depth channel at the input size
    /// ([`SegInputConfig::encode_depth`]).
    pub depth: Vec<f32>,
    /// Class labels at the input size.
    pub labels: Vec<u8>,
    /// Class labels at the frame's own size (kept for evaluation sets only).
    pub full_labels: Option<Vec<u8>>,
    /// The frame's own `[width, height]`.
    pub full_size: [usize; 2],
    /// Scene and image ids.
    pub source: (u32, u32),
}

/// The frames of one split.
#[derive(Debug, Default)]
pub struct SegDataset {
    /// Frames.
    pub frames: Vec<SegFrame>,
    /// Object id of class `k` at `class_ids[k − 1]` (class 0: background).
    pub class_ids: Vec<u32>,
    /// Objects that share another object's class: object → the object of
    /// `class_ids` whose class it takes (merged look-alikes).
    pub aliases: BTreeMap<u32, u32>,
}

impl SegDataset {
    /// An empty set over the objects `class_ids` (1 to 254: the classes
    /// with the background are stored as bytes).
    pub fn new(class_ids: Vec<u32>) -> Result<Self> {
        if class_ids.is_empty() || class_ids.len() > 254 {
            return Err(TrainError::Config {
                field: "objects".into(),
                reason: format!("{} objects; 1 to 254 are needed", class_ids.len()),
            });
        }
        Ok(Self {
            frames: Vec::new(),
            class_ids,
            aliases: BTreeMap::new(),
        })
    }

    /// The set with `aliases` (object → the object whose class it shares).
    ///
    /// # Errors
    /// An alias onto an object that is not one of the set's classes, or of
    /// an object that has a class of its own.
    pub fn with_aliases(mut self, aliases: BTreeMap<u32, u32>) -> Result<Self> {
        if let Some((o, t)) = aliases
            .iter()
            .find(|(o, t)| !self.class_ids.contains(t) || self.class_ids.contains(o))
        {
            return Err(TrainError::Config {
                field: "objects".into(),
                reason: format!(
                    "object {o} cannot share the class of object {t}: classes are {:?}",
                    self.class_ids
                ),
            });
        }
        self.aliases = aliases;
        Ok(self)
    }

    /// Classes, background included.
    pub fn num_classes(&self) -> usize {
        self.class_ids.len() + 1
    }

    /// The class of object `obj_id` (0 when it is not one of the set's).
    pub fn class_of(&self, obj_id: u32) -> u8 {
        let obj_id = self.aliases.get(&obj_id).copied().unwrap_or(obj_id);
        self.class_ids
            .iter()
            .position(|&o| o == obj_id)
            .map_or(0, |k| (k + 1) as u8)
    }

    /// Resamples `frame` to the input size and adds it; `keep_full` also
    /// keeps its labels at the frame's size for evaluation.
    pub fn push_frame(
        &mut self,
        frame: &Frame,
        input: &SegInputConfig,
        keep_full: bool,
    ) -> Result<()> {
        let (w, h) = (frame.width(), frame.height());
        if frame.rgb.width() as usize != w || frame.rgb.height() as usize != h {
            return Err(TrainError::Config {
                field: "frame".into(),
                reason: format!(
                    "scene {} image {}: colour {}×{} and depth {w}×{h} differ",
                    frame.scene_id,
                    frame.im_id,
                    frame.rgb.width(),
                    frame.rgb.height()
                ),
            });
        }
        let crop = crop_frame(
            frame,
            [0.0, 0.0, w as f64, h as f64],
            input.width,
            input.height,
        )?;
        let mut labels = vec![0u8; input.width * input.height];
        for (inst, mask) in frame.instances.iter().zip(&crop.masks) {
            let c = self.class_of(inst.obj_id);
            for (l, &m) in labels.iter_mut().zip(&mask.data) {
                if m {
                    *l = c;
                }
            }
        }
        let depth = input.encode_depth(&crop.depth.data, frame.depth_scale.metres_per_unit);
        let full_labels = keep_full.then(|| label_map(frame, |id| self.class_of(id)));
        self.frames.push(SegFrame {
            rgb: crop.rgb,
            depth,
            labels,
            full_labels,
            full_size: [w, h],
            source: (frame.scene_id, frame.im_id),
        });
        Ok(())
    }

    /// Every frame of BOP split `split` of `root`.
    pub fn from_bop(
        root: &Path,
        split: &str,
        class_ids: &[u32],
        input: &SegInputConfig,
        keep_full: bool,
    ) -> Result<Self> {
        Self::from_bop_merged(root, split, class_ids, &BTreeMap::new(), input, keep_full)
    }

    /// [`Self::from_bop`] with objects that share a class
    /// ([`Self::with_aliases`]).
    pub fn from_bop_merged(
        root: &Path,
        split: &str,
        class_ids: &[u32],
        aliases: &BTreeMap<u32, u32>,
        input: &SegInputConfig,
        keep_full: bool,
    ) -> Result<Self> {
        input.validate()?;
        let mut out = Self::new(class_ids.to_vec())?.with_aliases(aliases.clone())?;
        let ds = BopDataset::open(root)?;
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                out.push_frame(&scene.load_frame(im)?, input, keep_full)?;
            }
        }
        if out.frames.is_empty() {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: "no frame".into(),
            });
        }
        Ok(out)
    }
}

/// Training-time augmentation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegAugment {
    /// Probability of a horizontal flip of colour, depth and labels (a
    /// mirrored object keeps its class). \[EXT\]
    pub flip_probability: f64,
    /// Colour jitter (`null` = off). \[EXT\]
    pub color: Option<PhotometricConfig>,
}

impl Default for SegAugment {
    fn default() -> Self {
        Self {
            flip_probability: 0.5,
            color: Some(PhotometricConfig::default()),
        }
    }
}

/// A batch on the device.
#[derive(Debug, Clone)]
pub struct SegBatch {
    /// ImageNet-normalised colour, `[B, 3, H, W]`.
    pub rgb: Tensor<4>,
    /// Depth channel, `[B, 1, H, W]`.
    pub depth: Tensor<4>,
    /// Class labels, `[B, H, W]`.
    pub labels: Tensor<3, Int>,
}

/// The batch of frames `indices` (all of one input size), augmented when
/// `augment` is given.
pub fn make_batch(
    data: &SegDataset,
    indices: &[usize],
    augment: Option<&SegAugment>,
    rng: &mut StdRng,
    device: &Device,
) -> SegBatch {
    let first = &data.frames[indices[0]].rgb;
    let (w, h) = (first.width() as usize, first.height() as usize);
    let b = indices.len();
    let mut rgb = Vec::with_capacity(b * 3 * h * w);
    let mut depth = Vec::with_capacity(b * h * w);
    let mut labels: Vec<i64> = Vec::with_capacity(b * h * w);
    for &i in indices {
        let f = &data.frames[i];
        let mut img = f.rgb.clone();
        let mut flip = false;
        if let Some(a) = augment {
            if let Some(color) = &a.color {
                photometric(&mut img, color, rng);
            }
            flip = rng.random::<f64>() < a.flip_probability;
        }
        // Source index of output pixel k.
        let src = |k: usize| {
            let (x, y) = (k % w, k / w);
            if flip { y * w + (w - 1 - x) } else { k }
        };
        let raw = img.as_raw();
        for c in 0..3 {
            rgb.extend((0..h * w).map(|k| {
                (raw[src(k) * 3 + c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]
            }));
        }
        depth.extend((0..h * w).map(|k| f.depth[src(k)]));
        labels.extend((0..h * w).map(|k| i64::from(f.labels[src(k)])));
    }
    let t4 =
        |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [b, c, h, w]), device);
    SegBatch {
        rgb: t4(rgb, 3),
        depth: t4(depth, 1),
        labels: Tensor::from_data(TensorData::new(labels, [b, h, w]), device),
    }
}

/// The loss of a batch: the per-pixel cross-entropy with class `weights`,
/// plus `dice_weight` times the multi-class soft dice (the mean over
/// samples and classes of `1 − (2 Σ p g + 1) / (Σ p + Σ g + 1)`, `p` the
/// softmax, `g` the one-hot labels).
pub fn segmentation_loss<M: RgbdSegmenter>(
    model: &M,
    batch: SegBatch,
    weights: &[f32],
    dice_weight: f64,
) -> Tensor<1> {
    const CONSISTENT: &str =
        "segmentation batches and class weights are built consistent with the network";
    let logits = model.logits(batch.rgb, batch.depth);
    let config = CrossEntropy2dConfig::new().with_class_weights(Some(weights.to_vec()));
    let ce = cross_entropy_2d(logits.clone(), batch.labels.clone(), &config).expect(CONSISTENT);
    if dice_weight == 0.0 {
        return ce;
    }
    let [b, c, h, w] = logits.dims();
    let device = logits.device();
    let classes = Tensor::<1, Int>::arange(0..c as i64, &device)
        .reshape([1, c, 1, 1])
        .expand([b, c, h, w]);
    let one_hot = batch
        .labels
        .unsqueeze_dim::<4>(1)
        .expand([b, c, h, w])
        .equal(classes)
        .float();
    let probs = softmax(logits, 1).reshape([b * c, h * w]);
    let dice = soft_dice_loss(probs, one_hot.reshape([b * c, h * w]), 1.0).expect(CONSISTENT);
    ce + dice.mul_scalar(dice_weight)
}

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
            let full = resize(one, [fh, fw], ResizeMode::Bilinear);
            let arg: Vec<i64> = host_values(full.argmax(1).into_data(), "class maps")?;
            out.push(arg.into_iter().map(|v| v as u8).collect());
        }
    }
    Ok(out)
}

/// Runs `model` over every frame of `data` (which must keep its full-size
/// labels), counts the confusion of each class map with the labels, and
/// hands each frame and its class map to `each`.
fn confusion_over<M: RgbdSegmenter>(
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
/// (the seed-001 paper's segmentation metrics, on the class maps at the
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
fn frame_similarity(f: &SegFrame, pred: &[u8]) -> Result<MaskSimilarity> {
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
fn report_names(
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

/// The training task of a segmentation network `M`.
#[derive(Debug)]
pub struct SegmentationTask<M> {
    /// Training frames.
    pub train: SegDataset,
    /// Validation frames (with full-size labels).
    pub valid: SegDataset,
    /// Augmentation (`None`: off).
    pub augment: Option<SegAugment>,
    /// Cross-entropy weight of each class.
    pub class_weights: Vec<f32>,
    /// Weight of the soft dice term (0: cross-entropy alone).
    pub dice_weight: f64,
    /// The network type.
    pub model: std::marker::PhantomData<fn() -> M>,
}

/// The training task of [`RgbdUnet`].
pub type RgbdUnetTask = SegmentationTask<RgbdUnet>;

impl<M: RgbdSegmenter> TrainTask for SegmentationTask<M> {
    type Model = M;
    type Batch = SegBatch;

    fn train_len(&self) -> usize {
        self.train.frames.len()
    }

    fn batch(
        &self,
        indices: &[usize],
        _stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self::Batch> {
        Ok(make_batch(
            &self.train,
            indices,
            self.augment.as_ref(),
            rng,
            device,
        ))
    }

    fn loss(&self, model: &Self::Model, batch: Self::Batch, _stage: &Stage) -> Tensor<1> {
        segmentation_loss(model, batch, &self.class_weights, self.dice_weight)
    }

    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        _stage: &Stage,
    ) -> Result<BTreeMap<String, f64>> {
        if self.valid.frames.is_empty() {
            return Ok(BTreeMap::new());
        }
        let (report, similarity) = evaluate_with_similarity(model, &self.valid, &[], device)?;
        let mut out = BTreeMap::new();
        let mut put = |k: &str, v: Option<f64>| {
            out.insert(k.to_string(), v.unwrap_or(f64::NAN));
        };
        put(MIOU_METRIC, report.mean_iou);
        put("mpa", report.mean_accuracy);
        put("pixel_accuracy", report.overall_accuracy);
        put("a_hash", similarity.map(|s| s.a_hash));
        put("p_hash", similarity.map(|s| s.p_hash));
        put("hist_rgb_pct", similarity.map(|s| s.hist_rgb_pct));
        Ok(out)
    }

    fn selection_metric(&self) -> Option<(&str, bool)> {
        (!self.valid.frames.is_empty()).then_some((MIOU_METRIC, true))
    }
}

/// Everything `posekit train rgbd-unet` and `posekit train
/// three-stream-seg` need: network `C`, inputs, augmentation, loss
/// weighting and training settings (JSON/TOML).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(
    default,
    deny_unknown_fields,
    bound(deserialize = "C: SegmenterConfig, SegmentationRun<C>: Default")
)]
pub struct SegmentationRun<C> {
    /// The network. `num_classes` 0 (the default) takes the objects + 1;
    /// any other value must equal it.
    pub model: C,
    /// Input resampling and depth encoding.
    pub input: SegInputConfig,
    /// Augmentation (`null` = off).
    pub augment: Option<SegAugment>,
    /// Class weights of the cross-entropy.
    pub class_weighting: ClassWeighting,
    /// Weight of a multi-class soft dice term added to the cross-entropy
    /// ([`segmentation_loss`]). \[EXT\]: the paper's loss is the
    /// cross-entropy alone (0).
    pub dice_weight: f64,
    /// Training settings. \[VAGUE\]: the paper gives none for the
    /// segmentation network; posekit: Adam 1e-3 with cosine decay.
    pub train: TrainConfig,
    /// Training split.
    pub train_split: String,
    /// Validation split (skipped when absent from the dataset).
    pub valid_split: String,
    /// Object ids to segment (empty = every object of `models_info.json`).
    pub objects: Vec<u32>,
    /// Segment look-alikes (the dataset catalogue's pairs of objects with
    /// the same texture and different geometry, such as the mug and the
    /// cup) as one class, named after both; the RGB-D classifier tells
    /// them apart ([`crate::pipeline`]). \[PAPER\] the system corrects
    /// the class of such objects with the classifier; whether the
    /// segmentation kept them apart is \[VAGUE\]; default off.
    pub merge_look_alikes: bool,
}

/// The two-branch U-Net's run.
pub type RgbdUnetRun = SegmentationRun<RgbdUnetConfig>;

impl Default for RgbdUnetRun {
    fn default() -> Self {
        Self {
            model: RgbdUnetConfig::new(0),
            input: SegInputConfig::default(),
            augment: Some(SegAugment::default()),
            class_weighting: ClassWeighting::Uniform,
            dice_weight: 0.0,
            train: TrainConfig {
                epochs: 20,
                batch_size: 8,
                learning_rate: 1e-3,
                lr_schedule: LrSchedule::Cosine,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
            merge_look_alikes: false,
        }
    }
}

impl RgbdUnetRun {
    /// The CPU configuration of the example: 160×120 input, widths
    /// 8/16/32/64 with a 64-wide bottleneck; the square root of the
    /// median-frequency class weights plus a soft-dice term of weight 1 (on
    /// these frames 96 % of the pixels are background: the plain
    /// cross-entropy first learns to predict background everywhere, and the
    /// full median-frequency weights make every object's mask too large);
    /// the mug and the cup as one class, which the UAV system's RGB-D
    /// classifier splits; Adam 3e-3 with cosine decay, batch 8, 14 epochs:
    /// what the example's 15-minute budget holds on a 2-core machine with
    /// room for a slower day (one epoch of its 600 frames took 21–26 s on
    /// 2026-12-14, 47–57 s on an older host, release build).
    pub fn cpu_tiny() -> Self {
        Self {
            model: RgbdUnetConfig::new(0)
                .with_widths(vec![8, 16, 32, 64])
                .with_bottleneck_width(64),
            input: SegInputConfig {
                width: 160,
                height: 120,
                ..SegInputConfig::default()
            },
            class_weighting: ClassWeighting::SqrtMedianFrequency,
            dice_weight: 1.0,
            merge_look_alikes: true,
            train: TrainConfig {
                epochs: 14,
                learning_rate: 3e-3,
                ..Self::default().train
            },
            ..Self::default()
        }
    }
}

impl<C: SegmenterConfig> SegmentationRun<C> {
    /// The network's config for `objects` objects.
    pub fn model_config(&self, objects: usize) -> Result<C> {
        let classes = objects + 1;
        let set = self.model.num_classes();
        if set != 0 && set != classes {
            return Err(TrainError::Config {
                field: "model.num_classes".into(),
                reason: format!(
                    "{set} does not match the {objects} objects + background; leave it 0"
                ),
            });
        }
        let config = self.model.with_classes(classes);
        check_model(&config)?;
        self.input.fits(config.min_input_side())?;
        Ok(config)
    }
}

fn check_model<C: SegmenterConfig>(model: &C) -> Result<()> {
    model.check().map_err(|reason| TrainError::Config {
        field: "model".into(),
        reason,
    })
}

/// What a run stores in `config.json` besides the training settings.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(bound(deserialize = "C: SegmenterConfig"))]
struct SavedTask<C> {
    model: C,
    input: SegInputConfig,
    augment: Option<SegAugment>,
    class_weighting: ClassWeighting,
    dice_weight: f64,
    train_split: String,
    valid_split: String,
    class_ids: Vec<u32>,
    /// Objects that share another's class (absent in runs before it).
    #[serde(default)]
    aliases: BTreeMap<u32, u32>,
    class_weights: Vec<f32>,
}

/// What [`RgbdUnetRun::train`] returns.
#[derive(Debug)]
pub struct RgbdUnetRunResult {
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// Objects that share another's class.
    pub aliases: BTreeMap<u32, u32>,
    /// History and best metric.
    pub state: crate::history::TrainState,
    /// Training frames.
    pub train_samples: usize,
    /// Validation frames.
    pub valid_samples: usize,
    /// The loss's class weights.
    pub class_weights: Vec<f32>,
}

impl<C: SegmenterConfig> SegmentationRun<C> {
    /// Trains on BOP dataset `data` into run directory `run`.
    pub fn train(
        &self,
        data: &Path,
        run: &Path,
        resume: bool,
        output: crate::progress::Output,
    ) -> Result<RgbdUnetRunResult> {
        self.input.validate()?;
        let ds = BopDataset::open(data)?;
        let objects: Vec<u32> = if self.objects.is_empty() {
            ds.object_ids()
        } else {
            self.objects.clone()
        };
        let aliases = if self.merge_look_alikes {
            look_alike_aliases(&ds, &objects)?
        } else {
            BTreeMap::new()
        };
        let class_ids: Vec<u32> = objects
            .into_iter()
            .filter(|o| !aliases.contains_key(o))
            .collect();
        let model = self.model_config(class_ids.len())?;
        let load = |split: &str, keep_full| {
            SegDataset::from_bop_merged(data, split, &class_ids, &aliases, &self.input, keep_full)
        };
        let train = load(&self.train_split, false)?;
        let has_valid = ds.scene_ids(&self.valid_split).is_ok_and(|s| !s.is_empty());
        let valid = if has_valid {
            load(&self.valid_split, true)?
        } else {
            SegDataset::new(class_ids.clone())?.with_aliases(aliases.clone())?
        };
        let maps: Vec<&[u8]> = train.frames.iter().map(|f| f.labels.as_slice()).collect();
        let weights = class_weights(self.class_weighting, &maps, train.num_classes());
        let saved = SavedTask {
            model: model.clone(),
            input: self.input.clone(),
            augment: self.augment.clone(),
            class_weighting: self.class_weighting,
            dice_weight: self.dice_weight,
            train_split: self.train_split.clone(),
            valid_split: self.valid_split.clone(),
            class_ids: class_ids.clone(),
            aliases: aliases.clone(),
            class_weights: weights.clone(),
        };
        let task = SegmentationTask::<C::Model> {
            train,
            valid,
            augment: self.augment.clone(),
            class_weights: weights.clone(),
            dice_weight: self.dice_weight,
            model: std::marker::PhantomData,
        };
        let trainer = crate::Trainer::new(self.train.clone(), run)?.output(output);
        let device = trainer.init_device()?;
        let net = model.build(&device);
        let task_json = serde_json::to_value(&saved).map_err(|e| TrainError::Config {
            field: "task".into(),
            reason: e.to_string(),
        })?;
        let outcome = trainer.fit(&task, net, task_json, resume)?;
        Ok(RgbdUnetRunResult {
            class_ids,
            aliases,
            state: outcome.state,
            train_samples: task.train.frames.len(),
            valid_samples: task.valid.frames.len(),
            class_weights: weights,
        })
    }
}

/// A trained segmentation network with its run's settings.
#[derive(Debug)]
pub struct TrainedSegmenter<M> {
    /// The network (best checkpoint, or the latest without validation).
    pub model: M,
    /// Object id of each class `k ≥ 1` (at `k − 1`).
    pub class_ids: Vec<u32>,
    /// Objects that share another's class (merged look-alikes): they are
    /// segmented, and written, as that object.
    pub aliases: BTreeMap<u32, u32>,
    /// Input settings of the run.
    pub input: SegInputConfig,
}

/// A trained two-branch U-Net.
pub type TrainedRgbdUnet = TrainedSegmenter<RgbdUnet>;

impl TrainedRgbdUnet {
    /// Loads the best checkpoint of an `rgbd-unet` run (falling back to the
    /// latest) onto `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Self::load_as::<RgbdUnetConfig>(run, device)
    }
}

impl<M: RgbdSegmenter> TrainedSegmenter<M> {
    /// Loads the best checkpoint of `run` (falling back to the latest) onto
    /// `device`; `C` is the network's config type (the run's kind).
    pub fn load_as<C: SegmenterConfig<Model = M>>(run: &Path, device: &Device) -> Result<Self> {
        let dir = crate::RunDir::open(run)?;
        let task: SavedTask<C> = dir.read_task(C::kind())?;
        check_model(&task.model)?;
        if task.model.num_classes() != task.class_ids.len() + 1 {
            return Err(TrainError::Checkpoint {
                path: run.join("config.json"),
                reason: format!(
                    "{} classes for {} objects + background",
                    task.model.num_classes(),
                    task.class_ids.len()
                ),
            });
        }
        task.input
            .validate()
            .and_then(|()| task.input.fits(task.model.min_input_side()))
            .map_err(|e| TrainError::Checkpoint {
                path: run.join("config.json"),
                reason: e.to_string(),
            })?;
        let model = task.model.build(device);
        Ok(Self {
            model: dir.load_best_model(model)?,
            class_ids: task.class_ids,
            aliases: task.aliases,
            input: task.input,
        })
    }

    /// Every frame of BOP split `split`, with full-size labels.
    pub fn frames(&self, data: &Path, split: &str) -> Result<SegDataset> {
        SegDataset::from_bop_merged(
            data,
            split,
            &self.class_ids,
            &self.aliases,
            &self.input,
            true,
        )
    }

    /// The class map of one frame at its own size (0 = background, `k` =
    /// object `class_ids[k − 1]`).
    pub fn segment(&self, frame: &Frame, device: &Device) -> Result<Vec<u8>> {
        let mut one =
            SegDataset::new(self.class_ids.clone())?.with_aliases(self.aliases.clone())?;
        one.push_frame(frame, &self.input, false)?;
        Ok(predict_frames(&self.model, &one, &[0], device)?
            .pop()
            .unwrap_or_default())
    }

    /// mIoU / mPA on the frames of `data`, rows named after the objects of
    /// dataset `root`, and the mean label-image similarity scores.
    pub fn evaluate(
        &self,
        root: &Path,
        data: &SegDataset,
        device: &Device,
    ) -> Result<(SegmentationReport, Option<MaskSimilarity>)> {
        evaluate_with_similarity(
            &self.model,
            data,
            &report_names(root, &self.class_ids, &self.aliases)?,
            device,
        )
    }

    /// Segments every frame of split `split` and writes one 8-bit label PNG
    /// per frame, `out/SCENE/IMAGE.png` (six-digit ids, as BOP), whose
    /// pixels are object ids (0 = background), YCB-Video's label
    /// convention. Returns the files written, the report against the
    /// split's visible masks and the mean label-image similarity scores.
    pub fn predict_split(
        &self,
        root: &Path,
        split: &str,
        out: &Path,
        device: &Device,
    ) -> Result<SplitSegmentation> {
        let ids: Vec<u8> = self
            .class_ids
            .iter()
            .map(|&id| u8::try_from(id))
            .collect::<std::result::Result<_, _>>()
            .map_err(|_| TrainError::Config {
                field: "objects".into(),
                reason: format!(
                    "object ids {:?} do not fit an 8-bit label image",
                    self.class_ids
                ),
            })?;
        let data = self.frames(root, split)?;
        let names = report_names(root, &self.class_ids, &self.aliases)?;
        let mut files = Vec::with_capacity(data.frames.len());
        let mut similarity = MaskSimilarityMean::default();
        let cm = confusion_over(&self.model, &data, device, |f, pred| {
            similarity.push(&frame_similarity(f, pred)?);
            let labels: Vec<u8> = pred
                .iter()
                .map(|&c| if c == 0 { 0 } else { ids[usize::from(c) - 1] })
                .collect();
            let dir = out.join(format!("{:06}", f.source.0));
            std::fs::create_dir_all(&dir).map_err(crate::error::io_err(&dir))?;
            let path = dir.join(format!("{:06}.png", f.source.1));
            let [w, h] = f.full_size;
            write_labels(w, h, &labels, &path)?;
            files.push(path);
            Ok(())
        })?;
        Ok(SplitSegmentation {
            files,
            report: cm.segmentation_report(&names),
            similarity: similarity.mean(),
        })
    }
}

/// What [`TrainedSegmenter::predict_split`] returns.
#[derive(Debug, Clone)]
pub struct SplitSegmentation {
    /// The label PNGs written, one per frame.
    pub files: Vec<PathBuf>,
    /// Per-class IoU and pixel accuracy against the visible masks.
    pub report: SegmentationReport,
    /// Mean label-image similarity scores (`None` for an empty split).
    pub similarity: Option<MaskSimilarity>,
}

#[cfg(test)]
mod tests;
