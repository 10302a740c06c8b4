use std::collections::BTreeMap;
use std::path::Path;

use burn::tensor::{Device, Int, Tensor, TensorData};
use posekit_data::augment::{PhotometricConfig, photometric};
use posekit_data::bop::{BopDataset, Frame};
use posekit_data::image_io::RgbImage;
use posekit_data::targets::label_map;
use posekit_models::segmentation::SegInputConfig;
use rand::{RngExt, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};
use crate::tasks::common::{IMAGENET_MEAN, IMAGENET_STD};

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
        let (crop, depth) = input.resample(frame)?;
        let (w, h) = (frame.width(), frame.height());
        let mut labels = vec![0u8; input.width * input.height];
        for (inst, mask) in frame.instances.iter().zip(&crop.masks) {
            let c = self.class_of(inst.obj_id);
            for (l, &m) in labels.iter_mut().zip(&mask.data) {
                if m {
                    *l = c;
                }
            }
        }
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
