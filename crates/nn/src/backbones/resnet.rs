//! ResNet-18/34/50/101 (He et al., CVPR 2016, <https://arxiv.org/abs/1512.03385>)
//! in torchvision's v1.5 form: the stride of a bottleneck sits on its 3×3
//! convolution, and `replace_stride_with_dilation` trades the stride of
//! `layer2`–`layer4` for dilation (output stride 8 or 16), as DenseFusion's
//! and PSPNet's colour streams and PVNet use it.
//!
//! Parameter paths are torchvision's `state_dict` keys except for the
//! shortcut (`downsample.0`/`downsample.1` here `downsample.conv`/
//! `downsample.bn`), see [`ResNet::torch_remap`].
//!
//! **NOTE:** torchvision refuses dilation in `BasicBlock`; here a dilated
//! basic block dilates both of its 3×3 convolutions (padding = dilation), the
//! form DenseFusion's PSPNet ResNet-18 uses, so ResNet-18/34 also reach output
//! stride 8. The first block of a dilated stage keeps the previous dilation,
//! as torchvision's `_make_layer` does for bottlenecks, unless
//! [`DilationRule::EveryBlock`] dilates it too (clean-pvnet's ResNet).

use crate::conv::{Conv2d, resnet_conv};
use crate::ops::{batch_norm, batch_norm_relu, max_pool2d};
use burn::config::Config;
use burn::module::Module;
use burn::nn::{BatchNorm, BatchNormConfig, Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};

use super::BackboneFeatures;
use crate::config::{ConfigError, ensure};

/// Depth of a ResNet: block type and blocks per stage.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum ResNetDepth {
    /// Basic blocks `[2, 2, 2, 2]`.
    R18,
    /// Basic blocks `[3, 4, 6, 3]`.
    R34,
    /// Bottlenecks `[3, 4, 6, 3]`.
    R50,
    /// Bottlenecks `[3, 4, 23, 3]`.
    R101,
}

impl ResNetDepth {
    /// Blocks in `layer1` … `layer4`.
    pub fn layers(self) -> [usize; 4] {
        match self {
            ResNetDepth::R18 => [2, 2, 2, 2],
            ResNetDepth::R34 | ResNetDepth::R50 => [3, 4, 6, 3],
            ResNetDepth::R101 => [3, 4, 23, 3],
        }
    }

    /// Whether the blocks are bottlenecks (expansion 4).
    pub fn bottleneck(self) -> bool {
        matches!(self, ResNetDepth::R50 | ResNetDepth::R101)
    }

    /// Output channels of a block with `planes` base channels.
    pub fn expansion(self) -> usize {
        if self.bottleneck() { 4 } else { 1 }
    }
}

/// Which blocks of a stage that trades its stride for dilation are dilated.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum DilationRule {
    /// torchvision's: the first block keeps the previous stage's dilation,
    /// the others take the new one.
    Torchvision,
    /// Every block takes the new dilation, the first included (clean-pvnet's
    /// ResNet for PVNet, which dilates a stage once it has reached its
    /// output stride).
    EveryBlock,
}

/// Configuration of [`ResNet`].
#[derive(Config, Debug)]
pub struct ResNetConfig {
    /// Depth.
    pub depth: ResNetDepth,
    /// Replace the stride of `layer2`, `layer3`, `layer4` by dilation
    /// (torchvision's `replace_stride_with_dilation`). `[false, true, true]`
    /// gives output stride 8.
    #[config(default = "[false, false, false]")]
    pub replace_stride_with_dilation: [bool; 3],
    /// Which blocks of a dilated stage are dilated.
    #[config(default = "DilationRule::Torchvision")]
    pub dilation_rule: DilationRule,
    /// Input channels (3 for RGB; torchvision fixes 3).
    #[config(default = 3)]
    pub in_channels: usize,
    /// Classifier outputs; `None` builds the headless backbone (no `fc`).
    #[config(default = "None")]
    pub num_classes: Option<usize>,
}

impl ResNetConfig {
    /// Checks the configuration.
    ///
    /// # Errors
    /// On zero input channels or zero classes.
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
        Ok(())
    }

    /// Channels of `layer1` … `layer4`.
    pub fn stage_channels(&self) -> [usize; 4] {
        [64, 128, 256, 512].map(|p| p * self.depth.expansion())
    }

    /// Output stride of `layer4` (32, 16 or 8).
    pub fn output_stride(&self) -> usize {
        32 >> self
            .replace_stride_with_dilation
            .iter()
            .filter(|d| **d)
            .count()
    }

    /// Builds the network with torchvision's initialisation (Kaiming-normal
    /// fan-out convolutions, unit batch-norm scales).
    pub fn init(&self, device: &Device) -> ResNet {
        self.validate().unwrap_or_else(|e| e.panic_in("ResNet"));
        let conv1 = resnet_conv(self.in_channels, 64, 7, 2, 1, device);
        let bn1 = BatchNormConfig::new(64).init(device);
        let mut inplanes = 64;
        let schedule = stage_schedule(self.replace_stride_with_dilation);
        let mut stages = Vec::with_capacity(4);
        for (&blocks, (planes, (stride, previous_dilation, dilation))) in self
            .depth
            .layers()
            .iter()
            .zip([64, 128, 256, 512].into_iter().zip(schedule))
        {
            let out = planes * self.depth.expansion();
            let mut layer = Vec::with_capacity(blocks);
            for b in 0..blocks {
                let first = match self.dilation_rule {
                    DilationRule::Torchvision => previous_dilation,
                    DilationRule::EveryBlock => dilation,
                };
                let (s, d, cin) = if b == 0 {
                    (stride, first, inplanes)
                } else {
                    (1, dilation, out)
                };
                layer.push(ResBlock::new(self.depth, cin, planes, s, d, device));
            }
            inplanes = out;
            stages.push(layer);
        }
        let [layer1, layer2, layer3, layer4]: [Vec<ResBlock>; 4] =
            stages.try_into().expect("four stages");
        let fc = self
            .num_classes
            .map(|n| LinearConfig::new(inplanes, n).init(device));
        ResNet {
            conv1,
            bn1,
            layer1,
            layer2,
            layer3,
            layer4,
            fc,
        }
    }
}

/// Per stage `(stride, first-block dilation, dilation)` under torchvision's
/// `replace_stride_with_dilation` rule: a dilated stage trades its stride 2
/// for doubled dilation, and its first block keeps the previous dilation.
pub(crate) fn stage_schedule(
    replace_stride_with_dilation: [bool; 3],
) -> [(usize, usize, usize); 4] {
    let mut dilation = 1;
    let mut out = [(1, 1, 1); 4];
    for (i, slot) in out.iter_mut().enumerate() {
        let mut stride = if i == 0 { 1 } else { 2 };
        let previous = dilation;
        if i > 0 && replace_stride_with_dilation[i - 1] {
            dilation *= stride;
            stride = 1;
        }
        *slot = (stride, previous, dilation);
    }
    out
}

/// The 1×1 projection shortcut of a block that changes shape.
#[derive(Module, Debug)]
pub struct Downsample {
    /// 1×1 strided convolution (torch `downsample.0`).
    pub conv: Conv2d,
    /// Batch norm (torch `downsample.1`).
    pub bn: BatchNorm,
}

/// A basic block (two 3×3 convolutions) or a bottleneck (1×1, 3×3, 1×1),
/// with torchvision's field names.
#[derive(Module, Debug)]
pub struct ResBlock {
    /// First convolution (3×3 strided in a basic block, 1×1 in a bottleneck).
    pub conv1: Conv2d,
    /// Its batch norm.
    pub bn1: BatchNorm,
    /// Second convolution (3×3; strided in a bottleneck).
    pub conv2: Conv2d,
    /// Its batch norm.
    pub bn2: BatchNorm,
    /// Bottleneck only: the 1×1 expansion to `4·planes`.
    pub conv3: Option<Conv2d>,
    /// Bottleneck only: its batch norm.
    pub bn3: Option<BatchNorm>,
    /// Projection shortcut when stride or channels change.
    pub downsample: Option<Downsample>,
}

impl ResBlock {
    fn new(
        depth: ResNetDepth,
        inplanes: usize,
        planes: usize,
        stride: usize,
        dilation: usize,
        device: &Device,
    ) -> Self {
        let out = planes * depth.expansion();
        let bn = |c: usize| BatchNormConfig::new(c).init(device);
        let downsample = (stride != 1 || inplanes != out).then(|| Downsample {
            conv: resnet_conv(inplanes, out, 1, stride, 1, device),
            bn: bn(out),
        });
        if depth.bottleneck() {
            ResBlock {
                conv1: resnet_conv(inplanes, planes, 1, 1, 1, device),
                bn1: bn(planes),
                conv2: resnet_conv(planes, planes, 3, stride, dilation, device),
                bn2: bn(planes),
                conv3: Some(resnet_conv(planes, out, 1, 1, 1, device)),
                bn3: Some(bn(out)),
                downsample,
            }
        } else {
            ResBlock {
                conv1: resnet_conv(inplanes, planes, 3, stride, dilation, device),
                bn1: bn(planes),
                conv2: resnet_conv(planes, planes, 3, 1, dilation, device),
                bn2: bn(planes),
                conv3: None,
                bn3: None,
                downsample,
            }
        }
    }

    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output `[B, C_out, ⌈H/s⌉, ⌈W/s⌉]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(d) => batch_norm(&d.bn, d.conv.forward(x.clone())),
            None => x.clone(),
        };
        let h = batch_norm_relu(&self.bn1, self.conv1.forward(x));
        let h = self.conv2.forward(h);
        let h = match (&self.conv3, &self.bn3) {
            (Some(conv3), Some(bn3)) => {
                batch_norm(bn3, conv3.forward(batch_norm_relu(&self.bn2, h)))
            }
            _ => batch_norm(&self.bn2, h),
        };
        relu(h + identity)
    }
}

/// A ResNet backbone with an optional classifier.
#[derive(Module, Debug)]
pub struct ResNet {
    /// 7×7 stride-2 stem convolution.
    pub conv1: Conv2d,
    /// Stem batch norm.
    pub bn1: BatchNorm,
    /// Stage 1 (stride 4).
    pub layer1: Vec<ResBlock>,
    /// Stage 2.
    pub layer2: Vec<ResBlock>,
    /// Stage 3.
    pub layer3: Vec<ResBlock>,
    /// Stage 4.
    pub layer4: Vec<ResBlock>,
    /// ImageNet classifier, if configured.
    pub fc: Option<Linear>,
}

impl ResNet {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output: [`BackboneFeatures`] — `c1` after the stem (64 channels,
    ///   stride 2), `c2` … `c5` = `layer1` … `layer4`
    ///   ([`ResNetConfig::stage_channels`]; strides 4, 8, 16, 32 undilated)
    pub fn forward(&self, x: Tensor<4>) -> BackboneFeatures {
        let c1 = batch_norm_relu(&self.bn1, self.conv1.forward(x));
        let pooled = max_pool2d(
            c1.clone(),
            MaxPoolOptions::new([3, 3])
                .with_stride([2, 2])
                .with_padding([1, 1]),
        );
        let run = |layer: &[ResBlock], x: Tensor<4>| layer.iter().fold(x, |h, b| b.forward(h));
        let c2 = run(&self.layer1, pooled);
        let c3 = run(&self.layer2, c2.clone());
        let c4 = run(&self.layer3, c3.clone());
        let c5 = run(&self.layer4, c4.clone());
        BackboneFeatures { c1, c2, c3, c4, c5 }
    }

    /// ImageNet logits (global average pool + `fc`), `None` without a classifier.
    ///
    /// # Shapes
    /// - input `[B, C_in, H, W]`, output `[B, num_classes]`
    pub fn classify(&self, x: Tensor<4>) -> Option<Tensor<2>> {
        let fc = self.fc.as_ref()?;
        let c5 = self.forward(x).c5;
        let [b, c, _, _] = c5.dims();
        Some(fc.forward(adaptive_avg_pool2d(c5, [1, 1]).reshape([b, c])))
    }

    /// The remap from torchvision keys to this module's paths (regex → replacement).
    pub fn torch_remap() -> Vec<(String, String)> {
        vec![
            // torch's shortcut is `Sequential(conv1x1, BatchNorm2d)`.
            (r"\.downsample\.0\.".into(), ".downsample.conv.".into()),
            (r"\.downsample\.1\.".into(), ".downsample.bn.".into()),
        ]
    }
}
