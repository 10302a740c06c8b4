//! The SSD300 network: its config, module and `forward`.

use burn::config::Config;
use burn::module::{Module, Param};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use posekit_nn::backbones::{SsdVggBase, SsdVggBaseConfig};
use posekit_nn::config::{ConfigError, ensure};
use posekit_nn::conv::{Conv2d, Conv2dConfig};
use posekit_nn::ops::batch_norm_relu;
use posekit_nn::weights::{TorchLayout, TorchWeights};

use super::priors::DefaultBoxConfig;

/// Configuration of [`Ssd300`].
#[derive(Config, Debug)]
pub struct Ssd300Config {
    /// Classes including the background (index 0), as torchvision's
    /// `num_classes`. \[VAGUE\] in the paper.
    pub num_classes: usize,
    /// Divides every width of the network (base, extras; the heads follow
    /// their inputs). \[EXT\]: 1 is SSD300 and loads torchvision's weights.
    #[config(default = 1)]
    pub width_divisor: usize,
    /// Batch norm after every convolution of the base and the extras.
    /// \[EXT\]: off in SSD and torchvision.
    #[config(default = false)]
    pub batch_norm: bool,
    /// Initial value of `conv4_3`'s L2-norm scale. \[BACKGROUND\] SSD: 20.
    #[config(default = 20.0)]
    pub l2_scale: f64,
    /// Per-channel mean subtracted from the `[0, 1]` RGB input.
    /// \[EXT\] torchvision's `ssd300_vgg16`: 0.48235, 0.45882, 0.40784.
    #[config(default = "[0.48235, 0.45882, 0.40784]")]
    pub image_mean: [f64; 3],
    /// Per-channel divisor after the mean. \[EXT\] torchvision: 1/255 (the
    /// network sees 0–255 values, as Caffe's VGG16 did).
    #[config(default = "[1.0 / 255.0, 1.0 / 255.0, 1.0 / 255.0]")]
    pub image_std: [f64; 3],
    /// Default boxes per cell of the six maps and their shapes.
    #[config(default = "DefaultBoxConfig::ssd300()")]
    pub default_boxes: DefaultBoxConfig,
}

/// Channels of the six prediction maps at full width.
const MAP_CHANNELS: [usize; 6] = [512, 1024, 512, 256, 256, 256];
/// (reduction, output, stride and padding of the 3×3) of the extra blocks.
const EXTRAS: [(usize, usize, usize, usize); 4] = [
    (256, 512, 2, 1),
    (128, 256, 2, 1),
    (128, 256, 1, 0),
    (128, 256, 1, 0),
];

impl Ssd300Config {
    /// Checks the configuration.
    ///
    /// # Errors
    /// On fewer than two classes, a divisor outside 1..=64 or one that
    /// leaves a width of zero, non-positive `image_std`, or default boxes
    /// for other than six maps.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.num_classes >= 2,
            "num_classes",
            "num_classes counts the background and must be at least 2",
        )?;
        ensure(
            (1..=64).contains(&self.width_divisor),
            "width_divisor",
            "width_divisor must be in 1..=64",
        )?;
        ensure(
            self.image_std.iter().all(|s| s.is_finite() && *s > 0.0),
            "image_std",
            "image_std must be positive",
        )?;
        ensure(
            self.default_boxes.boxes_per_cell().len() == 6,
            "default_boxes",
            "default boxes must describe six maps",
        )?;
        self.default_boxes
            .validate()
            .map_err(|e| e.within("default_boxes"))?;
        Ok(())
    }

    /// Channels of the six prediction maps.
    pub fn map_channels(&self) -> [usize; 6] {
        MAP_CHANNELS.map(|c| c / self.width_divisor)
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> Ssd300 {
        self.validate().unwrap_or_else(|e| e.panic_in("Ssd300"));
        let d = self.width_divisor;
        let base = SsdVggBaseConfig::new()
            .with_width_divisor(d)
            .with_batch_norm(self.batch_norm)
            .init(device);
        let mut c = 1024 / d;
        let extras = EXTRAS
            .iter()
            .map(|&(mid, out, stride, pad)| {
                let (mid, out) = (mid / d, out / d);
                let block = SsdExtraBlock {
                    reduce: Conv2dConfig::new([c, mid], [1, 1]).init(device),
                    expand: Conv2dConfig::new([mid, out], [3, 3])
                        .with_stride([stride, stride])
                        .with_padding(PaddingConfig2d::Explicit(pad, pad, pad, pad))
                        .init(device),
                    norms: if self.batch_norm {
                        vec![
                            BatchNormConfig::new(mid).init(device),
                            BatchNormConfig::new(out).init(device),
                        ]
                    } else {
                        Vec::new()
                    },
                };
                c = out;
                block
            })
            .collect();
        let per_cell = self.default_boxes.boxes_per_cell();
        let head = |per_box: usize| -> Vec<Conv2d> {
            self.map_channels()
                .iter()
                .zip(&per_cell)
                .map(|(&c, &a)| {
                    Conv2dConfig::new([c, a * per_box], [3, 3])
                        .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                        .init(device)
                })
                .collect()
        };
        Ssd300 {
            backbone: Ssd300Backbone {
                base,
                scale_weight: Param::from_tensor(
                    Tensor::ones([512 / d], device).mul_scalar(self.l2_scale),
                ),
                extras,
            },
            head: SsdHead {
                classification: head(self.num_classes),
                regression: head(4),
            },
            num_classes: self.num_classes,
            image_mean: self.image_mean,
            image_std: self.image_std,
        }
    }
}

/// One extra block: a 1×1 reduction and a 3×3 convolution, each followed by
/// a ReLU (and batch norm before it when configured).
#[derive(Module, Debug)]
pub struct SsdExtraBlock {
    /// 1×1 reduction.
    pub reduce: Conv2d,
    /// 3×3 convolution giving the block's prediction map.
    pub expand: Conv2d,
    /// With batch norm, one after each convolution; empty without.
    pub norms: Vec<BatchNorm>,
}

impl SsdExtraBlock {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let act = |i: usize, x: Tensor<4>| match self.norms.get(i) {
            Some(n) => batch_norm_relu(n, x),
            None => relu(x),
        };
        act(1, self.expand.forward(act(0, self.reduce.forward(x))))
    }
}

/// The feature extractor: base network, `conv4_3`'s L2-norm scale and the
/// extra blocks.
#[derive(Module, Debug)]
pub struct Ssd300Backbone {
    /// VGG16 with SSD's modifications.
    pub base: SsdVggBase,
    /// Per-channel scale of the L2-normalised `conv4_3`.
    pub scale_weight: Param<Tensor<1>>,
    /// `conv8_2`, `conv9_2`, `conv10_2`, `conv11_2`.
    pub extras: Vec<SsdExtraBlock>,
}

impl Ssd300Backbone {
    /// The six prediction maps, finest first.
    ///
    /// # Shapes
    /// - input `[B, 3, 300, 300]` (normalised)
    /// - output: 38², 19², 10², 5², 3², 1² maps of [`Ssd300Config::map_channels`]
    pub fn forward(&self, x: Tensor<4>) -> Vec<Tensor<4>> {
        let base = self.base.forward(x);
        let c = self.scale_weight.dims()[0];
        // torch's F.normalize: x / max(‖x‖₂, 1e-12) over channels.
        let norm = base
            .conv4_3
            .clone()
            .powi_scalar(2)
            .sum_dim(1)
            .sqrt()
            .clamp_min(1e-12);
        let scaled = base.conv4_3 / norm * self.scale_weight.val().reshape([1, c, 1, 1]);
        let mut maps = vec![scaled];
        let mut h = base.fc7;
        maps.push(h.clone());
        for block in &self.extras {
            h = block.forward(h);
            maps.push(h.clone());
        }
        maps
    }
}

/// Per-map classification and box-regression convolutions.
#[derive(Module, Debug)]
pub struct SsdHead {
    /// `A_k · num_classes` outputs per cell of map `k`.
    pub classification: Vec<Conv2d>,
    /// `A_k · 4` outputs per cell of map `k`.
    pub regression: Vec<Conv2d>,
}

/// What [`Ssd300::forward`] returns, in torchvision's prior order (map,
/// then row, column, default box).
#[derive(Debug, Clone)]
pub struct SsdOutput {
    /// Encoded box offsets `[B, P, 4]` (see [`BoxCoder`](super::BoxCoder)).
    pub bbox_regression: Tensor<3>,
    /// Class logits `[B, P, num_classes]`, background at 0.
    pub cls_logits: Tensor<3>,
    /// `[height, width]` of the six maps, for [`DefaultBoxes::generate`](super::DefaultBoxes::generate).
    pub feature_sizes: Vec<[usize; 2]>,
}

/// SSD300. Built by [`Ssd300Config::init`].
///
/// # Shapes
/// - input `[B, 3, H, W]`: RGB in `[0, 1]`, 300×300 for SSD300 (other sizes
///   work if the last map stays at least 1×1, i.e. `H, W ≥ 268`)
/// - output [`SsdOutput`]: 8732 priors for 300×300
#[derive(Module, Debug)]
pub struct Ssd300 {
    /// Feature extractor.
    pub backbone: Ssd300Backbone,
    /// Prediction heads.
    pub head: SsdHead,
    /// Classes including the background.
    #[module(skip)]
    pub num_classes: usize,
    /// Input normalisation: mean.
    #[module(skip)]
    pub image_mean: [f64; 3],
    /// Input normalisation: divisor.
    #[module(skip)]
    pub image_std: [f64; 3],
}

impl Ssd300 {
    /// Raw head outputs; decoding and NMS are [`postprocess()`](super::postprocess())'s.
    pub fn forward(&self, images: Tensor<4>) -> SsdOutput {
        let device = images.device();
        let mean = Tensor::<1>::from_floats(self.image_mean.map(|v| v as f32), &device)
            .reshape([1, 3, 1, 1]);
        let std = Tensor::<1>::from_floats(self.image_std.map(|v| v as f32), &device)
            .reshape([1, 3, 1, 1]);
        let maps = self.backbone.forward((images - mean) / std);
        let flatten = |conv: &Conv2d, x: Tensor<4>, per_box: usize| -> Tensor<3> {
            let y = conv.forward(x);
            let [b, ak, h, w] = y.dims();
            let a = ak / per_box;
            // [B, A·K, H, W] → [B, H, W, A, K] → [B, H·W·A, K], as torchvision.
            y.reshape([b, a, per_box, h, w])
                .permute([0, 3, 4, 1, 2])
                .reshape([b, h * w * a, per_box])
        };
        let mut cls = Vec::with_capacity(maps.len());
        let mut reg = Vec::with_capacity(maps.len());
        let mut feature_sizes = Vec::with_capacity(maps.len());
        for (k, map) in maps.into_iter().enumerate() {
            let [_, _, h, w] = map.dims();
            feature_sizes.push([h, w]);
            cls.push(flatten(
                &self.head.classification[k],
                map.clone(),
                self.num_classes,
            ));
            reg.push(flatten(&self.head.regression[k], map, 4));
        }
        SsdOutput {
            bbox_regression: Tensor::cat(reg, 1),
            cls_logits: Tensor::cat(cls, 1),
            feature_sizes,
        }
    }
}

impl TorchWeights for Ssd300 {
    /// torchvision's `ssd300_vgg16` keys onto this module: its
    /// `backbone.features` (conv1_1 … conv4_3 at 0, 2, 5, …, 21) and
    /// `backbone.extra.0` (conv5_x at 1, 3, 5; fc6/fc7 at 7.1, 7.3) form
    /// `backbone.base`; `backbone.extra.1–4` are `backbone.extras.0–3`; the
    /// heads drop `_head.module_list`.
    fn torch_layout() -> TorchLayout {
        let mut remap: Vec<(String, String)> = [0, 2, 5, 7, 10, 12, 14, 17, 19, 21]
            .iter()
            .enumerate()
            .map(|(i, t)| {
                (
                    format!(r"^backbone\.features\.{t}\."),
                    format!("backbone.base.features.{i}."),
                )
            })
            .collect();
        for (i, t) in [1, 3, 5].iter().enumerate() {
            remap.push((
                format!(r"^backbone\.extra\.0\.{t}\."),
                format!("backbone.base.features.{}.", 10 + i),
            ));
        }
        remap.push((
            r"^backbone\.extra\.0\.7\.1\.".into(),
            "backbone.base.fc6.".into(),
        ));
        remap.push((
            r"^backbone\.extra\.0\.7\.3\.".into(),
            "backbone.base.fc7.".into(),
        ));
        for n in 1..=4 {
            for (t, name) in [(0, "reduce"), (2, "expand")] {
                remap.push((
                    format!(r"^backbone\.extra\.{n}\.{t}\."),
                    format!("backbone.extras.{}.{name}.", n - 1),
                ));
            }
        }
        remap.push((
            r"^head\.classification_head\.module_list\.".into(),
            "head.classification.".into(),
        ));
        remap.push((
            r"^head\.regression_head\.module_list\.".into(),
            "head.regression.".into(),
        ));
        TorchLayout {
            remap,
            contiguous_indices: false,
        }
    }
}

/// Why an SSD piece could not do its work.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SsdError {
    /// Settings that do not fit together.
    #[error("SSD configuration: {0}")]
    Config(String),
    /// Arrays whose sizes do not fit.
    #[error("SSD shapes: {0}")]
    Shape(String),
    /// A ground-truth box that cannot be a training target.
    #[error("target {index}: {reason}")]
    Target {
        /// Its index in the image's targets.
        index: usize,
        /// What is wrong with it.
        reason: String,
    },
}
