//! The architecture section of a DenseFusion run: the fields of the
//! estimator's and the refiner's configs that a run sets (the object count
//! comes from the dataset).

use burn::tensor::Device;
use posekit_nn::blocks::DenseFusionFeatConfig;
use serde::{Deserialize, Serialize};

use super::{
    ColorStreamConfig, ColorStreamVariant, DenseFusion, DenseFusionPoseNetConfig,
    PoseRefineNetConfig,
};
use crate::dense_pose::DensePoseArch;
use posekit_nn::ConfigError;

/// The architecture fields of the estimator's and the refiner's configs
/// that a run sets (the object count comes from the dataset).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DenseFusionArch {
    /// The colour stream (variant, widths, dropout).
    pub color: ColorStreamConfig,
    /// The estimator's per-point fusion.
    pub fusion: DenseFusionFeatConfig,
    /// Hidden widths of the estimator's heads. \[DF\] 640, 256, 128.
    pub head_widths: [usize; 3],
    /// The refiner's features.
    pub refiner_feat: DenseFusionFeatConfig,
    /// Hidden widths of the refiner's heads. \[DF\] 512, 128.
    pub refiner_head_widths: [usize; 2],
    /// The estimator's geometry input: `None` (DenseFusion) the points in
    /// camera-frame metres, `Some(s)` centred on their mean and divided by
    /// `s` metres (`DenseFusionPoseNetConfig::centred_point_scale_m`).
    /// \[DF\] none; \[EXT\]
    pub centred_point_scale_m: Option<f64>,
    /// The refiner's point and translation unit, metres
    /// (`PoseRefineNetConfig::point_scale_m`; `None`: metres, DenseFusion).
    /// \[DF\] none; \[EXT\]
    pub refiner_point_scale_m: Option<f64>,
}

impl Default for DenseFusionArch {
    fn default() -> Self {
        Self {
            color: ColorStreamConfig::new(),
            fusion: DenseFusionFeatConfig::new(),
            head_widths: [640, 256, 128],
            refiner_feat: DenseFusionFeatConfig::new(),
            refiner_head_widths: [512, 128],
            centred_point_scale_m: None,
            refiner_point_scale_m: None,
        }
    }
}

impl DenseFusionArch {
    /// A small network for CPU runs and tests: the same ResNet-18, narrower
    /// PPM / RRB / decoder, a 16-d embedding and quarter-width point
    /// networks and heads. \[EXT\]
    pub fn tiny() -> Self {
        Self {
            color: ColorStreamConfig::new()
                .with_psp_channels(256)
                .with_rrb_channels(64)
                .with_decoder_widths([64, 32, 32])
                .with_embedding_dim(16),
            fusion: DenseFusionFeatConfig::new()
                .with_emb_channels(16)
                .with_width1(32)
                .with_width2(64)
                .with_global_hidden(128)
                .with_global_width(256),
            head_widths: [160, 64, 32],
            refiner_feat: DenseFusionFeatConfig::new()
                .with_emb_channels(16)
                .with_width1(32)
                .with_width2(64)
                .with_global_hidden(128)
                .with_global_width(256),
            refiner_head_widths: [128, 32],
            centred_point_scale_m: None,
            refiner_point_scale_m: None,
        }
    }

    /// DenseFusion's released network, layer for layer: its colour stream
    /// ([`ColorStreamVariant::Released`]) and its widths, so that the
    /// checkpoints its authors published load as they are
    /// (`estimator.load_torch(pose_model.pth)`,
    /// `refiner.load_torch(pose_refine_model.pth)`, through
    /// [`posekit_nn::weights::TorchWeights`]; 21 objects for YCB-Video, 13
    /// for LINEMOD). \[DF\]
    pub fn released() -> Self {
        let mut arch = Self::default();
        arch.color.variant = ColorStreamVariant::Released;
        arch
    }

    /// Builds the network for `num_objects` classes.
    pub fn init(&self, num_objects: usize, device: &Device) -> DenseFusion {
        DenseFusion::new(
            DenseFusionPoseNetConfig::new(num_objects)
                .with_color(self.color.clone())
                .with_fusion(self.fusion.clone())
                .with_head_widths(self.head_widths)
                .with_centred_point_scale_m(self.centred_point_scale_m)
                .init(device),
            PoseRefineNetConfig::new(num_objects)
                .with_feat(self.refiner_feat.clone())
                .with_head_widths(self.refiner_head_widths)
                .with_point_scale_m(self.refiner_point_scale_m)
                .init(device),
        )
    }
}

impl DensePoseArch for DenseFusionArch {
    type Model = DenseFusion;
    fn build(&self, num_objects: usize, device: &Device) -> Result<DenseFusion, ConfigError> {
        for (field, scale) in [
            ("model.centred_point_scale_m", self.centred_point_scale_m),
            ("model.refiner_point_scale_m", self.refiner_point_scale_m),
        ] {
            if let Some(s) = scale.filter(|s| !(s.is_finite() && *s > 0.0)) {
                return Err(ConfigError {
                    field: field.into(),
                    reason: format!("{s} m: must be a positive length (or null for metres)"),
                });
            }
        }
        Ok(self.init(num_objects, device))
    }
    fn kind() -> &'static str {
        "a densefusion"
    }
}
