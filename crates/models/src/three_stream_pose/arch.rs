//! The architecture section of a three-stream pose run: the fields of the
//! CBAM pose network's and its refiner's configs that a run sets (the
//! object count comes from the dataset).

use burn::tensor::Device;
use posekit_nn::blocks::DenseFusionFeatConfig;
use serde::{Deserialize, Serialize};

use super::{CbamPoseNetConfig, PointAttentionAt, ThreeStreamPose, ThreeStreamPoseConfig};
use crate::dense_pose::DensePoseArch;
use crate::dense_pose::{ColorStreamConfig, ColorStreamVariant, PoseRefineNetConfig};
use posekit_nn::ConfigError;

/// The architecture fields of the pose stage that a run sets (the object
/// count comes from the dataset).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ThreeStreamPoseArch {
    /// The RGB stream. \[PAPER\] PSPNet on ResNet-18; \[DF\] DenseFusion's.
    pub color: ColorStreamConfig,
    /// The one-channel mask stream (its `in_channels` is set to 1).
    /// \[PAPER\] "a similar PSPNet".
    pub mask: ColorStreamConfig,
    /// The per-point fusion. \[DF\]
    pub fusion: DenseFusionFeatConfig,
    /// Hidden widths of the heads. \[DF\] 640, 256, 128.
    pub head_widths: [usize; 3],
    /// CBAM on the three feature sets (`false`: the ablation). \[PAPER\]
    pub cbam: bool,
    /// CBAM's reduction ratio. \[CBAM\] 16.
    pub cbam_reduction: usize,
    /// CBAM's spatial kernel. \[CBAM\] 7.
    pub cbam_kernel: usize,
    /// Where the point CBAM acts. \[SUGGEST\] on the geometry features.
    pub point_attention: PointAttentionAt,
    /// The refiner's features. \[DF\]
    pub refiner_feat: DenseFusionFeatConfig,
    /// Hidden widths of the refiner's heads. \[DF\] 512, 128.
    pub refiner_head_widths: [usize; 2],
}

impl Default for ThreeStreamPoseArch {
    fn default() -> Self {
        let stream = ColorStreamConfig::new().with_variant(ColorStreamVariant::PlainDenseFusion);
        Self {
            color: stream.clone(),
            mask: stream,
            fusion: DenseFusionFeatConfig::new(),
            head_widths: [640, 256, 128],
            cbam: true,
            cbam_reduction: 16,
            cbam_kernel: 7,
            point_attention: PointAttentionAt::Geometry,
            refiner_feat: DenseFusionFeatConfig::new(),
            refiner_head_widths: [512, 128],
        }
    }
}

impl ThreeStreamPoseArch {
    /// A small network for CPU runs and tests: DenseFusion's tiny widths
    /// (`DenseFusionArch::tiny`), a 16-d embedding, output stride 16, a
    /// mask stream of half the PPM and decoder widths, CBAM reduction 4.
    /// \[EXT\]
    pub fn tiny() -> Self {
        let stream = |psp, decoder| {
            ColorStreamConfig::new()
                .with_variant(ColorStreamVariant::PlainDenseFusion)
                .with_psp_channels(psp)
                .with_decoder_widths(decoder)
                .with_embedding_dim(16)
                .with_dilation([false, false, true])
        };
        let feat = DenseFusionFeatConfig::new()
            .with_emb_channels(16)
            .with_width1(32)
            .with_width2(64)
            .with_global_hidden(128)
            .with_global_width(256);
        Self {
            color: stream(256, [64, 32, 32]),
            mask: stream(128, [32, 16, 16]),
            fusion: feat.clone(),
            head_widths: [160, 64, 32],
            cbam_reduction: 4,
            refiner_feat: feat,
            refiner_head_widths: [128, 32],
            ..Self::default()
        }
    }

    /// The network's config for `num_objects` classes.
    pub fn config(&self, num_objects: usize) -> ThreeStreamPoseConfig {
        ThreeStreamPoseConfig::new(
            CbamPoseNetConfig::new(num_objects)
                .with_color(self.color.clone())
                .with_mask(self.mask.clone())
                .with_fusion(self.fusion.clone())
                .with_head_widths(self.head_widths)
                .with_cbam(self.cbam)
                .with_cbam_reduction(self.cbam_reduction)
                .with_cbam_kernel(self.cbam_kernel)
                .with_point_attention(self.point_attention),
            PoseRefineNetConfig::new(num_objects)
                .with_feat(self.refiner_feat.clone())
                .with_head_widths(self.refiner_head_widths),
        )
    }

    /// The config's problems, as one message.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let e = self.color.embedding_dim;
        if self.mask.embedding_dim != e
            || self.fusion.emb_channels != e
            || self.refiner_feat.emb_channels != e
        {
            return Err(ConfigError::new(
                "mask.embedding_dim",
                format!(
                    "embedding widths differ: color {e}, mask {}, fusion {}, refiner {}",
                    self.mask.embedding_dim,
                    self.fusion.emb_channels,
                    self.refiner_feat.emb_channels
                ),
            ));
        }
        if self.cbam_reduction == 0 || self.cbam_kernel.is_multiple_of(2) {
            return Err(ConfigError::new(
                "cbam_reduction",
                format!(
                    "cbam_reduction {} must be positive and cbam_kernel {} odd",
                    self.cbam_reduction, self.cbam_kernel
                ),
            ));
        }
        Ok(())
    }

    /// Builds the network for `num_objects` classes.
    ///
    /// # Errors
    /// When [`Self::validate`] fails.
    pub fn init(
        &self,
        num_objects: usize,
        device: &Device,
    ) -> Result<ThreeStreamPose, ConfigError> {
        self.validate().map_err(|e| e.within("model"))?;
        Ok(self.config(num_objects).init(device))
    }
}

impl DensePoseArch for ThreeStreamPoseArch {
    type Model = ThreeStreamPose;
    fn build(&self, num_objects: usize, device: &Device) -> Result<ThreeStreamPose, ConfigError> {
        self.init(num_objects, device)
    }
    fn kind() -> &'static str {
        "a three-stream-pose"
    }
}
