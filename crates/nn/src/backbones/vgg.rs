//! VGG (Simonyan & Zisserman, ICLR 2015, <https://arxiv.org/abs/1409.1556>)
//! without batch norm, as torchvision's `vgg11/13/16/19`, and the SSD300 base
//! network (Liu et al., ECCV 2016, <https://arxiv.org/abs/1512.02325>): VGG16
//! with `pool3` in ceil mode, `pool5` 3×3/1, and `fc6`/`fc7` as a dilated 3×3
//! (dilation 6) and a 1×1 convolution.
//!
//! torchvision numbers `features` over every layer of a `Sequential`
//! (convolutions at 0, 2, 5, 7, …) and `classifier` at 0, 3, 6; here both are
//! lists of just the parametrised layers, and loading renumbers the indices
//! contiguously ([`crate::weights::TorchLayout::contiguous_indices`]).

use crate::config::{ConfigError, ensure};
use crate::conv::{Conv2d, Conv2dConfig};
use crate::ops::{batch_norm_relu, max_pool2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{
    BatchNorm, BatchNormConfig, Dropout, DropoutConfig, Linear, LinearConfig, PaddingConfig2d,
};
use burn::tensor::activation::relu;
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};

/// A VGG depth.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum VggDepth {
    /// Configuration A.
    Vgg11,
    /// Configuration B.
    Vgg13,
    /// Configuration D.
    Vgg16,
    /// Configuration E.
    Vgg19,
}

impl VggDepth {
    /// Convolutions per block (five blocks, widths 64, 128, 256, 512, 512).
    pub fn blocks(self) -> [usize; 5] {
        match self {
            VggDepth::Vgg11 => [1, 1, 2, 2, 2],
            VggDepth::Vgg13 => [2, 2, 2, 2, 2],
            VggDepth::Vgg16 => [2, 2, 3, 3, 3],
            VggDepth::Vgg19 => [2, 2, 4, 4, 4],
        }
    }
}

const WIDTHS: [usize; 5] = [64, 128, 256, 512, 512];

fn conv3x3(cin: usize, cout: usize, dilation: usize, device: &Device) -> Conv2d {
    Conv2dConfig::new([cin, cout], [3, 3])
        .with_dilation([dilation, dilation])
        .with_padding(PaddingConfig2d::Explicit(
            dilation, dilation, dilation, dilation,
        ))
        .init(device)
}

fn build_features(
    depth: VggDepth,
    in_channels: usize,
    divisor: usize,
    device: &Device,
) -> Vec<Conv2d> {
    let mut convs = Vec::new();
    let mut c = in_channels;
    for (n, w) in depth.blocks().into_iter().zip(WIDTHS) {
        for _ in 0..n {
            convs.push(conv3x3(c, w / divisor, 1, device));
            c = w / divisor;
        }
    }
    convs
}

fn pool2(x: Tensor<4>, ceil: bool) -> Tensor<4> {
    max_pool2d(x, MaxPoolOptions::new([2, 2]).with_ceil_mode(ceil))
}

/// Runs the five blocks, returning each block's last activation (before its
/// pool). `norms` is empty or holds one batch norm per convolution.
fn run_blocks(
    convs: &[Conv2d],
    norms: &[BatchNorm],
    depth: VggDepth,
    x: Tensor<4>,
    ceil_pool3: bool,
) -> [Tensor<4>; 5] {
    let mut outs = Vec::with_capacity(5);
    let mut i = 0;
    let mut h = x;
    for (b, n) in depth.blocks().into_iter().enumerate() {
        if b > 0 {
            h = pool2(h, ceil_pool3 && b == 3);
        }
        for _ in 0..n {
            h = convs[i].forward(h);
            h = match norms.get(i) {
                Some(norm) => batch_norm_relu(norm, h),
                None => relu(h),
            };
            i += 1;
        }
        outs.push(h.clone());
    }
    outs.try_into().expect("five blocks")
}

/// Configuration of [`Vgg`].
#[derive(Config, Debug)]
pub struct VggConfig {
    /// Depth.
    #[config(default = "VggDepth::Vgg16")]
    pub depth: VggDepth,
    /// Input channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Classifier outputs (`fc6`–`fc8` over a 7×7 pool); `None` = headless.
    #[config(default = "None")]
    pub num_classes: Option<usize>,
    /// Classifier dropout. \[EXT\] torchvision 0.5.
    #[config(default = 0.5)]
    pub dropout: f64,
    /// Every convolution width (64 … 512) is divided by this. 1 is the
    /// published network (and loads torchvision's weights); 4 or 8 give the
    /// reduced-width trunks of CPU-budget configs. The classifier keeps its
    /// 4096 units.
    #[config(default = 1)]
    pub width_divisor: usize,
    /// Batch norm after every convolution, before its ReLU (torchvision's
    /// `vgg16_bn` layout, without its key numbering). Off in VGG; on helps
    /// training from scratch.
    #[config(default = false)]
    pub batch_norm: bool,
}

impl VggConfig {
    /// # Errors
    /// On zero input channels or classes.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.in_channels > 0,
            "in_channels",
            "in_channels must be positive",
        )?;
        ensure(
            self.num_classes != Some(0),
            "num_classes",
            "num_classes must be positive",
        )?;
        ensure(
            (1..=64).contains(&self.width_divisor),
            "width_divisor",
            "width_divisor must be in 1..=64",
        )?;
        Ok(())
    }

    /// Channels of the last block (512 over the divisor).
    pub fn out_channels(&self) -> usize {
        WIDTHS[4] / self.width_divisor
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> Vgg {
        self.validate().unwrap_or_else(|e| e.panic_in("Vgg"));
        let c5 = self.out_channels();
        let classifier = match self.num_classes {
            Some(n) => vec![
                LinearConfig::new(c5 * 7 * 7, 4096).init(device),
                LinearConfig::new(4096, 4096).init(device),
                LinearConfig::new(4096, n).init(device),
            ],
            None => Vec::new(),
        };
        let features = build_features(self.depth, self.in_channels, self.width_divisor, device);
        let norms = if self.batch_norm {
            features
                .iter()
                .map(|c| BatchNormConfig::new(c.weight.dims()[0]).init(device))
                .collect()
        } else {
            Vec::new()
        };
        Vgg {
            features,
            norms,
            classifier,
            dropout: DropoutConfig::new(self.dropout).init(),
            depth: self.depth,
        }
    }
}

/// Named feature maps of a VGG: each block's last ReLU output (channel
/// counts at `width_divisor` 1).
#[derive(Debug, Clone)]
pub struct VggFeatures {
    /// `conv1_x`, 64 channels, stride 1.
    pub conv1: Tensor<4>,
    /// `conv2_x`, 128 channels, stride 2.
    pub conv2: Tensor<4>,
    /// `conv3_x`, 256 channels, stride 4.
    pub conv3: Tensor<4>,
    /// `conv4_x`, 512 channels, stride 8.
    pub conv4: Tensor<4>,
    /// `conv5_x`, 512 channels, stride 16.
    pub conv5: Tensor<4>,
}

/// VGG without batch norm.
#[derive(Module, Debug)]
pub struct Vgg {
    /// The convolutions, in order.
    pub features: Vec<Conv2d>,
    /// With batch norm, one per convolution; empty without.
    pub norms: Vec<BatchNorm>,
    /// `fc6`, `fc7`, `fc8` (empty when headless).
    pub classifier: Vec<Linear>,
    /// Dropout after `fc6` and `fc7`.
    pub dropout: Dropout,
    /// Depth.
    #[module(skip)]
    pub depth: VggDepth,
}

impl Vgg {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output: [`VggFeatures`] (floor pooling, as torchvision)
    pub fn forward(&self, x: Tensor<4>) -> VggFeatures {
        let [conv1, conv2, conv3, conv4, conv5] =
            run_blocks(&self.features, &self.norms, self.depth, x, false);
        VggFeatures {
            conv1,
            conv2,
            conv3,
            conv4,
            conv5,
        }
    }

    /// ImageNet logits (`pool5`, 7×7 adaptive average pool, three FC layers),
    /// `None` when headless.
    ///
    /// # Shapes
    /// - input `[B, C_in, H, W]`, output `[B, num_classes]`
    pub fn classify(&self, x: Tensor<4>) -> Option<Tensor<2>> {
        let [fc6, fc7, fc8] = self.classifier.as_slice() else {
            return None;
        };
        let h = pool2(self.forward(x).conv5, false);
        let [b, c, _, _] = h.dims();
        let h = adaptive_avg_pool2d(h, [7, 7]).reshape([b, c * 7 * 7]);
        let h = self.dropout.forward(relu(fc6.forward(h)));
        let h = self.dropout.forward(relu(fc7.forward(h)));
        Some(fc8.forward(h))
    }
}

/// Configuration of [`SsdVggBase`].
#[derive(Config, Debug)]
pub struct SsdVggBaseConfig {
    /// Input channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Dilation of `fc6`. \[PAPER\] SSD: 6.
    #[config(default = 6)]
    pub fc6_dilation: usize,
    /// Every width (64 … 512 of VGG16, 1024 of `fc6`/`fc7`) is divided by
    /// this. \[EXT\]: 1 is SSD300 (and loads torchvision's weights); 4 or 8
    /// give the reduced-width bases of CPU-budget configs.
    #[config(default = 1)]
    pub width_divisor: usize,
    /// Batch norm after every convolution (before its ReLU). \[EXT\]: off in
    /// SSD and torchvision; on helps training from scratch.
    #[config(default = false)]
    pub batch_norm: bool,
}

impl SsdVggBaseConfig {
    /// The widths of the 13 VGG16 convolutions and of `fc6`/`fc7`.
    ///
    /// # Panics
    /// When the divisor is zero or leaves a width of zero.
    pub fn widths(&self) -> ([usize; 13], usize) {
        assert!(
            self.width_divisor > 0 && self.width_divisor <= 64,
            "SsdVggBase: width_divisor must be in 1..=64"
        );
        let mut widths = [0; 13];
        let mut i = 0;
        for (n, w) in VggDepth::Vgg16.blocks().into_iter().zip(WIDTHS) {
            for _ in 0..n {
                widths[i] = w / self.width_divisor;
                i += 1;
            }
        }
        (widths, 1024 / self.width_divisor)
    }

    /// Builds the base network.
    ///
    /// # Panics
    /// On zero input channels or dilation, or a divisor outside 1..=64.
    pub fn init(&self, device: &Device) -> SsdVggBase {
        assert!(
            self.in_channels > 0,
            "SsdVggBase: in_channels must be positive"
        );
        assert!(
            self.fc6_dilation > 0,
            "SsdVggBase: fc6_dilation must be positive"
        );
        let (widths, fc) = self.widths();
        let mut c = self.in_channels;
        let features = widths
            .iter()
            .map(|&w| {
                let conv = conv3x3(c, w, 1, device);
                c = w;
                conv
            })
            .collect();
        let norms = if self.batch_norm {
            widths
                .iter()
                .chain([&fc, &fc])
                .map(|&w| BatchNormConfig::new(w).init(device))
                .collect()
        } else {
            Vec::new()
        };
        SsdVggBase {
            features,
            fc6: conv3x3(c, fc, self.fc6_dilation, device),
            fc7: Conv2dConfig::new([fc, fc], [1, 1]).init(device),
            norms,
        }
    }
}

/// SSD300's outputs of the base network.
#[derive(Debug, Clone)]
pub struct SsdVggFeatures {
    /// `conv4_3` (512 channels at full width; 38×38 for a 300×300 input).
    pub conv4_3: Tensor<4>,
    /// `fc7` (1024 channels at full width; 19×19 for 300×300).
    pub fc7: Tensor<4>,
}

/// VGG16 with SSD's modifications; `features` loads from a torchvision
/// VGG16 checkpoint (the classifier keys are reported as unused).
#[derive(Module, Debug)]
pub struct SsdVggBase {
    /// The 13 VGG16 convolutions, `conv1_1` … `conv5_3`.
    pub features: Vec<Conv2d>,
    /// `fc6` as a dilated 3×3 convolution, 512 → 1024.
    pub fc6: Conv2d,
    /// `fc7` as a 1×1 convolution, 1024 → 1024.
    pub fc7: Conv2d,
    /// With batch norm, one per convolution (the 13, then `fc6`, `fc7`);
    /// empty without.
    pub norms: Vec<BatchNorm>,
}

impl SsdVggBase {
    fn act(&self, i: usize, x: Tensor<4>) -> Tensor<4> {
        match self.norms.get(i) {
            Some(norm) => batch_norm_relu(norm, x),
            None => relu(x),
        }
    }

    /// # Shapes
    /// - input `[B, C_in, 300, 300]`
    /// - output `conv4_3: [B, 512, 38, 38]`, `fc7: [B, 1024, 19, 19]` (widths
    ///   divided by `width_divisor`)
    pub fn forward(&self, x: Tensor<4>) -> SsdVggFeatures {
        let mut h = x;
        let mut i = 0;
        let mut conv4_3 = None;
        for (b, n) in VggDepth::Vgg16.blocks().into_iter().enumerate() {
            if b > 0 {
                // pool3 in ceil mode: 75 → 38.
                h = pool2(h, b == 3);
            }
            for _ in 0..n {
                h = self.act(i, self.features[i].forward(h));
                i += 1;
            }
            if b == 3 {
                conv4_3 = Some(h.clone());
            }
        }
        let pool5 = max_pool2d(
            h,
            MaxPoolOptions::new([3, 3])
                .with_stride([1, 1])
                .with_padding([1, 1]),
        );
        let fc6 = self.act(13, self.fc6.forward(pool5));
        let fc7 = self.act(14, self.fc7.forward(fc6));
        SsdVggFeatures {
            conv4_3: conv4_3.expect("VGG16 has a fourth block"),
            fc7,
        }
    }
}
