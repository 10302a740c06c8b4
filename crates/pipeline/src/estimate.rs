//! Poses for frames without annotations: a user's own colour (and depth)
//! images, through the trained runs' stages.
//!
//! A pose run that estimates from a mask (DenseFusion, the three-stream
//! pose stage, the multi-task VGG) needs a segmenter run before it (the
//! RGB-D U-Net or the three-stream segmentation): each connected region of
//! one of the pose run's objects becomes an instance. The keypoint- and
//! centre-voting networks find their objects themselves and run alone.
//!
//! ```no_run
//! use std::path::PathBuf;
//!
//! use burn::tensor::Device;
//! use posekit_pipeline::estimate::{Estimator, UserFrame};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let device = Device::flex();
//! // Runs of `posekit train rgbd-unet` and `posekit train densefusion`.
//! let runs = [PathBuf::from("runs/seg"), PathBuf::from("runs/df")];
//! let estimator = Estimator::from_runs(&runs, &device)?;
//! let frame = UserFrame {
//!     rgb: image::open("frames/000000.png")?.to_rgb8(),
//!     depth: Some(posekit_data::image_io::read_depth("depth/000000.png".as_ref())?),
//!     intrinsics: posekit_geometry::Intrinsics::new(1066.8, 1067.5, 313.0, 241.3)?,
//!     depth_scale: posekit_geometry::DepthScale::from_bop_depth_scale(0.1)?,
//! };
//! for found in estimator.estimate(&frame, 0, &device)?.estimates {
//!     println!("object {}: {:?} (score {:.2})", found.obj_id, found.pose, found.score);
//! }
//! # Ok(())
//! # }
//! ```

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::tensor::Device;
use image::RgbImage;
use posekit_data::bop::{Frame, Instance};
use posekit_data::image_io::DepthImage;
use posekit_geometry::{DepthScale, Intrinsics};
use posekit_models::densefusion::DenseFusionArch;
use posekit_models::three_stream_pose::ThreeStreamPoseArch;
use posekit_models::{Estimate, RunError, ThreeStreamSegConfig};
use serde::{Deserialize, Serialize};

use crate::error::{PipelineError, Result};

/// The file in a run directory that names its network (written by
/// `posekit train`).
pub const NETWORK_FILE: &str = "network.json";

/// The networks a run can hold, by the name `posekit train` gives them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Network {
    /// The two-branch RGB-D classifier.
    RgbdClassifier,
    /// DenseFusion with its refiner.
    Densefusion,
    /// SSD300.
    Ssd300,
    /// The multi-task VGG16 pose network.
    MultitaskVgg,
    /// The two-branch RGB-D segmentation U-Net.
    RgbdUnet,
    /// The keypoint-voting network.
    KeypointVoting,
    /// The centre-voting network.
    CenterVoting,
    /// The three-stream segmentation.
    ThreeStreamSeg,
    /// The three-stream pose stage.
    ThreeStreamPose,
}

impl Network {
    /// Every network.
    pub const ALL: [Network; 9] = [
        Network::RgbdClassifier,
        Network::Densefusion,
        Network::Ssd300,
        Network::MultitaskVgg,
        Network::RgbdUnet,
        Network::KeypointVoting,
        Network::CenterVoting,
        Network::ThreeStreamSeg,
        Network::ThreeStreamPose,
    ];

    /// The name `posekit train` knows it by (`densefusion`, `rgbd-unet`…).
    pub fn name(self) -> &'static str {
        match self {
            Network::RgbdClassifier => "rgbd-classifier",
            Network::Densefusion => "densefusion",
            Network::Ssd300 => "ssd300",
            Network::MultitaskVgg => "multitask-vgg",
            Network::RgbdUnet => "rgbd-unet",
            Network::KeypointVoting => "keypoint-voting",
            Network::CenterVoting => "center-voting",
            Network::ThreeStreamSeg => "three-stream-seg",
            Network::ThreeStreamPose => "three-stream-pose",
        }
    }

    /// The network of a name, if it is one.
    pub fn from_name(name: &str) -> Option<Network> {
        Network::ALL.into_iter().find(|n| n.name() == name)
    }

    /// Whether its input includes depth.
    pub fn needs_depth(self) -> bool {
        matches!(
            self,
            Network::RgbdClassifier
                | Network::Densefusion
                | Network::RgbdUnet
                | Network::ThreeStreamSeg
                | Network::ThreeStreamPose
        )
    }
}

#[derive(Serialize, Deserialize)]
struct NetworkFile {
    network: Network,
}

/// Records in run directory `run` which network it holds.
///
/// # Errors
/// When the file cannot be written.
pub fn write_network(run: &Path, network: Network) -> Result<()> {
    let path = run.join(NETWORK_FILE);
    let text = serde_json::to_string_pretty(&NetworkFile { network }).map_err(|e| {
        PipelineError::Stage {
            stage: "run",
            reason: e.to_string(),
        }
    })?;
    std::fs::create_dir_all(run)
        .and_then(|()| std::fs::write(&path, text + "\n"))
        .map_err(|source| RunError::Io { path, source }.into())
}

/// The network of run directory `run`, from its `network.json`.
///
/// # Errors
/// When the run has no such file (a run trained before `posekit train`
/// wrote it: name the network as `NETWORK=DIR`), or it names none.
pub fn read_network(run: &Path) -> Result<Network> {
    let path = run.join(NETWORK_FILE);
    if !run.is_dir() {
        return Err(checkpoint(run, "no such run directory"));
    }
    let text = std::fs::read_to_string(&path).map_err(|_| {
        checkpoint(
            &path,
            format!(
                "missing: which network the run holds is unknown; name it as NETWORK={} \
                 (one of {})",
                run.display(),
                names()
            ),
        )
    })?;
    let file: NetworkFile = serde_json::from_str(&text).map_err(|e| {
        checkpoint(
            &path,
            format!(
                "{e}; expected {{\"network\": NAME}}, NAME one of {}",
                names()
            ),
        )
    })?;
    Ok(file.network)
}

fn names() -> String {
    Network::ALL.map(Network::name).join(", ")
}

fn checkpoint(path: &Path, reason: impl Into<String>) -> PipelineError {
    RunError::Checkpoint {
        path: path.to_path_buf(),
        reason: reason.into(),
    }
    .into()
}

/// A run given on the command line: `DIR` (its `network.json` names the
/// network) or `NETWORK=DIR`.
pub fn parse_run(arg: &str) -> Result<(Network, PathBuf)> {
    match arg.split_once('=') {
        Some((name, dir)) => {
            let network = Network::from_name(name).ok_or_else(|| PipelineError::Stage {
                stage: "--run",
                reason: format!("`{name}` is not a network; one of {}", names()),
            })?;
            Ok((network, PathBuf::from(dir)))
        }
        None => Ok((read_network(Path::new(arg))?, PathBuf::from(arg))),
    }
}

/// A segmentation run (boxed, as [`PoseRun`]).
enum SegmentRun {
    RgbdUnet(Box<crate::TrainedRgbdUnet>),
    ThreeStream(Box<posekit_models::segmentation::Trained<posekit_models::ThreeStreamSeg>>),
}

impl SegmentRun {
    fn object_map(&self, frame: &Frame, device: &Device) -> Result<Vec<u32>> {
        Ok(match self {
            SegmentRun::RgbdUnet(t) => t.object_map(frame, device)?,
            SegmentRun::ThreeStream(t) => t.object_map(frame, device)?,
        })
    }
}

/// A pose run (boxed: the networks' module structs are large).
enum PoseRun {
    DenseFusion(Box<crate::TrainedDenseFusion>),
    ThreeStream(Box<posekit_models::dense_pose::Trained<posekit_models::ThreeStreamPose>>),
    MultitaskVgg(Box<posekit_models::multitask_vgg::Trained>),
    KeypointVoting(Box<posekit_models::keypoint_voting::Trained>),
    CenterVoting(Box<posekit_models::center_voting::Trained>),
}

impl PoseRun {
    fn estimate(&self, frame: &Frame, device: &Device) -> Result<Vec<Estimate>> {
        Ok(match self {
            PoseRun::DenseFusion(t) => t.estimate(frame, device)?,
            PoseRun::ThreeStream(t) => t.estimate(frame, device)?,
            PoseRun::MultitaskVgg(t) => t.estimate(frame, device)?,
            PoseRun::KeypointVoting(t) => t.estimate(frame, device)?,
            PoseRun::CenterVoting(t) => t.estimate(frame, device)?,
        })
    }

    fn class_ids(&self) -> &[u32] {
        match self {
            PoseRun::DenseFusion(t) => &t.class_ids,
            PoseRun::ThreeStream(t) => &t.class_ids,
            PoseRun::MultitaskVgg(t) => &t.class_ids,
            PoseRun::KeypointVoting(t) => &t.class_ids,
            PoseRun::CenterVoting(t) => &t.class_ids,
        }
    }
}

/// One frame of the user's: colour, depth where there is one, the camera.
#[derive(Debug, Clone)]
pub struct UserFrame {
    /// The colour image.
    pub rgb: RgbImage,
    /// The depth image, raw units, the colour image's size.
    pub depth: Option<DepthImage>,
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Raw depth → metres.
    pub depth_scale: DepthScale,
}

/// What [`Estimator::estimate`] found in one frame.
#[derive(Debug, Clone)]
pub struct Estimated {
    /// The objects found with their poses.
    pub estimates: Vec<Estimate>,
    /// Seconds in the segmenter (0 without one).
    pub segmentation_s: f64,
    /// Seconds in the pose network.
    pub pose_s: f64,
}

/// The trained stages, chained: an optional segmenter, then a pose run.
pub struct Estimator {
    segmenter: Option<(Network, SegmentRun)>,
    pose: (Network, PoseRun),
    /// Smallest segmented region (pixels at the frame's size) that becomes
    /// an instance; 100 by default, as the three-stream system's.
    pub min_region_pixels: usize,
}

impl std::fmt::Debug for Estimator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Estimator")
            .field("segmenter", &self.segmenter.as_ref().map(|s| s.0))
            .field("pose", &self.pose.0)
            .finish()
    }
}

impl Estimator {
    /// The stages of run directories `runs` (each one's `network.json`
    /// names its network): a segmenter and a mask-based pose run, or one
    /// keypoint- or centre-voting run.
    ///
    /// # Errors
    /// A run that does not load, or runs that do not make one chain (no
    /// pose run, two of a kind, a mask-based pose run without a segmenter,
    /// a network that does not estimate poses).
    pub fn from_runs(runs: &[PathBuf], device: &Device) -> Result<Self> {
        let named = runs
            .iter()
            .map(|r| Ok((read_network(r)?, r.clone())))
            .collect::<Result<Vec<_>>>()?;
        Self::from_named_runs(&named, device)
    }

    /// [`Self::from_runs`] with each run's network named.
    ///
    /// # Errors
    /// As [`Self::from_runs`].
    pub fn from_named_runs(runs: &[(Network, PathBuf)], device: &Device) -> Result<Self> {
        let chain = |reason: String| PipelineError::Stage {
            stage: "--run",
            reason,
        };
        let mut segmenter: Option<(Network, SegmentRun)> = None;
        let mut pose: Option<(Network, PoseRun)> = None;
        for (network, dir) in runs {
            let seg = match network {
                Network::RgbdUnet => Some(SegmentRun::RgbdUnet(Box::new(
                    crate::TrainedRgbdUnet::load(dir, device)?,
                ))),
                Network::ThreeStreamSeg => Some(SegmentRun::ThreeStream(Box::new(
                    posekit_models::segmentation::Trained::load_as::<ThreeStreamSegConfig>(
                        dir, device,
                    )?,
                ))),
                _ => None,
            };
            let run = match network {
                Network::Densefusion => Some(PoseRun::DenseFusion(Box::new(
                    posekit_models::dense_pose::Trained::load_as::<DenseFusionArch>(dir, device)?,
                ))),
                Network::ThreeStreamPose => Some(PoseRun::ThreeStream(Box::new(
                    posekit_models::dense_pose::Trained::load_as::<ThreeStreamPoseArch>(
                        dir, device,
                    )?,
                ))),
                Network::MultitaskVgg => Some(PoseRun::MultitaskVgg(Box::new(
                    posekit_models::multitask_vgg::Trained::load(dir, device)?,
                ))),
                Network::KeypointVoting => Some(PoseRun::KeypointVoting(Box::new(
                    posekit_models::keypoint_voting::Trained::load(dir, device)?,
                ))),
                Network::CenterVoting => Some(PoseRun::CenterVoting(Box::new(
                    posekit_models::center_voting::Trained::load(dir, device)?,
                ))),
                _ => None,
            };
            match (seg, run) {
                (Some(s), _) if segmenter.is_none() => segmenter = Some((*network, s)),
                (None, Some(p)) if pose.is_none() => pose = Some((*network, p)),
                (Some(_), _) | (None, Some(_)) => {
                    return Err(chain(format!(
                        "{}: a second {} run; give one segmenter and one pose run",
                        dir.display(),
                        if matches!(network, Network::RgbdUnet | Network::ThreeStreamSeg) {
                            "segmentation"
                        } else {
                            "pose"
                        }
                    )));
                }
                (None, None) => {
                    return Err(chain(format!(
                        "{}: the {} network does not estimate poses; give a segmenter (rgbd-unet, \
                         three-stream-seg) and a pose run (densefusion, three-stream-pose, \
                         multitask-vgg), or a keypoint-voting or center-voting run",
                        dir.display(),
                        network.name()
                    )));
                }
            }
        }
        let Some(pose) = pose else {
            return Err(chain(
                "no pose run: add one of densefusion, three-stream-pose, multitask-vgg, \
                 keypoint-voting, center-voting"
                    .into(),
            ));
        };
        let from_mask = matches!(
            pose.0,
            Network::Densefusion | Network::ThreeStreamPose | Network::MultitaskVgg
        );
        match (&segmenter, from_mask) {
            (None, true) => Err(chain(format!(
                "a {} run estimates from masks: add a segmentation run (rgbd-unet or \
                 three-stream-seg)",
                pose.0.name()
            ))),
            (Some(s), false) => Err(chain(format!(
                "a {} run finds its objects itself: drop the {} run",
                pose.0.name(),
                s.0.name()
            ))),
            _ => Ok(Self {
                segmenter,
                pose,
                min_region_pixels: 100,
            }),
        }
    }

    /// The networks of the chain, segmenter first.
    pub fn networks(&self) -> Vec<Network> {
        self.segmenter
            .iter()
            .map(|s| s.0)
            .chain([self.pose.0])
            .collect()
    }

    /// Whether some stage's input includes depth.
    pub fn needs_depth(&self) -> bool {
        self.networks().into_iter().any(Network::needs_depth)
    }

    /// The object ids the pose run estimates.
    pub fn object_ids(&self) -> &[u32] {
        self.pose.1.class_ids()
    }

    /// The poses of the objects in `frame`, its image id `im_id` (for
    /// messages).
    ///
    /// # Errors
    /// A frame without depth where a stage needs it, a depth image of
    /// another size than the colour image, or a stage's failure.
    pub fn estimate(&self, frame: &UserFrame, im_id: u32, device: &Device) -> Result<Estimated> {
        let (w, h) = (frame.rgb.width() as usize, frame.rgb.height() as usize);
        let depth = match &frame.depth {
            Some(d) if (d.width, d.height) != (w, h) => {
                return Err(PipelineError::Stage {
                    stage: "frame",
                    reason: format!(
                        "image {im_id}: depth is {}×{}, colour {w}×{h}",
                        d.width, d.height
                    ),
                });
            }
            Some(d) => d.clone(),
            None if self.needs_depth() => {
                return Err(PipelineError::Stage {
                    stage: "frame",
                    reason: format!(
                        "image {im_id}: no depth image, and a {} run needs one (--depth)",
                        self.networks()
                            .into_iter()
                            .find(|n| n.needs_depth())
                            .map_or("", Network::name)
                    ),
                });
            }
            None => DepthImage {
                width: w,
                height: h,
                data: vec![0; w * h],
            },
        };
        let mut full = Frame {
            scene_id: 0,
            im_id,
            rgb: frame.rgb.clone(),
            depth,
            depth_scale: frame.depth_scale,
            intrinsics: frame.intrinsics,
            instances: Vec::new(),
        };
        let t0 = Instant::now();
        if let Some((_, seg)) = &self.segmenter {
            let ids = seg.object_map(&full, device)?;
            let known = self.pose.1.class_ids();
            full.instances =
                posekit_data::targets::label_regions(&ids, w, h, self.min_region_pixels)
                    .into_iter()
                    .filter(|r| known.contains(&r.obj_id))
                    .map(|r| Instance::of_mask(r.obj_id, r.mask))
                    .collect();
        }
        let segmentation_s = t0.elapsed().as_secs_f64();
        let t1 = Instant::now();
        let estimates = self.pose.1.estimate(&full, device)?;
        Ok(Estimated {
            estimates,
            segmentation_s,
            pose_s: t1.elapsed().as_secs_f64(),
        })
    }
}
