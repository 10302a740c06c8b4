//! The three-stream pose network: its configs, modules and `forward`.

use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use posekit_nn::blocks::{Cbam, CbamConfig, DenseFusionFeatConfig, PointCbam, PointCbamConfig};
use posekit_nn::conv::{Conv1d, Conv1dConfig};

use crate::dense_pose::{
    ColorStream, ColorStreamConfig, ColorStreamVariant, DenseFusionPoseNet,
    DenseFusionPoseNetConfig, DensePoseInput, DensePoseModel, PoseNetOutput, PoseRefineNet,
    PoseRefineNetConfig, gather_pixels,
};
use posekit_nn::config::{ConfigError, ensure};

/// Where the point-feature CBAM acts.
#[derive(Config, Debug, Copy, PartialEq, Eq)]
pub enum PointAttentionAt {
    /// On the first-depth geometry features (`width1` channels), before
    /// they meet the colour features: the point cloud's own feature set.
    Geometry,
    /// On the fused per-point features, after the mask features joined.
    Fused,
    /// Nowhere.
    None,
}

/// Configuration of [`CbamPoseNet`].
#[derive(Config, Debug)]
pub struct CbamPoseNetConfig {
    /// Object classes `K`. \[DF\] 21 on YCB-Video.
    pub num_objects: usize,
    /// The RGB stream. \[PAPER\] PSPNet on ResNet-18; \[DF\] DenseFusion's
    /// form (the PPM alone feeds the decoder).
    #[config(
        default = "ColorStreamConfig::new().with_variant(ColorStreamVariant::PlainDenseFusion)"
    )]
    pub color: ColorStreamConfig,
    /// The mask stream: the same form with one input channel (its
    /// `in_channels` is set to 1 when built). \[PAPER\]
    #[config(
        default = "ColorStreamConfig::new().with_variant(ColorStreamVariant::PlainDenseFusion)"
    )]
    pub mask: ColorStreamConfig,
    /// The per-point fusion. \[DF\] 1408 channels.
    #[config(default = "DenseFusionFeatConfig::new()")]
    pub fusion: DenseFusionFeatConfig,
    /// Hidden widths of each head. \[DF\] 640, 256, 128.
    #[config(default = "[640, 256, 128]")]
    pub head_widths: [usize; 3],
    /// CBAM on the three feature sets (`false`: the "without CBAM"
    /// ablation). \[PAPER\]
    #[config(default = true)]
    pub cbam: bool,
    /// CBAM's reduction ratio. \[CBAM\] 16 (at 32 channels, a hidden width
    /// of 2; posekit notes 4 or 8 may suit better).
    #[config(default = 16)]
    pub cbam_reduction: usize,
    /// CBAM's spatial kernel on the 2-D maps. \[CBAM\] 7.
    #[config(default = 7)]
    pub cbam_kernel: usize,
    /// Where the point CBAM acts. \[SUGGEST\]
    #[config(default = "PointAttentionAt::Geometry")]
    pub point_attention: PointAttentionAt,
}

impl CbamPoseNetConfig {
    /// # Errors
    /// On the widths [`DenseFusionPoseNetConfig::validate`] rejects, or
    /// mask and RGB embeddings of different widths.
    pub fn validate(&self) -> Result<(), ConfigError> {
        DenseFusionPoseNetConfig::new(self.num_objects)
            .with_color(self.color.clone())
            .with_fusion(self.fusion.clone())
            .with_head_widths(self.head_widths)
            .validate()?;
        ensure(
            self.mask.embedding_dim == self.color.embedding_dim,
            "mask.embedding_dim",
            "mask.embedding_dim must equal color.embedding_dim",
        )?;
        ensure(
            self.cbam_reduction > 0,
            "cbam_reduction",
            "cbam_reduction must be positive",
        )?;
        Ok(())
    }

    /// Builds the network.
    pub fn init(&self, device: &Device) -> CbamPoseNet {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("CbamPoseNet"));
        let base = DenseFusionPoseNetConfig::new(self.num_objects)
            .with_color(self.color.clone())
            .with_fusion(self.fusion.clone())
            .with_head_widths(self.head_widths)
            .init(device);
        let e = self.color.embedding_dim;
        let fused = self.fusion.out_channels();
        let cbam2d = || {
            self.cbam.then(|| {
                CbamConfig::new(e)
                    .with_reduction(self.cbam_reduction)
                    .with_spatial_kernel(self.cbam_kernel)
                    .init(device)
            })
        };
        let point_channels = match self.point_attention {
            PointAttentionAt::Geometry => Some(self.fusion.width1),
            PointAttentionAt::Fused => Some(fused),
            PointAttentionAt::None => None,
        };
        CbamPoseNet {
            base,
            mask_cnn: self.mask.clone().with_in_channels(1).init(device),
            cbam_rgb: cbam2d(),
            cbam_mask: cbam2d(),
            cbam_points: point_channels.filter(|_| self.cbam).map(|c| {
                PointCbamConfig::new(c)
                    .with_reduction(self.cbam_reduction)
                    .init(device)
            }),
            mask_fuse: Conv1dConfig::new(fused + e, fused, 1).init(device),
            points_on_fused: self.point_attention == PointAttentionAt::Fused,
        }
    }
}

/// The three-stream pose estimator. Built by [`CbamPoseNetConfig::init`].
#[derive(Module, Debug)]
pub struct CbamPoseNet {
    /// RGB stream (`base.cnn`), per-point fusion (`base.feat`) and the heads:
    /// DenseFusion's estimator, whose parts this network reuses.
    pub base: DenseFusionPoseNet,
    /// The one-channel mask stream.
    pub mask_cnn: ColorStream,
    /// CBAM on the RGB embedding map.
    pub cbam_rgb: Option<Cbam>,
    /// CBAM on the mask embedding map.
    pub cbam_mask: Option<Cbam>,
    /// CBAM on the point features.
    pub cbam_points: Option<PointCbam>,
    /// `1408 + E → 1408` fusion of the mask features.
    pub mask_fuse: Conv1d,
    /// The point CBAM acts on the fused features (else on the geometry).
    #[module(skip)]
    pub points_on_fused: bool,
}

impl CbamPoseNet {
    /// Per-point pose hypotheses.
    ///
    /// # Shapes
    /// - `image` `[B, 3, S, S]`, `mask` `[B, 1, S, S]`, `points` `[B, N, 3]`,
    ///   `choose` `[B, N]`, `obj` `[B]`
    /// - output: [`PoseNetOutput`] (`color_embedding` is the recalibrated RGB
    ///   embedding of the chosen pixels, `[B, E, N]`)
    ///
    /// # Panics
    /// On inconsistent shapes (a caller's bug: the data pipeline builds the
    /// batch).
    pub fn forward(&self, input: DensePoseInput) -> PoseNetOutput {
        let DensePoseInput {
            image,
            mask,
            points,
            choose,
            obj,
        } = input;
        let mask = mask.expect("CbamPoseNet: the batch needs the mask crops");
        let [b, n, pc] = points.dims();
        assert_eq!(pc, 3, "CbamPoseNet: points must be [B, N, 3]");
        assert_eq!(choose.dims(), [b, n], "CbamPoseNet: choose must be [B, N]");
        let [bm, cm, hm, wm] = mask.dims();
        let [bi, _, hi, wi] = image.dims();
        assert_eq!(
            [bm, cm, hm, wm],
            [bi, 1, hi, wi],
            "CbamPoseNet: the mask must be [B, 1, H, W] like the image"
        );
        let attend = |cbam: &Option<Cbam>, x: Tensor<4>| match cbam {
            Some(c) => c.forward(x),
            None => x,
        };
        let emb = gather_pixels(
            attend(&self.cbam_rgb, self.base.cnn.forward(image)),
            &choose,
        );
        let mask_emb = gather_pixels(
            attend(&self.cbam_mask, self.mask_cnn.forward(mask)),
            &choose,
        );
        let geometry_attention = self.cbam_points.as_ref().filter(|_| !self.points_on_fused);
        let x = self
            .base
            .feat
            .forward_attended(points.swap_dims(1, 2), emb.clone(), geometry_attention)
            .fused;
        let x = relu(self.mask_fuse.forward(Tensor::cat(vec![x, mask_emb], 1)));
        let x = match self.cbam_points.as_ref().filter(|_| self.points_on_fused) {
            Some(c) => c.forward(x),
            None => x,
        };
        self.base.heads(x, &obj, emb)
    }
}

/// The estimator and DenseFusion's refiner as one module (one checkpoint).
#[derive(Module, Debug)]
pub struct ThreeStreamPose {
    /// The CBAM pose estimator.
    pub estimator: CbamPoseNet,
    /// DenseFusion's iterative refiner.
    pub refiner: PoseRefineNet,
}

/// Configuration of [`ThreeStreamPose`].
#[derive(Config, Debug)]
pub struct ThreeStreamPoseConfig {
    /// The estimator.
    pub estimator: CbamPoseNetConfig,
    /// The refiner; its `feat.emb_channels` must equal the estimator's
    /// embedding width. \[DF\]
    pub refiner: PoseRefineNetConfig,
}

impl ThreeStreamPoseConfig {
    /// Builds both.
    ///
    /// # Panics
    /// When they differ in object count or embedding width.
    pub fn init(&self, device: &Device) -> ThreeStreamPose {
        assert_eq!(
            self.estimator.num_objects, self.refiner.num_objects,
            "ThreeStreamPose: the estimator and the refiner must have the same object count"
        );
        assert_eq!(
            self.estimator.color.embedding_dim, self.refiner.feat.emb_channels,
            "ThreeStreamPose: refiner.feat.emb_channels must equal the embedding width"
        );
        ThreeStreamPose {
            estimator: self.estimator.init(device),
            refiner: self.refiner.init(device),
        }
    }
}

impl DensePoseModel for ThreeStreamPose {
    fn uses_mask(&self) -> bool {
        true
    }

    fn hypotheses(&self, input: DensePoseInput) -> PoseNetOutput {
        self.estimator.forward(input)
    }

    fn refiner(&self) -> &PoseRefineNet {
        &self.refiner
    }
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
