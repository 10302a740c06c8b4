//! The three-stream segmentation network: its configs, modules and `forward`.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use posekit_nn::ConfigError;
use posekit_nn::blocks::conv_norm_act::conv_same;
use posekit_nn::blocks::{
    ConvNormAct, ConvNormActConfig, CrossLayer, CrossLayerConfig, CrossModal, CrossModalConfig,
    PooledWithIndices, SpatialGateConfig, max_pool2d_indexed, max_unpool2d,
};
use posekit_nn::conv::Conv2d;

/// How the fused stream begins at the first stage.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum InitialFusion {
    /// `relu(bn(conv_1×1(R₀ ‖ D₀)))`. \[SUGGEST\]
    Concat1x1,
    /// `R₀ + D₀`.
    Sum,
}

/// What the fused stream's later stages receive from the other two.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum FusedStreamInput {
    /// Nothing: after the first stage it runs on its own).
    Independent,
    /// The CM-guided RGB and depth features of each stage are added to its
    /// own).
    AddGuided,
}

/// How a decoder stage merges the unpooled map with the encoder's skip.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum SkipMerge {
    /// Element-wise sum (\[PAPER\] text of Eq. 7).
    Add,
    /// Channel concatenation (\[PAPER\] the `⊕` of Eq. 7); the stage's first
    /// convolution reads twice the width.
    Concat,
}

/// Configuration of [`ThreeStreamSeg`].
#[derive(Config, Debug)]
pub struct ThreeStreamSegConfig {
    /// Classes `C`, background included (class 0). \[DF\] 22 on YCB-Video.
    pub num_classes: usize,
    /// Width of each encoder stage (each ends in a 2×2 max-pooling).
    /// \[DF\] SegNet 64/128/256/512/512; \[GAP\] in the paper.
    #[config(default = "vec![64, 128, 256, 512, 512]")]
    pub widths: Vec<usize>,
    /// 3×3 convolutions per stage (the decoder mirrors them). \[DF\] SegNet
    /// 2/2/3/3/3.
    #[config(default = "vec![2, 2, 3, 3, 3]")]
    pub convs: Vec<usize>,
    /// Input channels of the RGB stream.
    #[config(default = 3)]
    pub color_channels: usize,
    /// Input channels of the depth stream. \[GAP\]: one normalised depth
    /// channel.
    #[config(default = 1)]
    pub depth_channels: usize,
    /// CM modules at every stage (`false`: the "without CM" ablation).
    /// \[PAPER\]
    #[config(default = true)]
    pub cross_modal: bool,
    /// CL modules between consecutive stages (`false`: the "without CL"
    /// ablation). \[PAPER\]
    #[config(default = true)]
    pub cross_layer: bool,
    /// The spatial gate of every CM and CL module. \[SUGGEST\] CBAM's 7×7
    /// spatial attention with a sigmoid.
    #[config(default = "SpatialGateConfig::new()")]
    pub gate: SpatialGateConfig,
    /// The first-stage fusion. \[GAP\]; spec: a 1×1 convolution.
    #[config(default = "InitialFusion::Concat1x1")]
    pub initial_fusion: InitialFusion,
    /// What the fused stream receives later. \[GAP\]; spec option (b).
    #[config(default = "FusedStreamInput::AddGuided")]
    pub fused_input: FusedStreamInput,
    /// The decoder's skip merge. \[P?\] Eq. 7; spec: addition.
    #[config(default = "SkipMerge::Add")]
    pub skip: SkipMerge,
    /// Kernel of the final convolution over the three decoders (Eq. 8).
    /// \[GAP\]; SegNet's classifier is 3×3 \[DF\].
    #[config(default = 3)]
    pub head_kernel: usize,
    /// The ReLU of Eq. 8 on the logits. \[PAPER\] on; posekit: off (see the
    /// module's note).
    #[config(default = false)]
    pub output_relu: bool,
}

impl ThreeStreamSegConfig {
    /// The configuration's problems, as one message (`Ok` when it builds).
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.num_classes < 2 {
            return Err(ConfigError::new(
                "num_classes",
                format!(
                    "num_classes {} (background + at least one object)",
                    self.num_classes
                ),
            ));
        }
        if self.widths.is_empty() || self.widths.contains(&0) {
            return Err(ConfigError::new(
                "widths",
                format!("widths {:?} must be non-empty and positive", self.widths),
            ));
        }
        if self.convs.len() != self.widths.len() || self.convs.contains(&0) {
            return Err(ConfigError::new(
                "convs",
                format!(
                    "convs {:?} needs one positive count per stage ({} stages)",
                    self.convs,
                    self.widths.len()
                ),
            ));
        }
        if self.color_channels == 0 || self.depth_channels == 0 {
            return Err(ConfigError::new(
                "color_channels",
                "input channels must be positive",
            ));
        }
        if self.head_kernel.is_multiple_of(2) {
            return Err(ConfigError::new(
                "head_kernel",
                format!("head_kernel {} must be odd", self.head_kernel),
            ));
        }
        Ok(())
    }

    /// The input side the network needs to be divisible by so that every
    /// pooling halves exactly: `2^stages`.
    pub fn size_multiple(&self) -> usize {
        1 << self.widths.len()
    }

    /// Builds the network.
    ///
    /// # Panics
    /// When [`Self::validate`] fails.
    pub fn init(&self, device: &Device) -> ThreeStreamSeg {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("ThreeStreamSeg"));
        let stages = self.widths.len();
        let encoder = |input: usize, skip_first: bool| -> Vec<ConvBlock> {
            (0..stages)
                .filter(|&s| !(skip_first && s == 0))
                .map(|s| {
                    let inp = if s == 0 { input } else { self.widths[s - 1] };
                    ConvBlock::new(inp, self.widths[s], self.widths[s], self.convs[s], device)
                })
                .collect()
        };
        let decoder = || -> Vec<ConvBlock> {
            (0..stages)
                .rev()
                .map(|s| {
                    let w = self.widths[s];
                    let inp = match self.skip {
                        SkipMerge::Add => w,
                        SkipMerge::Concat => 2 * w,
                    };
                    let out = if s == 0 { w } else { self.widths[s - 1] };
                    ConvBlock::new(inp, w, out, self.convs[s], device)
                })
                .collect()
        };
        let cl = || -> Vec<CrossLayer> {
            if !self.cross_layer {
                return Vec::new();
            }
            (1..stages)
                .map(|_| {
                    CrossLayerConfig::new()
                        .with_ratio(2)
                        .with_gate(self.gate.clone())
                        .init(device)
                })
                .collect()
        };
        let w0 = self.widths[0];
        ThreeStreamSeg {
            rgb_encoder: encoder(self.color_channels, false),
            depth_encoder: encoder(self.depth_channels, false),
            fused_encoder: encoder(0, true),
            fusion: (self.initial_fusion == InitialFusion::Concat1x1).then(|| {
                ConvNormActConfig::new(2 * w0, w0)
                    .with_kernel_size(1)
                    .init(device)
            }),
            cross_modal: if self.cross_modal {
                (0..stages)
                    .map(|_| {
                        CrossModalConfig::new()
                            .with_gate(self.gate.clone())
                            .init(device)
                    })
                    .collect()
            } else {
                Vec::new()
            },
            cross_layer_rgb: cl(),
            cross_layer_depth: cl(),
            cross_layer_fused: cl(),
            rgb_decoder: decoder(),
            depth_decoder: decoder(),
            fused_decoder: decoder(),
            head: conv_same(3 * w0, self.num_classes, self.head_kernel, device),
            add_guided: self.fused_input == FusedStreamInput::AddGuided,
            concat_skips: self.skip == SkipMerge::Concat,
            output_relu: self.output_relu,
        }
    }
}

/// Consecutive 3×3 Conv-BN-ReLU layers: `in → mid → … → mid → out`.
#[derive(Module, Debug)]
pub struct ConvBlock {
    /// The layers.
    pub layers: Vec<ConvNormAct>,
}

impl ConvBlock {
    fn new(input: usize, mid: usize, out: usize, count: usize, device: &Device) -> Self {
        let layers = (0..count)
            .map(|k| {
                let i = if k == 0 { input } else { mid };
                let o = if k + 1 == count { out } else { mid };
                ConvNormActConfig::new(i, o).init(device)
            })
            .collect();
        Self { layers }
    }

    /// # Shapes
    /// - `[B, in, H, W]` → `[B, out, H, W]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.layers.iter().fold(x, |x, l| l.forward(x))
    }
}

/// The three-stream CM/CL segmentation network. Built by
/// [`ThreeStreamSegConfig::init`].
#[derive(Module, Debug)]
pub struct ThreeStreamSeg {
    /// RGB encoder stages.
    pub rgb_encoder: Vec<ConvBlock>,
    /// Depth encoder stages.
    pub depth_encoder: Vec<ConvBlock>,
    /// Fused encoder stages `1..S` (stage 0 is the fusion).
    pub fused_encoder: Vec<ConvBlock>,
    /// The first-stage fusion convolution (`None`: a sum).
    pub fusion: Option<ConvNormAct>,
    /// CM module of each stage (empty: none).
    pub cross_modal: Vec<CrossModal>,
    /// CL modules of the RGB stream, stage `s ≥ 1` at `s − 1` (empty: none).
    pub cross_layer_rgb: Vec<CrossLayer>,
    /// CL modules of the depth stream.
    pub cross_layer_depth: Vec<CrossLayer>,
    /// CL modules of the fused stream.
    pub cross_layer_fused: Vec<CrossLayer>,
    /// RGB decoder stages, deepest first.
    pub rgb_decoder: Vec<ConvBlock>,
    /// Depth decoder stages, deepest first.
    pub depth_decoder: Vec<ConvBlock>,
    /// Fused decoder stages, deepest first.
    pub fused_decoder: Vec<ConvBlock>,
    /// The final convolution over the three decoders (Eq. 8).
    pub head: Conv2d,
    /// The fused stream adds the guided RGB and depth features.
    #[module(skip)]
    pub add_guided: bool,
    /// The decoder concatenates its skips instead of adding them.
    #[module(skip)]
    pub concat_skips: bool,
    /// ReLU on the logits.
    #[module(skip)]
    pub output_relu: bool,
}

impl ThreeStreamSeg {
    /// Encoder stages.
    pub fn stages(&self) -> usize {
        self.rgb_encoder.len()
    }

    /// Per-pixel class logits.
    ///
    /// # Shapes
    /// - rgb `[B, color_channels, H, W]`, depth `[B, depth_channels, H, W]`,
    ///   `H, W ≥ 2^stages` (any size works; sizes divisible by `2^stages`
    ///   lose no border row or column to the poolings)
    /// - output `[B, C, H, W]`
    ///
    /// # Panics
    /// When the two inputs differ in batch or size, or are smaller than
    /// `2^stages` (a caller's bug: the data pipeline sizes the inputs).
    pub fn forward(&self, rgb: Tensor<4>, depth: Tensor<4>) -> Tensor<4> {
        let [b, _, h, w] = rgb.dims();
        let [bd, _, hd, wd] = depth.dims();
        assert_eq!(
            [b, h, w],
            [bd, hd, wd],
            "ThreeStreamSeg: RGB and depth must share batch and size"
        );
        let stages = self.stages();
        assert!(
            h >= 1 << stages && w >= 1 << stages,
            "ThreeStreamSeg: {h}×{w} is smaller than 2^{stages}"
        );
        let (mut r, mut d) = (rgb, depth);
        let mut f: Option<Tensor<4>> = None;
        // Per stage and stream: skip, indices, size.
        let mut skips: Vec<[Tensor<4>; 3]> = Vec::with_capacity(stages);
        let mut pooled: Vec<[PooledWithIndices; 3]> = Vec::with_capacity(stages);
        for s in 0..stages {
            let mut rs = self.rgb_encoder[s].forward(r);
            let mut ds = self.depth_encoder[s].forward(d);
            let mut fs = f.map(|f| self.fused_encoder[s - 1].forward(f));
            // The previous stage's pre-pool outputs (its skips) are the CL
            // modules' low level.
            if let Some([pr, pd, pf]) = skips.last().cloned()
                && !self.cross_layer_rgb.is_empty()
            {
                rs = self.cross_layer_rgb[s - 1].forward(pr, rs);
                ds = self.cross_layer_depth[s - 1].forward(pd, ds);
                fs = fs.map(|fs| self.cross_layer_fused[s - 1].forward(pf, fs));
            }
            if let Some(cm) = self.cross_modal.get(s) {
                let o = cm.forward(rs, ds);
                (rs, ds) = (o.rgb, o.depth);
            }
            let fs = match fs {
                None => match &self.fusion {
                    Some(conv) => conv.forward(Tensor::cat(vec![rs.clone(), ds.clone()], 1)),
                    None => rs.clone() + ds.clone(),
                },
                Some(fs) if self.add_guided => fs + rs.clone() + ds.clone(),
                Some(fs) => fs,
            };
            let pool = |x: &Tensor<4>| max_pool2d_indexed(x.clone(), 2, 2);
            let p = [pool(&rs), pool(&ds), pool(&fs)];
            r = p[0].output.clone();
            d = p[1].output.clone();
            f = Some(p[2].output.clone());
            skips.push([rs, ds, fs]);
            pooled.push(p);
        }
        let decoders = [&self.rgb_decoder, &self.depth_decoder, &self.fused_decoder];
        let mut outs = Vec::with_capacity(3);
        for (stream, decoder) in decoders.into_iter().enumerate() {
            let mut x = pooled[stages - 1][stream].output.clone();
            for (k, block) in decoder.iter().enumerate() {
                let s = stages - 1 - k;
                let p = &pooled[s][stream];
                let up = max_unpool2d(x, p.indices.clone(), p.input_size);
                let skip = skips[s][stream].clone();
                let merged = if self.concat_skips {
                    Tensor::cat(vec![up, skip], 1)
                } else {
                    up + skip
                };
                x = block.forward(merged);
            }
            outs.push(x);
        }
        let logits = self.head.forward(Tensor::cat(outs, 1));
        if self.output_relu {
            relu(logits)
        } else {
            logits
        }
    }
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
