//! The centre-voting network of the centre-voting paper (the centre-voting paper
//! §2 and its decision table §11): EfficientDet with a BiFPN extended to
//! P2–P7 and an upsampling decoder back to full resolution, whose one
//! shared feature map gives, per pixel, the class, a unit direction to the
//! object's 2D centre, the centre's depth and a unit quaternion. The voting
//! that turns them into poses runs outside the network.
//!
//! ```text
//! RGB [B,3,H,W] ─ zero-pad to a multiple of 128 (§2.7)
//!   EfficientNet-Bφ ─ C2 (1/4), C3 (1/8), C4 (1/16), C5 (1/32)
//!   P2…P5 = 1×1 conv + BN (C2…C5 → W); P6 = maxpool₃ₛ₂(1×1 conv + BN (C5));
//!   P7 = maxpool₃ₛ₂(P6)
//!   BiFPN × D over P2–P7 (fast normalised fusion)
//!   every level → bilinear to P2 → concat (6·W)
//!   2 × [ConvTranspose(4×4, s2) + BN + swish]            → full resolution
//!   3 × [depthwise 3×3 → pointwise 1×1 → BN → swish]      → the shared map
//!   seg: 1×1 → K + 1 logits        1×1 (linear): centre directions 2K,
//!   depth K (CenterDepth: metres, standardised or log), quaternions 4K
//!   (normalised, w x y z)
//!   crop back to H×W
//! ```
//!
//! BiFPN width and repeats follow EfficientDet's variant table (D0: 64 × 3
//! … D4: 224 × 7) unless set; the paper's default is B4/D4 \[PAPER\], the
//! CPU runs use B0/D0.

pub mod decode;
mod model;
pub mod trained;

pub use decode::{CenterHostOutput, CenterInference, CenterInstance, estimate_instances};
pub use model::{
    CenterDepth, CenterHeadLayout, CenterVoting, CenterVotingConfig, CenterVotingOutput,
    SeparableSwish, efficientdet_bifpn,
};
pub use trained::{CenterInputConfig, Trained};
