//! The two-branch RGB-D segmentation U-Net of the UAV vision system
//! (the UAV-system paper), with a pyramid pooling module at the
//! bottleneck and refinement residual blocks on the skips.
//!
//! \[PAPER\]: a U-Net-style encoder–decoder; two encoder branches, one for
//! colour and one for geometry (depth), whose max-pooling stages are
//! concatenated "at each downsampling stage"; a PPM (PSPNet) for context; RRBs
//! (DFN) "to refine the feature map" of each stage; a decoder of convolutions
//! and upsampling with skip fusion; per-pixel class logits trained with
//! cross-entropy.
//!
//! The paper has no layer table (its Figure 4 is missing). This is posekit's
//! suggested instantiation, every value a config field:
//!
//! ```text
//! colour [B,3,H,W] ─ enc₀ ─ f₀ᶜ ─ pool ─ enc₁ ─ f₁ᶜ ─ pool ─ … ─ f₃ᶜ ─ pool ─┐
//! depth  [B,1,H,W] ─ enc₀ ─ f₀ᵈ ─ pool ─ enc₁ ─ f₁ᵈ ─ pool ─ … ─ f₃ᵈ ─ pool ─┤ concat
//!                          skip₀ = RRB(f₀ᶜ ‖ f₀ᵈ) … skip₃ = RRB(f₃ᶜ ‖ f₃ᵈ)   │
//!                                                 bottleneck (2 convs) → PPM
//! decoder: ×2 bilinear, ‖ skip₃, 2 convs → … → ‖ skip₀, 2 convs → 1×1 → C logits
//! ```
//!
//! - `encᵢ`: two 3×3 Conv-BN-ReLU (U-Net's double convolution) of width
//!   `widths[i]`; `pool`: 2×2 max-pooling (ceil mode, so odd sizes keep their
//!   last row and column).
//! - The concatenated features of a stage are the features the pooling layer
//!   reads (U-Net's skip taps, at full resolution of the stage), fused colour
//!   ‖ depth. Each branch keeps its own stream ([`BranchFusion::SkipOnly`]),
//!   or both branches read the fused pool output ([`BranchFusion::Shared`]).
//! - Without the depth branch (`depth_branch = false`, the ablation) the
//!   skips and the bottleneck see the colour features alone.

mod model;

pub use model::{BranchFusion, EncoderStage, RgbdUnet, RgbdUnetConfig};
