//! Pre-activation ResNet-50 v2 (He et al., ECCV 2016,
//! <https://arxiv.org/abs/1603.05027>), the keypoint-voting net's backbone,
//! in timm's `resnetv2_50` form (torchvision has no v2): batch norm + ReLU
//! *before* each convolution, the stride on the 3×3 convolution, the
//! projection shortcut taken from the pre-activated input, and one final
//! norm + ReLU after the last stage.
//!
//! Parameter paths are timm's `state_dict` keys exactly (`stem.conv`,
//! `stages.S.blocks.B.{norm1,conv1,…,downsample.conv}`, `norm`, `head.fc`),
//! so no remap table is needed. Output stride 8 or 16 comes from
//! `replace_stride_with_dilation` with the same rule as
//! [`super::resnet`] (timm's `output_stride`).

use crate::conv::{Conv2d, Conv2dConfig, resnet_conv};
use crate::ops::{batch_norm_relu, max_pool2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig};
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};

use super::BackboneFeatures;
use super::resnet::stage_schedule;
use crate::config::{ConfigError, ensure};

/// Configuration of [`ResNetV2`].
#[derive(Config, Debug)]
pub struct ResNetV2Config {
    /// Bottlenecks per stage. \[EXT\] ResNet-50: `[3, 4, 6, 3]`.
    #[config(default = "[3, 4, 6, 3]")]
    pub layers: [usize; 4],
    /// Replace the stride of stages 2–4 by dilation.
    #[config(default = "[false, false, false]")]
    pub replace_stride_with_dilation: [bool; 3],
    /// Input channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Classifier outputs (a 1×1 convolution `head.fc` as in timm); `None` = headless.
    #[config(default = "None")]
    pub num_classes: Option<usize>,
}

impl ResNetV2Config {
    /// # Errors
    /// On an empty stage, zero input channels or zero classes.
    pub fn validate(&self) -> Result<(), ConfigError> {
        ensure(
            self.layers.iter().all(|&n| n > 0),
            "layers",
            "every stage needs at least one block",
        )?;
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
        Ok(())
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> ResNetV2 {
        self.validate().unwrap_or_else(|e| e.panic_in("ResNetV2"));
        let mut inplanes = 64;
        let schedule = stage_schedule(self.replace_stride_with_dilation);
        let stages = self
            .layers
            .iter()
            .zip([64usize, 128, 256, 512].into_iter().zip(schedule))
            .map(|(&n, (planes, (stride, first_dilation, dilation)))| {
                let out = planes * 4;
                let blocks = (0..n)
                    .map(|b| {
                        let (cin, s, d) = if b == 0 {
                            (inplanes, stride, first_dilation)
                        } else {
                            (out, 1, dilation)
                        };
                        PreActBottleneck {
                            downsample: (b == 0).then(|| DownsampleConv {
                                conv: resnet_conv(cin, out, 1, s, 1, device),
                            }),
                            norm1: BatchNormConfig::new(cin).init(device),
                            conv1: resnet_conv(cin, planes, 1, 1, 1, device),
                            norm2: BatchNormConfig::new(planes).init(device),
                            conv2: resnet_conv(planes, planes, 3, s, d, device),
                            norm3: BatchNormConfig::new(planes).init(device),
                            conv3: resnet_conv(planes, out, 1, 1, 1, device),
                        }
                    })
                    .collect();
                inplanes = out;
                ResNetV2Stage { blocks }
            })
            .collect();
        ResNetV2 {
            stem: ResNetV2Stem {
                conv: resnet_conv(self.in_channels, 64, 7, 2, 1, device),
            },
            stages,
            norm: BatchNormConfig::new(2048).init(device),
            head: self.num_classes.map(|n| ResNetV2Head {
                fc: Conv2dConfig::new([2048, n], [1, 1]).init(device),
            }),
        }
    }
}

/// Stem: a 7×7 stride-2 convolution (max pool follows in `forward`).
#[derive(Module, Debug)]
pub struct ResNetV2Stem {
    /// The convolution.
    pub conv: Conv2d,
}

/// The 1×1 projection shortcut (timm's `DownsampleConv` with `preact=True`:
/// no norm).
#[derive(Module, Debug)]
pub struct DownsampleConv {
    /// 1×1 strided convolution.
    pub conv: Conv2d,
}

/// A pre-activation bottleneck.
#[derive(Module, Debug)]
pub struct PreActBottleneck {
    /// Projection shortcut (first block of a stage).
    pub downsample: Option<DownsampleConv>,
    /// Norm + ReLU before `conv1` (also feeds the shortcut).
    pub norm1: BatchNorm,
    /// 1×1 reduction.
    pub conv1: Conv2d,
    /// Norm + ReLU before `conv2`.
    pub norm2: BatchNorm,
    /// 3×3 convolution (strided / dilated).
    pub conv2: Conv2d,
    /// Norm + ReLU before `conv3`.
    pub norm3: BatchNorm,
    /// 1×1 expansion to `4·planes`.
    pub conv3: Conv2d,
}

impl PreActBottleneck {
    /// # Shapes
    /// - input `[B, C_in, H, W]`, output `[B, 4·planes, ⌈H/s⌉, ⌈W/s⌉]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let pre = batch_norm_relu(&self.norm1, x.clone());
        let shortcut = match &self.downsample {
            Some(d) => d.conv.forward(pre.clone()),
            None => x,
        };
        let h = self.conv1.forward(pre);
        let h = self.conv2.forward(batch_norm_relu(&self.norm2, h));
        let h = self.conv3.forward(batch_norm_relu(&self.norm3, h));
        h + shortcut
    }
}

/// One stage.
#[derive(Module, Debug)]
pub struct ResNetV2Stage {
    /// Its blocks.
    pub blocks: Vec<PreActBottleneck>,
}

/// Classifier head (timm's `ClassifierHead` with a 1×1 convolution).
#[derive(Module, Debug)]
pub struct ResNetV2Head {
    /// 1×1 convolution with bias, 2048 → classes.
    pub fc: Conv2d,
}

/// Pre-activation ResNet v2.
#[derive(Module, Debug)]
pub struct ResNetV2 {
    /// Stem.
    pub stem: ResNetV2Stem,
    /// Four stages.
    pub stages: Vec<ResNetV2Stage>,
    /// Final norm + ReLU.
    pub norm: BatchNorm,
    /// Classifier, if configured.
    pub head: Option<ResNetV2Head>,
}

impl ResNetV2 {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output: [`BackboneFeatures`] (timm's `features_only` taps) — `c1`
    ///   the stem convolution (64 channels, stride 2), `c2` … `c4` stages 1–3
    ///   (256, 512, 1024 channels; not normalised: pre-activation), `c5`
    ///   stage 4 after the final norm + ReLU (2048, stride 32)
    pub fn forward(&self, x: Tensor<4>) -> BackboneFeatures {
        let c1 = self.stem.conv.forward(x);
        let mut h = max_pool2d(
            c1.clone(),
            MaxPoolOptions::new([3, 3])
                .with_stride([2, 2])
                .with_padding([1, 1]),
        );
        let mut outs = Vec::with_capacity(4);
        for stage in &self.stages {
            h = stage.blocks.iter().fold(h, |h, b| b.forward(h));
            outs.push(h.clone());
        }
        let c5 = batch_norm_relu(&self.norm, h);
        BackboneFeatures {
            c1,
            c2: outs[0].clone(),
            c3: outs[1].clone(),
            c4: outs[2].clone(),
            c5,
        }
    }

    /// ImageNet logits, `None` when headless.
    ///
    /// # Shapes
    /// - input `[B, C_in, H, W]`, output `[B, num_classes]`
    pub fn classify(&self, x: Tensor<4>) -> Option<Tensor<2>> {
        let head = self.head.as_ref()?;
        let pooled = adaptive_avg_pool2d(self.forward(x).c5, [1, 1]);
        let y = head.fc.forward(pooled);
        let [b, c, _, _] = y.dims();
        Some(y.reshape([b, c]))
    }
}
