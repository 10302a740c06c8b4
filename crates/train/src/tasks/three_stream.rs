//! Training and running the hybrid three-stream network (seed 001;
//! shared/specs/seed-001-spec.md): the CM/CL segmentation stage
//! ([`posekit_models::ThreeStreamSeg`]) and the CBAM pose stage
//! ([`posekit_models::ThreeStreamPose`]), trained separately as the paper
//! does ("not an end-to-end network").
//!
//! - Segmentation runs on the segmentation tasks of
//!   [`super::rgbd_unet`], which serve every RGB-D segmenter: whole frames
//!   resampled to the input size, per-pixel cross-entropy (\[DF\] the
//!   paper's loss is not given), mIoU and the paper's label-image scores
//!   (aHash, dHash, pHash, histogram similarity) at the frame's size.
//! - The pose stage runs on DenseFusion's schedule and loss
//!   ([`super::densefusion`]: the confidence-weighted loss, the margin
//!   decay, the refiner phase; \[PAPER\] "the identical loss function
//!   utilized in the Densefusion framework"), with the mask crops and the
//!   paper's adaptive point count ([`AdaptivePoints`]).
//! - [`ThreeStreamSystem`] chains them as the paper's inference does: the
//!   segmentation's regions (connected, per class) are the masks the pose
//!   stage crops.

use std::path::Path;
use std::time::Instant;

use burn::tensor::Device;
use posekit_data::bop::{BopDataset, BopResult, Frame};
use posekit_models::densefusion::{ColorStreamConfig, ColorStreamVariant, PoseRefineNetConfig};
use posekit_models::{
    CbamPoseNetConfig, PointAttentionAt, ThreeStreamPose, ThreeStreamPoseConfig, ThreeStreamSeg,
    ThreeStreamSegConfig,
};
use posekit_nn::blocks::DenseFusionFeatConfig;
use serde::{Deserialize, Serialize};

pub use super::densefusion::AdaptivePoints;
use super::densefusion::{
    DenseFusionSchedule, DensePoseArch, DensePoseRun, NoPose, PoseAugment, PoseCropConfig,
    PoseEstimate, RgbdView, TrainedDensePose,
};
use super::rgbd_unet::{ClassWeighting, SegInputConfig, SegmentationRun, TrainedSegmenter};
use crate::error::{Result, TrainError};
use crate::trainer::{LrSchedule, TrainConfig};

/// The segmentation stage's run (`posekit train three-stream-seg`).
pub type ThreeStreamSegRun = SegmentationRun<ThreeStreamSegConfig>;

/// A trained segmentation stage.
pub type TrainedThreeStreamSeg = TrainedSegmenter<ThreeStreamSeg>;

/// A trained pose stage.
pub type TrainedThreeStreamPose = TrainedDensePose<ThreeStreamPose>;

impl Default for ThreeStreamSegRun {
    /// \[PAPER\] Adam 1e-4, batch 2, 300 epochs (of 5000 sampled training
    /// images each; here an epoch is the whole training split); \[GAP\]
    /// 320×256 inputs (the paper presumably ran at 640×480), the spec's
    /// reconstruction of the network (SegNet streams).
    fn default() -> Self {
        Self {
            model: ThreeStreamSegConfig::new(0),
            input: SegInputConfig {
                width: 320,
                height: 256,
                ..SegInputConfig::default()
            },
            augment: Some(super::rgbd_unet::SegAugment::default()),
            class_weighting: ClassWeighting::Uniform,
            dice_weight: 0.0,
            train: TrainConfig {
                epochs: 300,
                batch_size: 2,
                learning_rate: 1e-4,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
            merge_look_alikes: false,
        }
    }
}

impl ThreeStreamSegRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_three_stream`: 160×128 input, four stages of widths
    /// 16/32/64/64 with 1/1/2/2 convolutions per stream, the square root of
    /// the median-frequency class weights plus a soft-dice term of weight 1
    /// (the U-Net's recipe: the full weights make every object's mask too
    /// large), Adam 3e-3 with cosine decay, batch 8, 22 epochs (7, then 11
    /// before the faster flex kernels; 22 took 468 s on 2026-12-14,
    /// which keeps the example well inside its 25 minutes).
    /// \[EXT\]
    pub fn cpu_tiny() -> Self {
        Self {
            model: ThreeStreamSegConfig::new(0)
                .with_widths(vec![16, 32, 64, 64])
                .with_convs(vec![1, 1, 2, 2]),
            input: SegInputConfig {
                width: 160,
                height: 128,
                ..SegInputConfig::default()
            },
            class_weighting: ClassWeighting::SqrtMedianFrequency,
            dice_weight: 1.0,
            train: TrainConfig {
                epochs: 22,
                batch_size: 8,
                learning_rate: 3e-3,
                lr_schedule: LrSchedule::Cosine,
                ..TrainConfig::default()
            },
            ..Self::default()
        }
    }
}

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
    pub fn check(&self) -> std::result::Result<(), String> {
        let e = self.color.embedding_dim;
        if self.mask.embedding_dim != e
            || self.fusion.emb_channels != e
            || self.refiner_feat.emb_channels != e
        {
            return Err(format!(
                "embedding widths differ: color {e}, mask {}, fusion {}, refiner {}",
                self.mask.embedding_dim, self.fusion.emb_channels, self.refiner_feat.emb_channels
            ));
        }
        if self.cbam_reduction == 0 || self.cbam_kernel.is_multiple_of(2) {
            return Err(format!(
                "cbam_reduction {} must be positive and cbam_kernel {} odd",
                self.cbam_reduction, self.cbam_kernel
            ));
        }
        Ok(())
    }

    /// Builds the network for `num_objects` classes.
    ///
    /// # Errors
    /// When [`Self::check`] fails.
    pub fn init(&self, num_objects: usize, device: &Device) -> Result<ThreeStreamPose> {
        self.check().map_err(|reason| TrainError::Config {
            field: "model".into(),
            reason,
        })?;
        Ok(self.config(num_objects).init(device))
    }
}

/// The pose stage's run (`posekit train three-stream-pose`): the
/// architecture, the crops and point counts (\[PAPER\] the adaptive count of
/// Table 1; \[DF\] the rest), DenseFusion's augmentation (the paper
/// mentions none) and schedule (\[PAPER\] refinement "after about 30
/// epochs", its iteration count not given; DenseFusion: 2), and the
/// training settings (\[PAPER\] Adam 1e-4, batch 8, 300 epochs).
pub type ThreeStreamPoseRun = DensePoseRun<ThreeStreamPoseArch>;

impl DensePoseArch for ThreeStreamPoseArch {
    type Model = ThreeStreamPose;
    fn build(&self, num_objects: usize, device: &Device) -> Result<ThreeStreamPose> {
        self.init(num_objects, device)
    }
    fn kind() -> &'static str {
        "a three-stream-pose"
    }
}

impl Default for ThreeStreamPoseRun {
    fn default() -> Self {
        Self {
            model: ThreeStreamPoseArch::default(),
            crop: PoseCropConfig {
                adaptive_points: Some(AdaptivePoints::default()),
                ..PoseCropConfig::default()
            },
            augment: Some(PoseAugment::default()),
            schedule: DenseFusionSchedule::default(),
            train: TrainConfig {
                epochs: 300,
                batch_size: 8,
                learning_rate: 1e-4,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            train_split: "train".into(),
            valid_split: "val".into(),
            objects: Vec::new(),
        }
    }
}

impl ThreeStreamPoseRun {
    /// The CPU configuration of `cargo run --release --example
    /// train_three_stream`: [`ThreeStreamPoseArch::tiny`], DenseFusion's
    /// CPU schedule (48-pixel crops, 100 model points, 500 for the refiner,
    /// Adam 1e-3 with batch 8, seven estimator epochs, then the decay and
    /// three refiner epochs), and the paper's adaptive rule scaled to the smaller
    /// point budget: 256 points for boxes of at least 2000 pixels, 512
    /// below. \[EXT\]
    pub fn cpu_tiny() -> Self {
        Self {
            model: ThreeStreamPoseArch::tiny(),
            crop: PoseCropConfig {
                crop_size: 48,
                num_points: 256,
                num_model_points: 100,
                refine_model_points: 500,
                adaptive_points: Some(AdaptivePoints {
                    area_threshold_px: 2000,
                    large_box_points: 256,
                    small_box_points: 512,
                }),
                ..PoseCropConfig::default()
            },
            schedule: DenseFusionSchedule {
                decay_after_epochs: Some(7),
                refine_after_epochs: Some(7),
                ..DenseFusionSchedule::default()
            },
            train: TrainConfig {
                epochs: 10,
                batch_size: 8,
                learning_rate: 1e-3,
                lr_schedule: LrSchedule::Constant,
                ..TrainConfig::default()
            },
            ..Self::default()
        }
    }
}

impl TrainedThreeStreamSeg {
    /// Loads the best checkpoint of a `three-stream-seg` run (falling back
    /// to the latest) onto `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Self::load_as::<ThreeStreamSegConfig>(run, device)
    }
}

impl TrainedThreeStreamPose {
    /// Loads the best checkpoint of a `three-stream-pose` run (falling back
    /// to the latest) onto `device`.
    pub fn load(run: &Path, device: &Device) -> Result<Self> {
        Self::load_as::<ThreeStreamPoseArch>(run, device)
    }
}

/// Settings of [`ThreeStreamSystem`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SystemConfig {
    /// Smallest connected region of one class that gets a pose, pixels at
    /// the frame's size. \[EXT\]
    pub min_region_pixels: usize,
}

impl Default for SystemConfig {
    fn default() -> Self {
        Self {
            min_region_pixels: 100,
        }
    }
}

/// One object the system found in a frame.
#[derive(Debug, Clone)]
pub struct FoundObject {
    /// Object id (the segmentation's class).
    pub obj_id: u32,
    /// Its region.
    pub mask: posekit_data::image_io::Mask,
    /// Its pose, or why there is none.
    pub pose: std::result::Result<PoseEstimate, NoPose>,
}

/// What the system makes of one frame.
#[derive(Debug, Clone)]
pub struct FrameResult {
    /// Class map at the frame's size (0 = background, `k` = the
    /// segmentation's `k`-th object).
    pub classes: Vec<u8>,
    /// The objects found, largest region first.
    pub objects: Vec<FoundObject>,
    /// Wall time of the segmentation, seconds.
    pub segmentation_s: f64,
    /// Wall time of cropping, pose estimation and refinement of all
    /// objects, seconds.
    pub pose_s: f64,
}

/// Poses of a whole split by the two stages.
#[derive(Debug, Clone, Default)]
pub struct SplitPoses {
    /// The estimator's poses ("per"), one row per found object with a pose.
    pub per: Vec<BopResult>,
    /// The refined poses ("iter").
    pub iter: Vec<BopResult>,
    /// Frames.
    pub frames: usize,
    /// Total segmentation time, seconds.
    pub segmentation_s: f64,
    /// Total pose time, seconds.
    pub pose_s: f64,
}

/// The two stages chained: segment the frame, then estimate the pose of
/// every region of an object the pose stage knows.
#[derive(Debug)]
pub struct ThreeStreamSystem {
    /// The segmentation stage.
    pub segmenter: TrainedThreeStreamSeg,
    /// The pose stage.
    pub pose: TrainedThreeStreamPose,
    /// Settings.
    pub config: SystemConfig,
}

impl ThreeStreamSystem {
    /// Loads both stages' best checkpoints.
    pub fn load(segmentation: &Path, pose: &Path, device: &Device) -> Result<Self> {
        Ok(Self {
            segmenter: TrainedThreeStreamSeg::load(segmentation, device)?,
            pose: TrainedThreeStreamPose::load(pose, device)?,
            config: SystemConfig::default(),
        })
    }

    /// Segments `frame` and estimates the pose of each region.
    pub fn process(&self, frame: &Frame, device: &Device) -> Result<FrameResult> {
        let t0 = Instant::now();
        let classes = self.segmenter.segment(frame, device)?;
        let segmentation_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let (w, h) = (frame.width(), frame.height());
        let ids: Vec<u32> = classes
            .iter()
            .map(|&c| match usize::from(c) {
                0 => 0,
                k => self.segmenter.class_ids[k - 1],
            })
            .collect();
        let regions: Vec<_> = crate::pipeline::regions(&ids, w, h, self.config.min_region_pixels)
            .into_iter()
            .filter(|r| self.pose.class_ids.contains(&r.obj_id))
            .collect();
        let queries: Vec<_> = regions.iter().map(|r| (&r.mask, r.obj_id)).collect();
        let view = RgbdView {
            rgb: &frame.rgb,
            depth: &frame.depth,
            depth_scale: frame.depth_scale,
            intrinsics: frame.intrinsics,
        };
        let poses = self.pose.estimate_batch(&view, &queries, device)?;
        let objects = regions
            .into_iter()
            .zip(poses)
            .map(|(r, pose)| FoundObject {
                obj_id: r.obj_id,
                mask: r.mask,
                pose,
            })
            .collect();
        Ok(FrameResult {
            classes,
            objects,
            segmentation_s,
            pose_s: t1.elapsed().as_secs_f64(),
        })
    }

    /// Runs [`Self::process`] over every frame of split `split` of the BOP
    /// dataset at `root`: BOP result rows scored by the pose confidence.
    pub fn predict_split(&self, root: &Path, split: &str, device: &Device) -> Result<SplitPoses> {
        let ds = BopDataset::open(root)?;
        let mut out = SplitPoses::default();
        for scene_id in ds.scene_ids(split)? {
            let scene = ds.scene(split, scene_id)?;
            for im in scene.image_ids() {
                let frame = scene.load_frame(im)?;
                let r = self.process(&frame, device)?;
                out.frames += 1;
                out.segmentation_s += r.segmentation_s;
                out.pose_s += r.pose_s;
                for o in &r.objects {
                    let Ok(p) = &o.pose else { continue };
                    let row = |pose| BopResult {
                        scene_id,
                        im_id: im,
                        obj_id: o.obj_id,
                        score: p.confidence,
                        pose,
                        time_s: -1.0,
                    };
                    out.per.push(row(p.estimator_pose));
                    out.iter.push(row(p.pose));
                }
            }
        }
        if out.frames == 0 {
            return Err(TrainError::EmptyData {
                path: root.join(split),
                reason: "no frame".into(),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests;
