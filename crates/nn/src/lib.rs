//! # posekit-nn
//!
//! Network building blocks shared by posekit's models, on burn 0.22's
//! backend-erased API. Library code never names a backend; tests run on
//! `flex` ([`testing::test_device`]).
//!
//! Blocks ([`blocks`]): [`blocks::ConvNormAct`], pyramid pooling
//! ([`blocks::Ppm`]), the refinement residual block ([`blocks::Rrb`]),
//! [`blocks::Cbam`], [`blocks::SqueezeExcitation`], [`blocks::MbConv`], one
//! BiFPN layer ([`blocks::BiFpnLayer`]), DenseFusion's dense-fusion block
//! ([`blocks::DenseFusionFeat`]), and max pooling with indices /
//! max-unpooling ([`blocks::max_pool2d_indexed`], [`blocks::max_unpool2d`]).
//! Each has a config with validation (`assertions`, exact panic messages), a
//! `# Shapes` section, and tests with hand-computed values.
#![warn(missing_docs)]

pub mod blocks;
pub mod testing;
