//! The three-stream RGB-D segmentation network of the hybrid CNN (the three-stream paper;
//!  the three-stream paper): RGB, depth and fused
//! encoder–decoder streams whose encoders exchange information through
//! cross-modal (CM) modules at every stage and are guided from low to high
//! levels by cross-layer (CL) modules, decoded by max-unpooling with the
//! encoders' pooling indices and additive skips, and merged by a final
//! convolution (Eq. 8).
//!
//! The paper has no layer table and no channel counts (its figures are
//! lost). This is posekit's reconstruction (§2.7), every guessed value a
//! config field:
//!
//! ```text
//! stage s of each stream: convs (3×3 Conv-BN-ReLU) ─ CL ─ CM ─ skipₛ ─ 2×2 max-pool (indices)
//!   RGB    [B,3,H,W]  ─ enc₀ʳ ─┐            Rₛ ← CLʳₛ(Rₛ₋₁, Rₛ);  Dₛ ← CLᵈₛ(Dₛ₋₁, Dₛ)
//!   depth  [B,1,H,W]  ─ enc₀ᵈ ─┤ CM₀        (Rₛ, Dₛ) ← CMₛ(Rₛ, Dₛ)
//!   fused  F₀ = fuse(R₀, D₀) ──┘            Fₛ = CLᶠₛ(Fₛ₋₁, encₛᶠ(pool Fₛ₋₁)) + Rₛ + Dₛ
//! decoder of each stream, deepest first: unpool(x, idxₛ) + skipₛ → convs → …
//! head: conv(R_dec ‖ D_dec ‖ F_dec) → C logits
//! ```
//!
//! - Encoder: DenseFusion's SegNet per stream (\[DF\] `vanilla_segmentation`
//!   widths 64/128/256/512/512 with 2/2/3/3/3 convolutions); every
//!   convolution 3×3, batch norm, ReLU; 2×2/2 max-pooling with indices.
//! - The fused stream starts at the first stage ("at the initial layer of
//!   the encoder, a fusion process", \[PAPER\]): `F₀` is a 1×1 Conv-BN-ReLU
//!   of `R₀ ‖ D₀` ([`InitialFusion::Concat1x1`]) or their sum. From then on
//!   it has its own stages, and by default also receives the guided RGB and
//!   depth features of each stage ([`FusedStreamInput::AddGuided`]; spec
//!   §2.7 option (b), \[GAP\]).
//!
//! **NOTE:** the paper's equations are garbled;
//! implemented are posekit's recommended readings:
//! - CM and CL (Eqs. 1–6) use a spatial gate (pooling along the channels);
//!   see [`posekit_nn::blocks::cross_modal`].
//! - Eq. (7) writes `⊕` (concatenation) and unpools the encoder map; the text
//!   says the decoder map is brought to the encoder's size and the two are
//!   added. Implemented: `unpool(F_DE, idx_EN) + F_EN`, then the stage's
//!   convolutions (each Conv-BN-ReLU, so the ReLU of Eq. 7 is there);
//!   [`SkipMerge::Concat`] is the concatenation reading.
//! - Eq. (8) puts a ReLU on the class logits; it is off by default
//!   ([`ThreeStreamSegConfig::output_relu`]) because a ReLU on logits stops
//!   the gradient of every negative logit.

mod model;

pub use model::{
    ConvBlock, FusedStreamInput, InitialFusion, SkipMerge, ThreeStreamSeg, ThreeStreamSegConfig,
};
