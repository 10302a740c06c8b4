//! The network: its config, its module and `forward`.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};
use posekit_nn::ConfigError;
use posekit_nn::backbones::{EfficientNet, EfficientNetConfig, EfficientNetVariant};
use posekit_nn::blocks::{
    Activation, BiFpnLayer, BiFpnLayerConfig, ConvNormAct, ConvNormActConfig, ResizeMode, UpBlock,
    resize,
};
use posekit_nn::conv::{Conv2d, Conv2dConfig};
use posekit_nn::ops::max_pool2d;

/// How the direction, depth and quaternion heads are shared among classes.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum CenterHeadLayout {
    /// One block per class (`2K`, `K`, `4K` channels), read at each pixel's
    /// class. \[GAP\]; posekit's proposal (PoseCNN-style).
    ClassSpecific,
    /// One block for all classes (2, 1, 4 channels): enough when each
    /// pixel has one label.
    ClassAgnostic,
}

/// What the depth head regresses, and how its output becomes metres.
///
/// A head that regresses raw metres starts at 0, learns the mean depth,
/// and is then left with residuals of about a tenth of a metre, deep in
/// the smooth L1's quadratic regime where the gradient is the residual
/// itself; a target standardised by the training split's depths (or its
/// log, PoseCNN's choice) starts at the mean with residuals of about one.
/// \[GAP\]: the paper regresses the centre depth without saying how.
#[derive(Config, Debug, Copy, PartialEq)]
pub enum CenterDepth {
    /// Metres as they are: `z = raw`.
    Metres,
    /// `z = mean_m + spread_m · raw`: a raw 0 is the mean depth and one
    /// unit is one standard deviation.
    Standardised {
        /// Mean centre depth, metres.
        mean_m: f64,
        /// Its standard deviation, metres.
        spread_m: f64,
    },
    /// `z = mean_m · exp(raw)`: the log of the depth relative to the mean.
    Log {
        /// Mean centre depth, metres.
        mean_m: f64,
    },
}

impl CenterDepth {
    /// The head's target for a depth of `z` metres.
    pub fn encode(&self, z: f64) -> f64 {
        match *self {
            CenterDepth::Metres => z,
            CenterDepth::Standardised { mean_m, spread_m } => (z - mean_m) / spread_m,
            CenterDepth::Log { mean_m } => (z / mean_m).ln(),
        }
    }

    /// Metres of the head's output `raw`.
    pub fn decode(&self, raw: Tensor<4>) -> Tensor<4> {
        match *self {
            CenterDepth::Metres => raw,
            CenterDepth::Standardised { mean_m, spread_m } => {
                raw.mul_scalar(spread_m).add_scalar(mean_m)
            }
            CenterDepth::Log { mean_m } => raw.exp().mul_scalar(mean_m),
        }
    }

    /// The head's targets `[B, 1, H, W]` of depths `z` (metres).
    pub fn encode_tensor(&self, z: Tensor<4>) -> Tensor<4> {
        match *self {
            CenterDepth::Metres => z,
            CenterDepth::Standardised { mean_m, spread_m } => {
                z.sub_scalar(mean_m).div_scalar(spread_m)
            }
            // Depths of 0 (the background's) stay finite: they are masked
            // out of every loss.
            CenterDepth::Log { mean_m } => z.clamp_min(1e-3).div_scalar(mean_m).log(),
        }
    }

    fn validate(&self) -> Result<(), ConfigError> {
        let ok = |v: f64| v.is_finite() && v > 0.0;
        let fine = match *self {
            CenterDepth::Metres => true,
            CenterDepth::Standardised { mean_m, spread_m } => ok(mean_m) && ok(spread_m),
            CenterDepth::Log { mean_m } => ok(mean_m),
        };
        if fine {
            Ok(())
        } else {
            Err(ConfigError::new(
                "depth",
                format!("{self:?}: the mean and spread must be positive and finite"),
            ))
        }
    }
}

/// Configuration of [`CenterVoting`].
#[derive(Config, Debug)]
pub struct CenterVotingConfig {
    /// Object classes `K` (background excluded).
    pub num_objects: usize,
    /// Backbone. \[PAPER\] B4; the CPU runs B0.
    #[config(default = "EfficientNetVariant::B4")]
    pub variant: EfficientNetVariant,
    /// BiFPN channels; `None`: EfficientDet's for the variant (D0 64, D1
    /// 88, D2 112, D3 160, D4 224). \[GAP\]; \[EXT\] EfficientDet.
    #[config(default = "None")]
    pub bifpn_width: Option<usize>,
    /// BiFPN layers; `None`: EfficientDet's (D0 3 … D4 7). \[GAP\];
    /// \[EXT\] EfficientDet.
    #[config(default = "None")]
    pub bifpn_repeats: Option<usize>,
    /// Output channels of the two transposed convolutions. \[GAP\]; spec
    /// §2.5 D3: 256, 128.
    #[config(default = "[256, 128]")]
    pub decoder_widths: [usize; 2],
    /// Depthwise-separable blocks after the decoder. \[PAPER\] 3.
    #[config(default = 3)]
    pub tail_blocks: usize,
    /// Head layout. \[GAP\]; default class-specific.
    #[config(default = "CenterHeadLayout::ClassSpecific")]
    pub head_layout: CenterHeadLayout,
    /// Inputs are zero-padded to a multiple of this (P7's stride) and the
    /// outputs cropped back. \[GAP\]; posekit: 128.
    #[config(default = 128)]
    pub pad_multiple: usize,
    /// Backbone stochastic depth. \[EXT\] 0.2.
    #[config(default = 0.2)]
    pub stochastic_depth: f64,
    /// What the depth head regresses. \[GAP\]; `Metres` here, the
    /// training runs standardise by their split ([`CenterDepth`]).
    #[config(default = "CenterDepth::Metres")]
    pub depth: CenterDepth,
}

/// EfficientDet's BiFPN `(width, repeats)` for a backbone variant.
pub fn efficientdet_bifpn(variant: EfficientNetVariant) -> (usize, usize) {
    match variant {
        EfficientNetVariant::B0 => (64, 3),
        EfficientNetVariant::B1 => (88, 4),
        EfficientNetVariant::B2 => (112, 5),
        EfficientNetVariant::B3 => (160, 6),
        EfficientNetVariant::B4 => (224, 7),
    }
}

/// The network's outputs, cropped to the input size.
#[derive(Debug, Clone)]
pub struct CenterVotingOutput {
    /// Class logits `[B, K + 1, H, W]` (0 = background).
    pub seg: Tensor<4>,
    /// Directions to the centre `[B, 2K, H, W]` (`[B, 2, H, W]`
    /// class-agnostic), `[class][x, y]`, not normalised.
    pub directions: Tensor<4>,
    /// Centre depth `[B, K, H, W]` (`[B, 1, H, W]`), metres.
    pub depth: Tensor<4>,
    /// The depth head's own output, before [`CenterDepth::decode`].
    pub depth_raw: Tensor<4>,
    /// How `depth_raw` becomes `depth`.
    pub depth_encoding: CenterDepth,
    /// Unit quaternions `[B, 4K, H, W]` (`[B, 4, H, W]`), `[class][w, x, y, z]`.
    pub quaternions: Tensor<4>,
    /// The layout of the three blocks above.
    pub layout: CenterHeadLayout,
}

impl CenterVotingOutput {
    /// Channel block of class `class` (0-based object index) in a head
    /// with `per_class` channels per class; the whole head when
    /// class-agnostic.
    fn block(&self, t: &Tensor<4>, class: usize, per_class: usize) -> Tensor<4> {
        match self.layout {
            CenterHeadLayout::ClassAgnostic => t.clone(),
            CenterHeadLayout::ClassSpecific => t.clone().narrow(1, class * per_class, per_class),
        }
    }

    /// Directions of object class `class` (0-based) `[B, 2, H, W]`.
    pub fn directions_of(&self, class: usize) -> Tensor<4> {
        self.block(&self.directions, class, 2)
    }

    /// Depth of object class `class` `[B, 1, H, W]`.
    pub fn depth_of(&self, class: usize) -> Tensor<4> {
        self.block(&self.depth, class, 1)
    }

    /// Quaternions of object class `class` `[B, 4, H, W]`.
    pub fn quaternions_of(&self, class: usize) -> Tensor<4> {
        self.block(&self.quaternions, class, 4)
    }
}

/// Depthwise 3×3 → pointwise 1×1 → BN → swish.
#[derive(Module, Debug)]
pub struct SeparableSwish {
    /// Depthwise 3×3 (no norm, no activation).
    pub depthwise: ConvNormAct,
    /// Pointwise 1×1 with BN and swish.
    pub pointwise: ConvNormAct,
}

impl SeparableSwish {
    fn new(c: usize, device: &Device) -> Self {
        Self {
            depthwise: ConvNormActConfig::new(c, c)
                .with_groups(c)
                .with_norm(false)
                .with_activation(Activation::Identity)
                .init(device),
            pointwise: ConvNormActConfig::new(c, c)
                .with_kernel_size(1)
                .with_activation(Activation::Silu)
                .init(device),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.pointwise.forward(self.depthwise.forward(x))
    }
}

/// The centre-voting network.
#[derive(Module, Debug)]
pub struct CenterVoting {
    /// EfficientNet backbone (headless).
    pub backbone: EfficientNet,
    /// 1×1 conv + BN from C2, C3, C4, C5 and (for P6) C5 to the BiFPN width.
    pub laterals: Vec<ConvNormAct>,
    /// BiFPN layers over P2–P7.
    pub bifpn: Vec<BiFpnLayer>,
    /// The two transposed-convolution stages (BN, swish).
    pub up: Vec<UpBlock>,
    /// The depthwise-separable blocks.
    pub tail: Vec<SeparableSwish>,
    /// Class logits, 1×1.
    pub seg_head: Conv2d,
    /// Directions, depth and quaternions, 1×1, linear.
    pub pose_head: Conv2d,
    #[module(skip)]
    layout: CenterHeadLayout,
    #[module(skip)]
    num_objects: usize,
    #[module(skip)]
    pad_multiple: usize,
    #[module(skip)]
    depth: CenterDepth,
}

impl CenterVotingConfig {
    /// Checks the configuration; the message names the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.num_objects == 0 {
            return Err(ConfigError::new(
                "num_objects",
                "num_objects must be at least 1",
            ));
        }
        if self.bifpn_width == Some(0) || self.decoder_widths.contains(&0) {
            return Err(ConfigError::new("widths", "widths must be positive"));
        }
        if self.bifpn_repeats == Some(0) {
            return Err(ConfigError::new(
                "bifpn_repeats",
                "bifpn_repeats needs at least one BiFPN layer",
            ));
        }
        if self.pad_multiple == 0 || !self.pad_multiple.is_multiple_of(4) {
            return Err(ConfigError::new(
                "pad_multiple",
                format!(
                    "pad_multiple {} must be a positive multiple of 4 (P2's stride)",
                    self.pad_multiple
                ),
            ));
        }
        self.depth.validate()?;
        if !(0.0..1.0).contains(&self.stochastic_depth) {
            return Err(ConfigError::new(
                "stochastic_depth",
                format!(
                    "stochastic_depth {} must be in [0, 1)",
                    self.stochastic_depth
                ),
            ));
        }
        Ok(())
    }

    /// BiFPN `(width, repeats)` after the variant defaults.
    pub fn bifpn(&self) -> (usize, usize) {
        let (w, d) = efficientdet_bifpn(self.variant);
        (
            self.bifpn_width.unwrap_or(w),
            self.bifpn_repeats.unwrap_or(d),
        )
    }

    /// Channels per class of the pose head: 2 directions, 1 depth, 4
    /// quaternion.
    pub const POSE_CHANNELS: usize = 7;

    /// Output channels of the pose head (`7K`, or 7 class-agnostic).
    pub fn pose_channels(&self) -> usize {
        match self.head_layout {
            CenterHeadLayout::ClassSpecific => Self::POSE_CHANNELS * self.num_objects,
            CenterHeadLayout::ClassAgnostic => Self::POSE_CHANNELS,
        }
    }

    /// Builds the network.
    ///
    /// # Panics
    /// On a configuration [`Self::validate`] rejects.
    pub fn init(&self, device: &Device) -> CenterVoting {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("CenterVotingConfig"));
        let backbone_cfg =
            EfficientNetConfig::new(self.variant).with_stochastic_depth(self.stochastic_depth);
        let [_, c2, c3, c4, c5] = backbone_cfg.feature_channels();
        let (w, repeats) = self.bifpn();
        let lateral = |cin: usize| {
            ConvNormActConfig::new(cin, w)
                .with_kernel_size(1)
                .with_activation(Activation::Identity)
                .init(device)
        };
        let [d1, d2] = self.decoder_widths;
        CenterVoting {
            backbone: backbone_cfg.init(device),
            laterals: [c2, c3, c4, c5, c5].into_iter().map(lateral).collect(),
            bifpn: (0..repeats)
                .map(|_| BiFpnLayerConfig::new(w, 6).init(device))
                .collect(),
            up: vec![
                UpBlock::new(6 * w, d1, Activation::Silu, device),
                UpBlock::new(d1, d2, Activation::Silu, device),
            ],
            tail: (0..self.tail_blocks)
                .map(|_| SeparableSwish::new(d2, device))
                .collect(),
            seg_head: Conv2dConfig::new([d2, self.num_objects + 1], [1, 1]).init(device),
            pose_head: Conv2dConfig::new([d2, self.pose_channels()], [1, 1]).init(device),
            layout: self.head_layout,
            num_objects: self.num_objects,
            pad_multiple: self.pad_multiple,
            depth: self.depth,
        }
    }
}

fn pool(x: Tensor<4>) -> Tensor<4> {
    max_pool2d(
        x,
        MaxPoolOptions::new([3, 3])
            .with_stride([2, 2])
            .with_padding([1, 1]),
    )
}

impl CenterVoting {
    /// Object classes `K`.
    pub fn num_objects(&self) -> usize {
        self.num_objects
    }

    /// The head layout.
    pub fn layout(&self) -> CenterHeadLayout {
        self.layout
    }

    /// What the depth head regresses.
    pub fn depth_encoding(&self) -> CenterDepth {
        self.depth
    }

    /// # Shapes
    /// - input `[B, 3, H, W]` (ImageNet-normalised RGB, any size)
    /// - output: [`CenterVotingOutput`] at `H×W`
    pub fn forward(&self, x: Tensor<4>) -> CenterVotingOutput {
        self.heads(self.features(x))
    }

    /// The feature map every head reads `[B, C, H, W]` (the last
    /// separable block's output, cropped to the input size).
    pub fn features(&self, x: Tensor<4>) -> Tensor<4> {
        let [b, c, h, w] = x.dims();
        let m = self.pad_multiple;
        let (hp, wp) = (h.div_ceil(m) * m, w.div_ceil(m) * m);
        let x = if (hp, wp) == (h, w) {
            x
        } else {
            let device = x.device();
            Tensor::zeros([b, c, hp, wp], &device).slice_assign([0..b, 0..c, 0..h, 0..w], x)
        };
        let f = self.backbone.forward(x);
        let l = &self.laterals;
        let p6 = pool(l[4].forward(f.c5.clone()));
        let p7 = pool(p6.clone());
        let levels = vec![
            l[0].forward(f.c2),
            l[1].forward(f.c3),
            l[2].forward(f.c4),
            l[3].forward(f.c5),
            p6,
            p7,
        ];
        let levels = self.bifpn.iter().fold(levels, |p, layer| layer.forward(p));
        let [_, _, h2, w2] = levels[0].dims();
        let fused: Vec<Tensor<4>> = levels
            .into_iter()
            .map(|p| resize(p, [h2, w2], ResizeMode::Bilinear))
            .collect();
        let feat = self
            .up
            .iter()
            .fold(Tensor::cat(fused, 1), |t, up| up.forward(t));
        let feat = self.tail.iter().fold(feat, |t, blk| blk.forward(t));
        if (hp, wp) == (h, w) {
            feat
        } else {
            let [bb, cc, _, _] = feat.dims();
            feat.slice([0..bb, 0..cc, 0..h, 0..w])
        }
    }

    /// The outputs of feature map `features` ([`Self::features`]).
    pub fn heads(&self, features: Tensor<4>) -> CenterVotingOutput {
        let [b, _, h, w] = features.dims();
        let seg = self.seg_head.forward(features.clone());
        let pose = self.pose_head.forward(features);
        let k = match self.layout {
            CenterHeadLayout::ClassSpecific => self.num_objects,
            CenterHeadLayout::ClassAgnostic => 1,
        };
        let directions = pose.clone().narrow(1, 0, 2 * k);
        let depth_raw = pose.clone().narrow(1, 2 * k, k);
        let raw = pose.narrow(1, 3 * k, 4 * k).reshape([b, k, 4, h, w]);
        let norm = raw.clone().square().sum_dim(2).add_scalar(1e-12).sqrt();
        let quaternions = (raw / norm).reshape([b, 4 * k, h, w]);
        CenterVotingOutput {
            seg,
            directions,
            depth: self.depth.decode(depth_raw.clone()),
            depth_raw,
            depth_encoding: self.depth,
            quaternions,
            layout: self.layout,
        }
    }
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
