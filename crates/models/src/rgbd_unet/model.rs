//! The U-Net: its configs, modules and `forward`.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};
use posekit_nn::ConfigError;
use posekit_nn::blocks::{
    ConvNormAct, ConvNormActConfig, DecoderStage, DecoderStageConfig, Ppm, PpmConfig, ResizeMode,
    Rrb, RrbConfig, Upsampling,
};
use posekit_nn::conv::{Conv2d, Conv2dConfig};
use posekit_nn::ops::max_pool2d;

/// Where the fused colour ‖ depth features of a stage go.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum BranchFusion {
    /// Only into the skip connection; each branch's next stage reads its own
    /// pooled features. posekit's suggested reading.
    SkipOnly,
    /// Also into the next stage of both branches (each reads the pooled
    /// colour ‖ depth features): "to reinforce the expressiveness of the
    /// features" read as a shared stream.
    Shared,
}

/// Configuration of [`RgbdUnet`].
#[derive(Config, Debug)]
pub struct RgbdUnetConfig {
    /// Classes `C`, background included (class 0). \[VAGUE\]: the paper's
    /// SIAT set presumably has 10 objects + background.
    pub num_classes: usize,
    /// Widths of the encoder stages (each one max-pooling). \[VAGUE\]; spec:
    /// U-Net's 64/128/256/512, four stages. The decoder mirrors them.
    #[config(default = "vec![64, 128, 256, 512]")]
    pub widths: Vec<usize>,
    /// Width of the bottleneck convolutions and of the PPM output.
    /// \[VAGUE\]; U-Net's 1024 \[EXT\].
    #[config(default = 1024)]
    pub bottleneck_width: usize,
    /// Input channels of the colour branch.
    #[config(default = 3)]
    pub color_channels: usize,
    /// Input channels of the geometry branch. \[VAGUE\]: the paper's depth
    /// encoding is not given; posekit feeds one normalised depth channel.
    #[config(default = 1)]
    pub depth_channels: usize,
    /// Use the geometry branch; `false` is the colour-only ablation.
    #[config(default = true)]
    pub depth_branch: bool,
    /// Where the fused features go. \[VAGUE\]; spec: [`BranchFusion::SkipOnly`].
    #[config(default = "BranchFusion::SkipOnly")]
    pub fusion: BranchFusion,
    /// PPM bins at the bottleneck (empty: no PPM). \[BACKGROUND\] PSPNet: 1,
    /// 2, 3, 6.
    #[config(default = "vec![1, 2, 3, 6]")]
    pub ppm_bins: Vec<usize>,
    /// An RRB on every skip before the decoder's concatenation (`false`: the
    /// fused features as they are). \[VAGUE\] placement; spec: on each skip.
    #[config(default = true)]
    pub rrb: bool,
    /// Upsampling of the decoder. \[VAGUE\]; spec: bilinear ×2.
    #[config(default = "Upsampling::Interpolate { mode: ResizeMode::Bilinear }")]
    pub upsampling: Upsampling,
    /// Batch norm after every convolution. \[VAGUE\]; \[EXT\] on.
    #[config(default = true)]
    pub batch_norm: bool,
}

impl RgbdUnetConfig {
    /// Checks the configuration: the error names the field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.num_classes < 2 {
            return Err(ConfigError::new(
                "num_classes",
                format!(
                    "num_classes {} must be at least 2 (background + one class)",
                    self.num_classes
                ),
            ));
        }
        if self.widths.is_empty() || self.widths.len() > 8 {
            return Err(ConfigError::new(
                "widths",
                format!("widths needs 1 to 8 stages, got {}", self.widths.len()),
            ));
        }
        if !(self.widths.iter().all(|&w| w > 0) && self.bottleneck_width > 0) {
            return Err(ConfigError::new(
                "widths",
                "widths and bottleneck_width must be positive",
            ));
        }
        if self.color_channels == 0 || (self.depth_branch && self.depth_channels == 0) {
            return Err(ConfigError::new(
                "color_channels",
                "input channels must be positive",
            ));
        }
        if self.ppm_bins.contains(&0) {
            return Err(ConfigError::new("ppm_bins", "ppm_bins must be positive"));
        }
        if !self.ppm_bins.is_empty() && self.bottleneck_width < self.ppm_bins.len() {
            return Err(ConfigError::new(
                "bottleneck_width",
                format!(
                    "bottleneck_width {} must be at least the number of PPM bins ({})",
                    self.bottleneck_width,
                    self.ppm_bins.len()
                ),
            ));
        }
        if let Upsampling::Transposed { kernel } = self.upsampling
            && kernel != 2
            && kernel != 4
        {
            return Err(ConfigError::new(
                "upsampling",
                format!("transposed kernel must be 2 or 4, got {kernel}"),
            ));
        }
        Ok(())
    }

    /// Channels of the fused features of stage `i` (colour ‖ depth).
    fn fused_channels(&self, i: usize) -> usize {
        self.widths[i] * if self.depth_branch { 2 } else { 1 }
    }

    fn double_conv(&self, cin: usize, cout: usize, device: &Device) -> Vec<ConvNormAct> {
        vec![
            ConvNormActConfig::new(cin, cout)
                .with_norm(self.batch_norm)
                .init(device),
            ConvNormActConfig::new(cout, cout)
                .with_norm(self.batch_norm)
                .init(device),
        ]
    }

    fn branch(&self, in_channels: usize, device: &Device) -> Vec<EncoderStage> {
        let mut cin = in_channels;
        (0..self.widths.len())
            .map(|i| {
                let stage = EncoderStage {
                    convs: self.double_conv(cin, self.widths[i], device),
                };
                cin = match self.fusion {
                    BranchFusion::SkipOnly => self.widths[i],
                    BranchFusion::Shared => self.fused_channels(i),
                };
                stage
            })
            .collect()
    }

    /// Builds the network.
    ///
    /// # Panics
    /// When [`Self::validate`] fails.
    pub fn init(&self, device: &Device) -> RgbdUnet {
        self.validate().unwrap_or_else(|e| e.panic_in("RgbdUnet"));
        let n = self.widths.len();
        let last = self.fused_channels(n - 1);
        let bottleneck = self.double_conv(last, self.bottleneck_width, device);
        let ppm = (!self.ppm_bins.is_empty()).then(|| {
            PpmConfig::new(self.bottleneck_width, self.bottleneck_width)
                .with_bins(self.ppm_bins.clone())
                .init(device)
        });
        let rrbs = if self.rrb {
            (0..n)
                .map(|i| RrbConfig::new(self.fused_channels(i), self.widths[i]).init(device))
                .collect()
        } else {
            Vec::new()
        };
        let skip_channels = |i: usize| {
            if self.rrb {
                self.widths[i]
            } else {
                self.fused_channels(i)
            }
        };
        let mut cin = self.bottleneck_width;
        // Deepest stage first.
        let decoder = (0..n)
            .rev()
            .map(|i| {
                let stage = DecoderStageConfig::new(cin, skip_channels(i), self.widths[i])
                    .with_upsampling(self.upsampling)
                    .init(device);
                cin = self.widths[i];
                stage
            })
            .collect();
        let head = Conv2dConfig::new([self.widths[0], self.num_classes], [1, 1]).init(device);
        RgbdUnet {
            color: self.branch(self.color_channels, device),
            depth: self
                .depth_branch
                .then(|| self.branch(self.depth_channels, device)),
            bottleneck,
            ppm,
            rrbs,
            decoder,
            head,
            fusion: self.fusion,
        }
    }
}

/// One encoder stage: U-Net's double convolution.
#[derive(Module, Debug)]
pub struct EncoderStage {
    /// Two 3×3 Conv-BN-ReLU.
    pub convs: Vec<ConvNormAct>,
}

impl EncoderStage {
    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        self.convs.iter().fold(x, |x, c| c.forward(x))
    }
}

/// 2×2 max-pooling, stride 2, ceil mode.
fn pool(x: Tensor<4>) -> Tensor<4> {
    max_pool2d(x, MaxPoolOptions::new([2, 2]).with_ceil_mode(true))
}

/// The two-branch RGB-D segmentation U-Net. Built by
/// [`RgbdUnetConfig::init`].
///
/// # Shapes
/// - colour `[B, color_channels, H, W]`, depth `[B, depth_channels, H, W]`
///   (ignored without the depth branch), any `H, W ≥ 1`
/// - logits `[B, C, H, W]`
#[derive(Module, Debug)]
pub struct RgbdUnet {
    /// Colour encoder stages.
    pub color: Vec<EncoderStage>,
    /// Depth encoder stages (`None`: the colour-only ablation).
    pub depth: Option<Vec<EncoderStage>>,
    /// Bottleneck double convolution on the fused, pooled last stage.
    pub bottleneck: Vec<ConvNormAct>,
    /// Pyramid pooling after the bottleneck.
    pub ppm: Option<Ppm>,
    /// One RRB per skip, shallowest first (empty: no RRBs).
    pub rrbs: Vec<Rrb>,
    /// Decoder stages, deepest first.
    pub decoder: Vec<DecoderStage>,
    /// The 1×1 classifier.
    pub head: Conv2d,
    /// Where the fused features go.
    #[module(skip)]
    pub fusion: BranchFusion,
}

impl RgbdUnet {
    /// Per-pixel class logits.
    ///
    /// # Shapes
    /// - colour `[B, C_rgb, H, W]`, depth `[B, C_d, H, W]`
    /// - output `[B, num_classes, H, W]`
    pub fn forward(&self, color: Tensor<4>, depth: Tensor<4>) -> Tensor<4> {
        let mut skips = Vec::with_capacity(self.color.len());
        let mut c = color;
        let mut d = self.depth.as_ref().map(|_| depth);
        let mut fused_pool = None;
        for (i, stage) in self.color.iter().enumerate() {
            let fc = stage.forward(c);
            let fd = match (&self.depth, d) {
                (Some(stages), Some(x)) => Some(stages[i].forward(x)),
                _ => None,
            };
            let fused = match &fd {
                Some(fd) => Tensor::cat(vec![fc.clone(), fd.clone()], 1),
                None => fc.clone(),
            };
            let pooled = pool(fused.clone());
            skips.push(fused);
            (c, d) = match self.fusion {
                BranchFusion::SkipOnly => (pool(fc), fd.map(pool)),
                BranchFusion::Shared => (pooled.clone(), fd.map(|_| pooled.clone())),
            };
            fused_pool = Some(pooled);
        }
        let bottom = fused_pool.expect("RgbdUnetConfig::validate requires at least one stage");
        let mut x = self
            .bottleneck
            .iter()
            .fold(bottom, |x, conv| conv.forward(x));
        if let Some(ppm) = &self.ppm {
            x = ppm.forward(x);
        }
        for (stage, i) in self.decoder.iter().zip((0..skips.len()).rev()) {
            let skip = skips[i].clone();
            let skip = match self.rrbs.get(i) {
                Some(rrb) => rrb.forward(skip),
                None => skip,
            };
            x = stage.forward(x, Some(skip));
        }
        self.head.forward(x)
    }
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
