use std::path::Path;
use std::time::Instant;

use burn::tensor::Device;
use posekit_data::bop::{BopDataset, BopResult, Frame};
use posekit_data::targets::label_regions;
use serde::{Deserialize, Serialize};

use super::{TrainedThreeStreamPose, TrainedThreeStreamSeg};
use crate::error::{Result, TrainError};
use crate::tasks::dense_pose::{NoPose, PoseEstimate, RgbdView};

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
                k => self.segmenter.net.class_ids[k - 1],
            })
            .collect();
        let regions: Vec<_> = label_regions(&ids, w, h, self.config.min_region_pixels)
            .into_iter()
            .filter(|r| self.pose.class_ids.contains(&r.obj_id))
            .collect();
        let queries: Vec<_> = regions.iter().map(|r| (&r.mask, r.obj_id)).collect();
        let view = RgbdView::of(frame);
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
