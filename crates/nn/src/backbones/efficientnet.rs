//! EfficientNet-B0 … B4 (Tan & Le, ICML 2019, <https://arxiv.org/abs/1905.11946>)
//! from one variant table, as torchvision builds them: the B0 stage table
//! scaled by a width multiplier (channels rounded to multiples of 8) and a
//! depth multiplier (blocks rounded up), stochastic depth rising linearly to
//! 0.2 over the blocks, batch norm with ε = 1e-5.
//!
//! Parameter paths follow the structure (`stem`, `stages.S.J`, `head`,
//! `classifier`); [`EfficientNet::torch_remap`] maps torchvision's
//! `features.*` keys onto them.

use burn::config::Config;
use burn::module::Module;
use burn::nn::{Dropout, DropoutConfig, Linear, LinearConfig};
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::{Device, Tensor};

use super::BackboneFeatures;
use crate::blocks::{Activation, ConvNormAct, ConvNormActConfig, MbConv, MbConvConfig};
use crate::config::{ConfigError, ensure};

/// One stage of the B0 table: `(expand, kernel, stride, in, out, blocks)`.
type StageRow = (usize, usize, usize, usize, usize, usize);

/// The EfficientNet-B0 stage table (torchvision `_efficientnet_conf`).
pub const B0_STAGES: [StageRow; 7] = [
    (1, 3, 1, 32, 16, 1),
    (6, 3, 2, 16, 24, 2),
    (6, 5, 2, 24, 40, 2),
    (6, 3, 2, 40, 80, 3),
    (6, 5, 1, 80, 112, 3),
    (6, 5, 2, 112, 192, 4),
    (6, 3, 1, 192, 320, 1),
];

/// An EfficientNet variant.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum EfficientNetVariant {
    /// Width 1.0, depth 1.0, dropout 0.2, 224 px.
    B0,
    /// Width 1.0, depth 1.1, dropout 0.2, 240 px.
    B1,
    /// Width 1.1, depth 1.2, dropout 0.3, 260 px.
    B2,
    /// Width 1.2, depth 1.4, dropout 0.3, 300 px.
    B3,
    /// Width 1.4, depth 1.8, dropout 0.4, 380 px.
    B4,
}

impl EfficientNetVariant {
    /// `(width multiplier, depth multiplier, classifier dropout)`.
    pub fn scaling(self) -> (f64, f64, f64) {
        match self {
            EfficientNetVariant::B0 => (1.0, 1.0, 0.2),
            EfficientNetVariant::B1 => (1.0, 1.1, 0.2),
            EfficientNetVariant::B2 => (1.1, 1.2, 0.3),
            EfficientNetVariant::B3 => (1.2, 1.4, 0.3),
            EfficientNetVariant::B4 => (1.4, 1.8, 0.4),
        }
    }
}

/// torchvision's `_make_divisible(v, 8)`: nearest multiple of 8, at least 8,
/// never more than 10 % below `v`.
fn make_divisible(v: f64) -> usize {
    let d = 8.0;
    let mut n = (((v + d / 2.0) / d).floor() * d).max(d);
    if n < 0.9 * v {
        n += d;
    }
    n as usize
}

/// Configuration of [`EfficientNet`].
#[derive(Config, Debug)]
pub struct EfficientNetConfig {
    /// Variant.
    pub variant: EfficientNetVariant,
    /// Input channels.
    #[config(default = 3)]
    pub in_channels: usize,
    /// Final stochastic-depth probability. \[EXT\] torchvision 0.2.
    #[config(default = 0.2)]
    pub stochastic_depth: f64,
    /// Classifier outputs; `None` builds the headless backbone (no 1×1 head
    /// convolution, no classifier).
    #[config(default = "None")]
    pub num_classes: Option<usize>,
}

/// One scaled stage.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StageSpec {
    /// Expansion ratio.
    pub expand: usize,
    /// Depthwise kernel.
    pub kernel: usize,
    /// Stride of the first block.
    pub stride: usize,
    /// Input channels.
    pub in_channels: usize,
    /// Output channels.
    pub out_channels: usize,
    /// Blocks.
    pub blocks: usize,
}

impl EfficientNetConfig {
    /// # Errors
    /// On zero input channels or classes, or a stochastic depth outside `[0, 1)`.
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
            (0.0..1.0).contains(&self.stochastic_depth),
            "stochastic_depth",
            "stochastic_depth must be in [0, 1)",
        )?;
        Ok(())
    }

    /// The seven stages after width and depth scaling.
    pub fn stages(&self) -> Vec<StageSpec> {
        let (w, d, _) = self.variant.scaling();
        B0_STAGES
            .iter()
            .map(|&(expand, kernel, stride, cin, cout, n)| StageSpec {
                expand,
                kernel,
                stride,
                in_channels: make_divisible(cin as f64 * w),
                out_channels: make_divisible(cout as f64 * w),
                blocks: (n as f64 * d).ceil() as usize,
            })
            .collect()
    }

    /// Stem output channels.
    pub fn stem_channels(&self) -> usize {
        make_divisible(32.0 * self.variant.scaling().0)
    }

    /// Channels of the 1×1 head convolution (4 × the last stage).
    pub fn head_channels(&self) -> usize {
        4 * self.stages()[6].out_channels
    }

    /// Channels of the named features `[c1, c2, c3, c4, c5]`.
    pub fn feature_channels(&self) -> [usize; 5] {
        let s = self.stages();
        [
            s[0].out_channels,
            s[1].out_channels,
            s[2].out_channels,
            s[4].out_channels,
            s[6].out_channels,
        ]
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> EfficientNet {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("EfficientNet"));
        let stages_spec = self.stages();
        let stem = ConvNormActConfig::new(self.in_channels, self.stem_channels())
            .with_stride(2)
            .with_activation(Activation::Silu)
            .init(device);
        let total: usize = stages_spec.iter().map(|s| s.blocks).sum();
        let mut id = 0;
        let stages = stages_spec
            .iter()
            .map(|s| {
                (0..s.blocks)
                    .map(|j| {
                        let p = self.stochastic_depth * id as f64 / total as f64;
                        id += 1;
                        let (cin, stride) = if j == 0 {
                            (s.in_channels, s.stride)
                        } else {
                            (s.out_channels, 1)
                        };
                        MbConvConfig::new(cin, s.out_channels)
                            .with_expand_ratio(s.expand)
                            .with_kernel_size(s.kernel)
                            .with_stride(stride)
                            .with_drop_path(p)
                            .init(device)
                    })
                    .collect()
            })
            .collect();
        let (head, dropout, classifier) = match self.num_classes {
            Some(n) => {
                let head_c = self.head_channels();
                (
                    Some(
                        ConvNormActConfig::new(stages_spec[6].out_channels, head_c)
                            .with_kernel_size(1)
                            .with_activation(Activation::Silu)
                            .init(device),
                    ),
                    Some(DropoutConfig::new(self.variant.scaling().2).init()),
                    Some(LinearConfig::new(head_c, n).init(device)),
                )
            }
            None => (None, None, None),
        };
        EfficientNet {
            stem,
            stages,
            head,
            dropout,
            classifier,
        }
    }
}

/// EfficientNet backbone with an optional head and classifier.
#[derive(Module, Debug)]
pub struct EfficientNet {
    /// 3×3 stride-2 stem (torch `features.0`).
    pub stem: ConvNormAct,
    /// Seven MBConv stages (torch `features.1` … `features.7`).
    pub stages: Vec<Vec<MbConv>>,
    /// 1×1 head convolution (torch `features.8`), with the classifier only.
    pub head: Option<ConvNormAct>,
    /// Classifier dropout (torch `classifier.0`).
    pub dropout: Option<Dropout>,
    /// Classifier (torch `classifier.1`).
    pub classifier: Option<Linear>,
}

impl EfficientNet {
    /// # Shapes
    /// - input `[B, C_in, H, W]`
    /// - output: [`BackboneFeatures`] — stages 1, 2, 3, 5 and 7 at strides
    ///   2, 4, 8, 16, 32 (EfficientDet's P2–P5 are `c2`–`c5`), channels
    ///   [`EfficientNetConfig::feature_channels`], spatial `⌈H/s⌉`
    pub fn forward(&self, x: Tensor<4>) -> BackboneFeatures {
        let mut h = self.stem.forward(x);
        let mut outs = Vec::with_capacity(7);
        for stage in &self.stages {
            h = stage.iter().fold(h, |h, b| b.forward(h));
            outs.push(h.clone());
        }
        BackboneFeatures {
            c1: outs[0].clone(),
            c2: outs[1].clone(),
            c3: outs[2].clone(),
            c4: outs[4].clone(),
            c5: outs[6].clone(),
        }
    }

    /// ImageNet logits, `None` for a headless backbone.
    ///
    /// # Shapes
    /// - input `[B, C_in, H, W]`, output `[B, num_classes]`
    pub fn classify(&self, x: Tensor<4>) -> Option<Tensor<2>> {
        let (head, fc) = (self.head.as_ref()?, self.classifier.as_ref()?);
        let h = head.forward(self.forward(x).c5);
        let [b, c, _, _] = h.dims();
        let pooled = adaptive_avg_pool2d(h, [1, 1]).reshape([b, c]);
        let pooled = match &self.dropout {
            Some(d) => d.forward(pooled),
            None => pooled,
        };
        Some(fc.forward(pooled))
    }

    /// The remap from torchvision keys to this module's paths
    /// (regex → replacement), derived from the stage table: torch numbers the
    /// MBConv parts `block.0 … block.3` (`block.0 … block.2` without the
    /// expansion) and the parts of a `Conv2dNormActivation` `0`/`1`.
    pub fn torch_remap() -> Vec<(String, String)> {
        let mut m: Vec<(String, String)> = vec![
            (r"^features\.0\.0\.".into(), "stem.conv.".into()),
            (r"^features\.0\.1\.".into(), "stem.bn.".into()),
            (r"^features\.8\.0\.".into(), "head.conv.".into()),
            (r"^features\.8\.1\.".into(), "head.bn.".into()),
            (r"^classifier\.1\.".into(), "classifier.".into()),
        ];
        for (s, row) in B0_STAGES.iter().enumerate() {
            let parts: &[&str] = if row.0 == 1 {
                &["depthwise", "se", "project"]
            } else {
                &["expand", "depthwise", "se", "project"]
            };
            for (k, part) in parts.iter().enumerate() {
                let from = format!(r"^features\.{}\.(\d+)\.block\.{k}\.", s + 1);
                if *part == "se" {
                    m.push((from, format!("stages.{s}.$1.se.")));
                } else {
                    m.push((format!("{from}0\\."), format!("stages.{s}.$1.{part}.conv.")));
                    m.push((format!("{from}1\\."), format!("stages.{s}.$1.{part}.bn.")));
                }
            }
        }
        m
    }
}
