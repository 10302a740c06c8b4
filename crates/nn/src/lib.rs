//! # posekit-nn
//!
//! Network building blocks, backbones and losses shared by posekit's models,
//! on burn 0.22's backend-erased API. Library code never names a backend;
//! tests run on `flex` ([`testing::test_device`]).
//!
//! - [`blocks`]: [`blocks::ConvNormAct`], pyramid pooling ([`blocks::Ppm`]),
//!   the refinement residual block ([`blocks::Rrb`]), [`blocks::Cbam`],
//!   [`blocks::SqueezeExcitation`], [`blocks::MbConv`], one BiFPN layer
//!   ([`blocks::BiFpnLayer`]), DenseFusion's dense-fusion block
//!   ([`blocks::DenseFusionFeat`]), max pooling with indices / max-unpooling,
//!   the three-stream net's cross-modal and cross-layer modules, resizing and
//!   decoder stages ([`blocks::DecoderStage`]).
//! - [`backbones`]: VGG11–19 and the SSD300 base, ResNet-18/34/50/101 with
//!   dilation, pre-activation ResNet-50 v2, EfficientNet-B0…B4.
//! - [`conv`]: the `Conv2d` / `Conv1d` layers every network here uses
//!   (burn-nn's fields and records), computed by [`ops::conv2d`]: posekit's
//!   own convolution kernels and backward step on flex, burn's convolution
//!   elsewhere.
//! - [`weights`]: loading torchvision/timm checkpoints (`.safetensors`,
//!   `.pth`) with a report of missing and unused keys.
//! - [`losses`]: the pose, segmentation, voting and detection losses.
//!
//! Each module has a config with `validate() -> Result<(), ConfigError>`
//! (the [`config`] convention: `init` panics with the module's name and the
//! reason), a `# Shapes` section, and tests with hand-computed values.
#![warn(missing_docs)]

pub mod alloc;
pub mod backbones;
pub mod blocks;
pub mod config;
pub mod conv;
pub mod losses;
pub mod ops;
pub mod testing;
pub mod weights;

pub use config::ConfigError;
