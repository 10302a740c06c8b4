//! The CBAM pose stage of the hybrid three-stream network (the
//! three-stream paper): per object, the RGB crop goes through
//! a PSPNet-ResNet-18 ([`ColorStream`](crate::dense_pose::ColorStream)), the object's mask crop through a
//! second, one-channel PSPNet, the point cloud through DenseFusion's
//! PointNet; CBAM recalibrates the three feature sets, they are fused per
//! point, and DenseFusion's heads regress a quaternion, a translation offset
//! and a confidence per point. DenseFusion's refiner ([`PoseRefineNet`](crate::dense_pose::PoseRefineNet))
//! corrects the chosen pose.
//!
//! ```text
//! RGB crop  [B,3,S,S] ─ PSPNet ─ CBAM ─ gather(choose) ─ e [B,E,N] ─┐
//! points    [B,N,3] ──────── conv1 ─ PointCBAM ──────────────────────┤ DenseFusionFeat → [B,1408,N]
//! mask crop [B,1,S,S] ─ PSPNet₁ ─ CBAM ─ gather(choose) ─ m [B,E,N] ─┴ ‖ m → 1×1 conv → [B,1408,N]
//!   → r, t, c heads (four 1×1 layers each) → class slice
//! ```
//!
//! - \[PAPER\] the three feature extractors, CBAM "on these three sets of
//!   features", concatenation and convolutions to fuse them, two heads of
//!   four convolutions for translation and rotation, DenseFusion's refiner.
//! - \[DF\]/\[MF\] the sizes: DenseFusion's stream, fusion and heads; the mask
//!   features join the fused per-point features as in MaskedFusion,
//!   `1408 + E → 1408` by a 1×1 convolution and a ReLU.
//! - \[SUGGEST\] CBAM on the 2-D RGB and mask embeddings before
//!   the pixels are gathered; on the points, CBAM's 1-D analogue
//!   ([`PointCbam`](posekit_nn::blocks::PointCbam)) on the first-depth geometry features
//!   ([`PointAttentionAt::Geometry`]) or on the fused per-point features
//!   ([`PointAttentionAt::Fused`]).
//!
//! **NOTE:** the paper never mentions a confidence head, but adopts
//! DenseFusion's loss, which needs one, and picks the final pose "based on
//! confidence levels": the head is there. The refiner is
//! DenseFusion's, unchanged, fed the (recalibrated) RGB embeddings.

mod arch;
mod model;

pub use arch::ThreeStreamPoseArch;
pub use model::{
    CbamPoseNet, CbamPoseNetConfig, PointAttentionAt, ThreeStreamPose, ThreeStreamPoseConfig,
};
