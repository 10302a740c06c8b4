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
mod tests {
    use super::*;
    use burn::module::Param;
    use burn::tensor::TensorData;
    use posekit_nn::testing::{fill_conv, test_device};

    #[test]
    fn shapes_and_parameter_count() {
        let device = test_device();
        let net = RgbdClassifierConfig::new(5).init(&device);
        let out = net.forward(
            Tensor::zeros([2, 3, 64, 48], &device),
            Tensor::zeros([2, 1, 64, 48], &device),
        );
        assert_eq!(out.logits.dims(), [2, 5]);
        assert_eq!(out.fused.dims(), [2, 256]);
        // Convolutions (no bias with batch norm) + BN γ/β + the classifier:
        // colour 3·32·9 + 32·64·9 + 64·128·9 + 128·256·9 = 387_936,
        // depth 1·32·9 + … = 387_360, BN γ/β 2·(32+64+128+256)·2 = 1_920,
        // fc 256·5 + 5 = 1_285.
        assert_eq!(
            posekit_nn::weights::parameter_count(&net),
            387_936 + 387_360 + 1_920 + 1_285
        );
    }

    #[test]
    fn two_convolutions_per_stage() {
        let device = test_device();
        let net = RgbdClassifierConfig::new(3)
            .with_widths([4, 8, 8, 16])
            .with_convs_per_stage(2)
            .init(&device);
        assert_eq!(net.color.len(), 8);
        assert_eq!(net.depth.len(), 8);
        let out = net.forward(
            Tensor::zeros([1, 3, 32, 32], &device),
            Tensor::zeros([1, 1, 32, 32], &device),
        );
        assert_eq!(out.logits.dims(), [1, 3]);
        assert_eq!(out.fused.dims(), [1, 16]);
        // Per branch, stage by stage (c_in·w·9 + w·w·9, BN 2·2w):
        // colour 3·4·9 + 4·4·9 + 4·8·9 + 8·8·9 + 8·8·9 + 8·8·9 + 8·16·9 + 16·16·9,
        // depth the same with a 1-channel first convolution.
        let convs =
            |c0: usize| 9 * (c0 * 4 + 4 * 4 + 4 * 8 + 8 * 8 + 8 * 8 + 8 * 8 + 8 * 16 + 16 * 16);
        let bn = 2 * 2 * (4 + 4 + 8 + 8 + 8 + 8 + 16 + 16);
        assert_eq!(
            posekit_nn::weights::parameter_count(&net),
            convs(3) + convs(1) + bn + 16 * 3 + 3
        );
        // The default keeps posekit's one convolution per stage.
        assert_eq!(RgbdClassifierConfig::new(3).convs_per_stage, 1);
    }

    #[test]
    fn fusion_is_the_elementwise_product_of_the_branches() {
        // Without batch norm, constant weights make every stage's output a
        // known constant: a 3×3 "same" convolution of a constant image is
        // 9·c_in·w·x + b in the interior (the border sees zero padding, but
        // after global averaging only the mean matters, so compare with the
        // branches run on their own).
        let device = test_device();
        let mut net = RgbdClassifierConfig::new(2)
            .with_widths([2, 2, 2, 2])
            .with_batch_norm(false)
            .init(&device);
        for conv in net.color.iter_mut().chain(net.depth.iter_mut()) {
            fill_conv(&mut conv.conv, 0.1, 0.05);
        }
        net.fc.weight = Param::from_tensor(Tensor::from_data(
            TensorData::new(vec![1.0f32, 0.0, 0.0, 2.0], [2, 2]),
            &device,
        ));
        net.fc.bias = Some(Param::from_tensor(Tensor::zeros([2], &device)));
        let color = Tensor::<4>::ones([1, 3, 16, 16], &device);
        let depth = Tensor::<4>::ones([1, 1, 16, 16], &device).mul_scalar(0.5);
        let c = net.branch(&net.color, color.clone());
        let d = net.branch(&net.depth, depth.clone());
        let out = net.forward(color, depth);
        let expected: Vec<f32> = (c * d).into_data().try_into_vec().unwrap();
        let fused: Vec<f32> = out.fused.into_data().try_into_vec().unwrap();
        assert_eq!(fused, expected);
        // Both channels are equal (identical filters), and the logits are
        // [1·f, 2·f].
        let logits: Vec<f32> = out.logits.into_data().try_into_vec().unwrap();
        assert!(fused[0] > 0.0);
        assert!((logits[0] - fused[0]).abs() < 1e-6);
        assert!((logits[1] - 2.0 * fused[1]).abs() < 1e-6);
        // Interior check of the first stage: 16×16 input of ones, 3 input
        // channels → 9·3·0.1 + 0.05 = 2.75 before ReLU.
        let first = net.color[0].forward(Tensor::ones([1, 3, 16, 16], &device));
        let v: Vec<f32> = first.into_data().try_into_vec().unwrap();
        assert!((v[16 * 5 + 5] - 2.75).abs() < 1e-5);
    }

    #[test]
    fn predict_is_the_argmax() {
        let device = test_device();
        let net = RgbdClassifierConfig::new(4).init(&device);
        let color = Tensor::<4>::ones([3, 3, 16, 16], &device);
        let depth = Tensor::<4>::ones([3, 1, 16, 16], &device);
        let logits: Vec<f32> = net
            .forward(color.clone(), depth.clone())
            .logits
            .into_data()
            .try_into_vec()
            .unwrap();
        let predicted: Vec<i64> = net
            .predict(color, depth)
            .into_data()
            .convert::<i64>()
            .try_into_vec()
            .unwrap();
        for (row, &p) in logits.chunks(4).zip(&predicted) {
            let best = row
                .iter()
                .enumerate()
                .max_by(|a, b| a.1.total_cmp(b.1))
                .unwrap()
                .0;
            assert_eq!(p as usize, best);
        }
    }

    #[test]
    #[should_panic(expected = "RgbdClassifier: input_size must be at least 16 (four 2× poolings)")]
    fn rejects_tiny_inputs() {
        RgbdClassifierConfig::new(3)
            .with_input_size(8)
            .init(&test_device());
    }
}
