//! Building blocks shared by the networks.

pub mod attention;
pub mod bifpn;
pub mod conv_norm_act;
pub mod mbconv;
pub mod pointnet;
pub mod psp;
pub mod rrb;

pub use attention::{Cbam, CbamConfig, SqueezeExcitation, SqueezeExcitationConfig};
pub use bifpn::{BiFpnLayer, BiFpnLayerConfig, SeparableConv};
pub use conv_norm_act::{Activation, ConvNormAct, ConvNormActConfig};
pub use mbconv::{MbConv, MbConvConfig};
pub use pointnet::{DenseFusionFeat, DenseFusionFeatConfig, DenseFusionFeatOutput};
pub use psp::{Ppm, PpmConfig};
pub use rrb::{Rrb, RrbConfig};
