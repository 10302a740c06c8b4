//! The RGB-D pose network of the UAV vision system
//! (the UAV-system paper): DenseFusion (Wang et al., CVPR 2019,
//! <https://arxiv.org/abs/1901.04780>; reference `lib/network.py` and
//! `lib/pspnet.py` at
//! <https://github.com/j96w/DenseFusion/blob/cb3de3f/lib/network.py>) with
//! the paper's stronger colour stream.
//!
//! - [`ColorStream`]: a dilated ResNet-18 (output stride 8) with a pyramid
//!   pooling module; in the paper's variant the outputs of `layer2`, `layer3`,
//!   `layer4` and the PPM each pass a refinement residual block and are
//!   concatenated ("the features from different scales are then fused",
//!   \[PAPER\]); three upsampling stages decode a per-pixel colour embedding
//!   at the crop's resolution. [`ColorStreamVariant::PlainDenseFusion`] is
//!   DenseFusion's structure (PPM only, the paper's baseline) on posekit's
//!   blocks; [`ColorStreamVariant::Released`]
//!   ([`DenseFusionArch::released`]) is DenseFusion's released network
//!   layer for layer, into which its authors' checkpoints load as they are
//!   (`TorchWeights` on [`DenseFusionPoseNet`] and [`PoseRefineNet`]).
//! - [`DenseFusionPoseNet`]: the embeddings of `N` chosen pixels, fused per
//!   point with their 3D points ([`DenseFusionFeat`](posekit_nn::blocks::DenseFusionFeat), 1408 channels), three
//!   1×1 heads per object class (quaternion, translation offset,
//!   confidence), the object's slice gathered for the whole batch.
//! - [`PoseRefineNet`]: DenseFusion's iterative refiner, one pose correction
//!   per sample from the cloud expressed in the current estimate's frame and
//!   the detached embeddings; [`PoseRefineNet::refine`] runs the iterations.
//! - [`best_hypotheses`]: the pose of the most confident point (decoding
//!   outside `forward`).
//!
//! Conventions (docs/conventions.md): quaternions `[w, x, y, z]`, points and
//! translations in metres in the camera frame, a pose maps object to camera
//! coordinates (`p_cam = R p_obj + t`).
//!
//! **NOTE** (the `RrbFusion` and `PlainDenseFusion` streams; `Released`
//! follows DenseFusion in each):
//! - The backbone is torchvision's ResNet-18 with batch norm (so its
//!   ImageNet weights load); DenseFusion's PSPNet ResNet-18 has no batch norm.
//! - The PPM is PSPNet's own form ([`Ppm`](posekit_nn::blocks::Ppm): branches of `in/4` channels with
//!   batch norm, a 3×3 fusion); DenseFusion's branches keep 512 channels and
//!   fuse with a 1×1 convolution.
//! - The last upsampling stage resizes to the input's exact size, so crops
//!   need not be multiples of 8 (DenseFusion upsamples ×2 three times).
//! - The global point feature is a mean over the points, not
//!   `AvgPool1d(num_points)`: any point count works.

mod arch;
mod model;

/// The parts DenseFusion shares with the three-stream pose network.
pub use crate::dense_pose::{
    BestHypotheses, ColorStream, ColorStreamConfig, ColorStreamVariant, DenseFusionPoseNet,
    DenseFusionPoseNetConfig, DensePoseInput, DensePoseModel, PoseBatch, PoseNetOutput,
    PoseRefineNet, PoseRefineNetConfig, PoseRefineOutput, PspUpsample, best_hypotheses,
    gather_pixels, object_indices,
};
pub use arch::DenseFusionArch;
pub use model::DenseFusion;

#[cfg(test)]
mod tests;
