//! The classifier network: its config, module and `forward`.

use burn::config::Config;
use burn::module::Module;
use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d, MaxPool2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Int, Tensor};
use posekit_nn::ConfigError;
use posekit_nn::blocks::{ConvNormAct, ConvNormActConfig};
use posekit_nn::ops::max_pool2d;

/// Configuration of [`RgbdClassifier`].
#[derive(Config, Debug)]
pub struct RgbdClassifierConfig {
    /// Number of object classes `K`. \[VAGUE\]: the paper does not list its
    /// classes.
    pub num_classes: usize,
    /// Output channels of the four convolution stages of each branch.
    /// \[VAGUE\]; posekit takes 32/64/128/256. The last width is the size
    /// of the fused feature vector.
    #[config(default = "[32, 64, 128, 256]")]
    pub widths: [usize; 4],
    /// Input channels of the colour branch (RGB).
    #[config(default = 3)]
    pub color_channels: usize,
    /// Input channels of the depth branch (one depth map).
    #[config(default = 1)]
    pub depth_channels: usize,
    /// Batch norm after each convolution. \[VAGUE\]: the paper names
    /// convolution and max-pooling only; posekit's instantiation has no
    /// norm. posekit's default adds it (\[EXT\]: it makes training from
    /// scratch on small crops converge in a few epochs); `false` gives posekit's
    ///  plain Conv → ReLU → MaxPool.
    #[config(default = true)]
    pub batch_norm: bool,
    /// Crop side length the data pipeline feeds, pixels. \[VAGUE\] in the
    /// paper. The network itself accepts any size of at least 16 (four
    /// halvings); this field is what the training task resizes crops to.
    #[config(default = 64)]
    pub input_size: usize,
    /// 3×3 convolutions per stage, before its max-pooling. \[VAGUE\]: the
    /// paper shows one convolution and one pooling per stage; 2 is VGG's stage, which sees a few-pixel relief (a handle in
    /// front of a body) at every scale before pooling halves it. \[EXT\]
    #[config(default = 1)]
    pub convs_per_stage: usize,
}

impl RgbdClassifierConfig {
    /// Checks the configuration: classes, widths, input channels and
    /// convolutions per stage positive, an input size of at least 16.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.num_classes == 0 {
            return Err(ConfigError::new(
                "num_classes",
                "num_classes must be positive",
            ));
        }
        if self.widths.contains(&0) || self.convs_per_stage == 0 {
            return Err(ConfigError::new(
                "widths",
                format!(
                    "widths {:?} and convs_per_stage {} must all be at least 1",
                    self.widths, self.convs_per_stage
                ),
            ));
        }
        if self.color_channels == 0 || self.depth_channels == 0 {
            return Err(ConfigError::new(
                "color_channels",
                "input channels must be positive",
            ));
        }
        if self.input_size < 16 {
            return Err(ConfigError::new(
                "input_size",
                "input_size must be at least 16 (four 2× poolings)",
            ));
        }
        Ok(())
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> RgbdClassifier {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("RgbdClassifier"));
        let branch = |in_channels: usize| {
            let mut c = in_channels;
            self.widths
                .iter()
                .flat_map(|&w| std::iter::repeat_n(w, self.convs_per_stage))
                .map(|w| {
                    let conv = ConvNormActConfig::new(c, w)
                        .with_norm(self.batch_norm)
                        .init(device);
                    c = w;
                    conv
                })
                .collect::<Vec<_>>()
        };
        RgbdClassifier {
            color: branch(self.color_channels),
            depth: branch(self.depth_channels),
            pool: MaxPool2dConfig::new([2, 2]).with_strides([2, 2]).init(),
            global: AdaptiveAvgPool2dConfig::new([1, 1]).init(),
            fc: LinearConfig::new(self.widths[3], self.num_classes).init(device),
            convs_per_stage: self.convs_per_stage,
        }
    }
}

/// The two-branch RGB-D classifier. Built by [`RgbdClassifierConfig::init`].
///
/// # Shapes
/// - colour `[B, color_channels, H, W]`, depth `[B, depth_channels, H, W]`
///   with `H, W ≥ 16`
/// - logits `[B, K]`; fused features `[B, widths[3]]`
#[derive(Module, Debug)]
pub struct RgbdClassifier {
    /// Colour branch: the convolutions of four stages, stage by stage
    /// (`convs_per_stage` each).
    pub color: Vec<ConvNormAct>,
    /// Depth branch, laid out as the colour branch.
    pub depth: Vec<ConvNormAct>,
    /// 2×2 max-pooling after every stage (its settings; it runs through
    /// `posekit_nn::ops::max_pool2d`, posekit's kernel on flex).
    pub pool: MaxPool2d,
    /// Global average pooling of the last stage.
    pub global: AdaptiveAvgPool2d,
    /// The classifier over the fused vector.
    pub fc: Linear,
    /// Convolutions per stage: the max-pooling follows every
    /// `convs_per_stage`-th convolution.
    pub convs_per_stage: usize,
}

/// What [`RgbdClassifier::forward`] returns.
#[derive(Debug, Clone)]
pub struct RgbdClassifierOutput {
    /// Class scores before the softmax, `[B, K]`.
    pub logits: Tensor<2>,
    /// The element-wise product of the two branch vectors, `[B, widths[3]]`.
    pub fused: Tensor<2>,
}

impl RgbdClassifier {
    /// [`Self::pool`], through posekit's max pooling where its padding is
    /// `Valid` (as [`RgbdClassifierConfig::init`] builds it), else its own
    /// forward.
    fn pool_stage(&self, x: Tensor<4>) -> Tensor<4> {
        let p = &self.pool;
        if p.padding != PaddingConfig2d::Valid {
            return p.forward(x);
        }
        let options = MaxPoolOptions::new(p.kernel_size)
            .with_stride(p.stride)
            .with_dilation(p.dilation)
            .with_ceil_mode(p.ceil_mode);
        max_pool2d(x, options)
    }

    fn branch(&self, convs: &[ConvNormAct], mut x: Tensor<4>) -> Tensor<2> {
        for stage in convs.chunks(self.convs_per_stage.max(1)) {
            for conv in stage {
                x = conv.forward(x);
            }
            x = self.pool_stage(x);
        }
        let [b, c, _, _] = x.dims();
        self.global.forward(x).reshape([b, c])
    }

    /// Class scores of a batch of colour and depth crops.
    ///
    /// # Panics
    /// When the two inputs differ in batch size (a caller's bug).
    pub fn forward(&self, color: Tensor<4>, depth: Tensor<4>) -> RgbdClassifierOutput {
        assert_eq!(
            color.dims()[0],
            depth.dims()[0],
            "RgbdClassifier: colour and depth batches differ"
        );
        let fused = self.branch(&self.color, color) * self.branch(&self.depth, depth);
        RgbdClassifierOutput {
            logits: self.fc.forward(fused.clone()),
            fused,
        }
    }

    /// The most likely class of each sample, `[B]`.
    pub fn predict(&self, color: Tensor<4>, depth: Tensor<4>) -> Tensor<1, Int> {
        let logits = self.forward(color, depth).logits;
        let [b, _] = logits.dims();
        logits.argmax(1).reshape([b])
    }
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
