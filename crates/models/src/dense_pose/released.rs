//! DenseFusion's released colour network, layer for layer, so that the
//! checkpoints its authors published load as they are: the ResNet-18 of
//! its `extractors` module (no batch norm; `layer3` and `layer4` keep
//! stride 1 and dilate their second block by 2 and 4) and its PSP module
//! (1×1 convolutions without bias on `layer4`'s width per bin, upsampled
//! bilinearly and concatenated before `layer4` itself, then a 1×1
//! bottleneck with bias and a ReLU). The stream's upsamplings double the
//! size with aligned corners, as its `PSPUpsample` does. DenseFusion: Wang
//! et al., "DenseFusion: 6D Object Pose Estimation by Iterative Dense
//! Fusion", CVPR 2019, <https://arxiv.org/abs/1901.04780>.

use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::module::adaptive_avg_pool2d;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{Device, Tensor};
use posekit_nn::blocks::{ResizeMode, resize};
use posekit_nn::conv::{Conv2d, Conv2dConfig, resnet_conv};
use posekit_nn::ops::max_pool2d;

/// The bins of the PSP module.
pub const RELEASED_BINS: [usize; 4] = [1, 2, 3, 6];

/// A basic block without batch norm.
#[derive(Module, Debug)]
pub struct ReleasedBlock {
    /// 3×3, the block's stride and dilation.
    pub conv1: Conv2d,
    /// 3×3, the block's dilation.
    pub conv2: Conv2d,
    /// The 1×1 shortcut where the width or the stride changes (DenseFusion:
    /// `downsample.0`).
    pub downsample: Option<Conv2d>,
}

impl ReleasedBlock {
    fn new(cin: usize, planes: usize, stride: usize, dilation: usize, device: &Device) -> Self {
        Self {
            conv1: resnet_conv(cin, planes, 3, stride, dilation, device),
            conv2: resnet_conv(planes, planes, 3, 1, dilation, device),
            downsample: (stride != 1 || cin != planes)
                .then(|| resnet_conv(cin, planes, 1, stride, 1, device)),
        }
    }

    fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let shortcut = match &self.downsample {
            Some(d) => d.forward(x.clone()),
            None => x.clone(),
        };
        let h = self.conv2.forward(relu(self.conv1.forward(x)));
        relu(h + shortcut)
    }
}

/// DenseFusion's ResNet-18 (output stride 8).
#[derive(Module, Debug)]
pub struct ReleasedResNet {
    /// 7×7, stride 2.
    pub conv1: Conv2d,
    /// 64 wide.
    pub layer1: Vec<ReleasedBlock>,
    /// 128 wide, stride 2.
    pub layer2: Vec<ReleasedBlock>,
    /// 256 wide, the second block dilated by 2.
    pub layer3: Vec<ReleasedBlock>,
    /// 512 wide, the second block dilated by 4.
    pub layer4: Vec<ReleasedBlock>,
}

impl ReleasedResNet {
    /// Builds the backbone for `in_channels` input channels.
    pub fn new(in_channels: usize, device: &Device) -> Self {
        let stage = |cin: usize, planes: usize, stride: usize, dilation: usize| {
            // DenseFusion's `_make_layer` passes the dilation to the blocks
            // after the first only.
            vec![
                ReleasedBlock::new(cin, planes, stride, 1, device),
                ReleasedBlock::new(planes, planes, 1, dilation, device),
            ]
        };
        Self {
            conv1: resnet_conv(in_channels, 64, 7, 2, 1, device),
            layer1: stage(64, 64, 1, 1),
            layer2: stage(64, 128, 2, 1),
            layer3: stage(128, 256, 1, 2),
            layer4: stage(256, 512, 1, 4),
        }
    }

    /// `layer4`'s features.
    ///
    /// # Shapes
    /// - input `[B, in_channels, H, W]`, output `[B, 512, ⌈H/8⌉, ⌈W/8⌉]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let x = relu(self.conv1.forward(x));
        let x = max_pool2d(
            x,
            MaxPoolOptions::new([3, 3])
                .with_stride([2, 2])
                .with_padding([1, 1]),
        );
        [&self.layer1, &self.layer2, &self.layer3, &self.layer4]
            .into_iter()
            .flatten()
            .fold(x, |x, block| block.forward(x))
    }
}

/// DenseFusion's PSP module.
#[derive(Module, Debug)]
pub struct ReleasedPsp {
    /// One 1×1 convolution without bias per bin, `layer4`'s width to itself
    /// (DenseFusion: `stages.i.1`, after the adaptive pooling).
    pub stages: Vec<Conv2d>,
    /// 1×1 with bias, the five maps' channels to the output's.
    pub bottleneck: Conv2d,
}

impl ReleasedPsp {
    /// Builds the module on `channels` input channels with `out` outputs.
    pub fn new(channels: usize, out: usize, device: &Device) -> Self {
        Self {
            stages: RELEASED_BINS
                .iter()
                .map(|_| {
                    Conv2dConfig::new([channels, channels], [1, 1])
                        .with_bias(false)
                        .init(device)
                })
                .collect(),
            bottleneck: Conv2dConfig::new([channels * (RELEASED_BINS.len() + 1), out], [1, 1])
                .init(device),
        }
    }

    /// # Shapes
    /// - input `[B, C, h, w]`, output `[B, out, h, w]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let [_, _, h, w] = x.dims();
        let mut maps: Vec<Tensor<4>> = self
            .stages
            .iter()
            .zip(RELEASED_BINS)
            .map(|(stage, bin)| {
                let pooled = stage.forward(adaptive_avg_pool2d(x.clone(), [bin, bin]));
                resize(pooled, [h, w], ResizeMode::Bilinear)
            })
            .collect();
        maps.push(x);
        relu(self.bottleneck.forward(Tensor::cat(maps, 1)))
    }
}

/// DenseFusion's released backbone and PSP module, as its `PSPNet` holds
/// them (`feats`, `psp`).
#[derive(Module, Debug)]
pub struct ReleasedTrunk {
    /// The ResNet-18.
    pub feats: ReleasedResNet,
    /// The PSP module over `layer4`.
    pub psp: ReleasedPsp,
}

/// The keys of DenseFusion's released estimator checkpoints
/// (`pose_model_*.pth`: `PoseNet.state_dict()`) on
/// [`DenseFusionPoseNet`](super::DenseFusionPoseNet)'s paths with the
/// [`ColorStreamVariant::Released`](super::ColorStreamVariant::Released)
/// stream. The PSPNet sits under `cnn.model.module` (DataParallel; without
/// it, `cnn.model`); its classifier, which its forward pass never runs,
/// is listed as unused in the load report.
pub fn released_estimator_remap() -> Vec<(String, String)> {
    let psp = r"^cnn\.model\.(?:module\.)?";
    vec![
        (format!(r"{psp}feats\."), "cnn.released.feats.".into()),
        (
            format!(r"{psp}psp\.stages\.(\d+)\.1\."),
            "cnn.released.psp.stages.$1.".into(),
        ),
        (
            format!(r"{psp}psp\.bottleneck\."),
            "cnn.released.psp.bottleneck.".into(),
        ),
        (
            format!(r"{psp}up_(\d)\.conv\.1\."),
            "cnn.up_$1.conv.".into(),
        ),
        (
            format!(r"{psp}up_(\d)\.conv\.2\.weight$"),
            "cnn.up_$1.prelu.alpha".into(),
        ),
        (format!(r"{psp}final\.0\."), "cnn.final_conv.".into()),
        // DenseFusion's shortcut is `Sequential(conv1x1)`.
        (r"\.downsample\.0\.".into(), ".downsample.".into()),
    ]
}
