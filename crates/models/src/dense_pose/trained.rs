//! Running a network on DenseFusion's scheme: the estimator's most
//! confident hypothesis per object, refined, for each object's mask in an
//! RGB-D view; and a trained run loaded from its directory.

use std::path::Path;

use burn::tensor::{Device, Tensor};
use nalgebra::Vector3;
use posekit_data::DatasetError;
use posekit_data::bop::{Frame, Instance};
use posekit_data::image_io::{DepthImage, Mask, RgbImage};
use posekit_geometry::{DepthScale, Intrinsics, Pose};
use rand::SeedableRng;
use rand::rngs::StdRng;
use serde::{Deserialize, Serialize};

use super::estimator::best_hypotheses;
use super::input::{InputSpec, PoseCropConfig, PoseSample, crop_sample, stack_inputs};
use super::network::{DensePoseInput, DensePoseModel};
use super::refiner::PoseBatch;
use crate::decode_error::{DecodeError, host_values};
use crate::run::{Estimate, RunError, RunFiles};
use posekit_nn::ConfigError;

/// Samples per inference batch.
pub const INFERENCE_BATCH: usize = 16;

/// The architecture section of a run on DenseFusion's schedule: what
/// builds the network once the object count is known.
pub trait DensePoseArch:
    Clone + std::fmt::Debug + Serialize + serde::de::DeserializeOwned + Send + Sync + 'static
{
    /// The network.
    type Model: DensePoseModel;
    /// Builds the network for `num_objects` classes.
    ///
    /// # Errors
    /// An inconsistent architecture (named).
    fn build(&self, num_objects: usize, device: &Device) -> Result<Self::Model, ConfigError>;
    /// The name runs of this network are stored under (`config.json`'s
    /// task kind, in error messages).
    fn kind() -> &'static str;
}

/// A colour-and-depth view to estimate poses in.
#[derive(Debug, Clone, Copy)]
pub struct RgbdView<'a> {
    /// Colour.
    pub rgb: &'a RgbImage,
    /// Raw depth, the colour image's size (0 = missing).
    pub depth: &'a DepthImage,
    /// Raw depth → metres.
    pub depth_scale: DepthScale,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
}

impl<'a> RgbdView<'a> {
    /// The view of `frame`'s images and camera.
    pub fn of(frame: &'a Frame) -> Self {
        Self {
            rgb: &frame.rgb,
            depth: &frame.depth,
            depth_scale: frame.depth_scale,
            intrinsics: frame.intrinsics,
        }
    }

    /// A frame of the view's images and camera with `instances` (scene and
    /// image ids 0).
    pub fn frame(&self, instances: Vec<Instance>) -> Frame {
        Frame {
            scene_id: 0,
            im_id: 0,
            rgb: self.rgb.clone(),
            depth: self.depth.clone(),
            depth_scale: self.depth_scale,
            intrinsics: self.intrinsics,
            instances,
        }
    }
}

/// An estimated pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseEstimate {
    /// The refined pose, object → camera, metres.
    pub pose: Pose,
    /// The estimator's pose before refinement.
    pub estimator_pose: Pose,
    /// Confidence of the chosen hypothesis, in `(0, 1)`.
    pub confidence: f64,
}

/// Why an object got no pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NoPose {
    /// The mask is empty.
    EmptyMask,
    /// Fewer visible pixels with depth under the mask than the run's
    /// `min_points`.
    TooFewPoints {
        /// Pixels with depth.
        valid: usize,
        /// Needed.
        needed: usize,
    },
}

impl std::fmt::Display for NoPose {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            NoPose::EmptyMask => f.write_str("the mask is empty"),
            NoPose::TooFewPoints { valid, needed } => write!(
                f,
                "{valid} visible pixels have depth; at least {needed} are needed"
            ),
        }
    }
}

/// The estimator's and (with iterations) the refiner's poses of a batch.
#[derive(Debug, Clone)]
pub struct PoseRun {
    /// The most confident hypothesis of each sample.
    pub estimator: PoseBatch,
    /// Its confidence, `[B]`.
    pub confidence: Tensor<1>,
    /// After the refiner's iterations (`None` with none).
    pub refined: Option<PoseBatch>,
}

/// Runs `model` on `input`: the most confident hypothesis of each sample,
/// then `refine_iterations` of the refiner (0 skips it).
pub fn run_network<M: DensePoseModel>(
    model: &M,
    input: DensePoseInput,
    refine_iterations: usize,
) -> PoseRun {
    let (points, obj) = (input.points.clone(), input.obj.clone());
    let est = model.hypotheses(input);
    let best = best_hypotheses(&est, points.clone());
    let estimator = PoseBatch {
        rotation: best.rotation,
        translation: best.translation,
    };
    let refined = (refine_iterations > 0).then(|| {
        model.refiner().refine(
            points,
            est.color_embedding,
            obj,
            estimator.clone(),
            refine_iterations,
        )
    });
    PoseRun {
        estimator,
        confidence: best.confidence,
        refined,
    }
}

/// Host copies of a batch of poses.
///
/// # Errors
/// When the tensors cannot be read back.
pub fn host_poses(pose: PoseBatch) -> Result<Vec<Pose>, DecodeError> {
    let r: Vec<f32> = host_values(pose.rotation.into_data(), "rotations")?;
    let t: Vec<f32> = host_values(pose.translation.into_data(), "translations")?;
    Ok(r.chunks(9)
        .zip(t.chunks(3))
        .map(|(r, t)| {
            let m = nalgebra::Matrix3::from_fn(|a, b| f64::from(r[a * 3 + b]));
            Pose::new(
                nalgebra::Rotation3::from_matrix(&m),
                Vector3::new(f64::from(t[0]), f64::from(t[1]), f64::from(t[2])),
            )
        })
        .collect())
}

/// What running a network on DenseFusion's scheme takes besides its
/// weights: the run's objects, crops and refinement iterations.
#[derive(Debug, Clone, Copy)]
pub struct PoseSetup<'a> {
    /// Object id of each class.
    pub class_ids: &'a [u32],
    /// Cropping and point counts of the run.
    pub crop: &'a PoseCropConfig,
    /// Refinement iterations (0: the estimator alone).
    pub refine_iterations: usize,
}

fn input_error(field: &'static str, reason: String) -> RunError {
    RunError::Data(DatasetError::Config { field, reason })
}

/// The pose of each `(mask, object id)` query in `view` by `model`, or why
/// it has none, in query order. The queries are cropped as in training
/// and run in batches of [`INFERENCE_BATCH`], with a fixed seed per batch
/// for the points drawn, so the same view gives the same poses.
///
/// # Errors
/// A depth image or mask of another size than the colour image, invalid
/// intrinsics, an object the run does not know, or a non-finite estimate.
pub fn estimate_queries<M: DensePoseModel>(
    model: &M,
    setup: PoseSetup<'_>,
    view: &RgbdView<'_>,
    queries: &[(&Mask, u32)],
    device: &Device,
) -> Result<Vec<Result<PoseEstimate, NoPose>>, RunError> {
    let (w, h) = (view.rgb.width() as usize, view.rgb.height() as usize);
    if (view.depth.width, view.depth.height) != (w, h) {
        return Err(input_error(
            "depth",
            format!(
                "{}×{} does not match the {w}×{h} colour image",
                view.depth.width, view.depth.height
            ),
        ));
    }
    view.intrinsics
        .validate()
        .map_err(|e| input_error("intrinsics", e.to_string()))?;
    let mut instances = Vec::with_capacity(queries.len());
    let mut classes = Vec::with_capacity(queries.len());
    for (k, (mask, obj_id)) in queries.iter().enumerate() {
        if (mask.width, mask.height) != (w, h) {
            return Err(input_error(
                "mask",
                format!(
                    "mask {k} is {}×{}, the image {w}×{h}",
                    mask.width, mask.height
                ),
            ));
        }
        let class = setup
            .class_ids
            .iter()
            .position(|id| id == obj_id)
            .ok_or_else(|| {
                input_error(
                    "obj_id",
                    format!(
                        "object {obj_id} is not one of the run's objects {:?}",
                        setup.class_ids
                    ),
                )
            })?;
        classes.push(class);
        instances.push(Instance::of_mask(*obj_id, (*mask).clone()));
    }
    let frame = view.frame(instances);
    let crop = setup.crop;
    let mut out: Vec<Result<PoseEstimate, NoPose>> = vec![Err(NoPose::EmptyMask); queries.len()];
    let mut samples: Vec<PoseSample> = Vec::new();
    let mut slots = Vec::new();
    for (k, &class) in classes.iter().enumerate() {
        match crop_sample(&frame, k, class, crop)? {
            None => {}
            Some(s) if s.frame_points < crop.min_points || s.pixels.is_empty() => {
                out[k] = Err(NoPose::TooFewPoints {
                    valid: if s.pixels.is_empty() {
                        0
                    } else {
                        s.frame_points
                    },
                    needed: crop.min_points,
                });
            }
            Some(s) => {
                samples.push(s);
                slots.push(k);
            }
        }
    }
    let spec = InputSpec {
        num_points: crop.num_points,
        adaptive: crop.adaptive_points,
        with_mask: model.uses_mask(),
    };
    let mut done = 0;
    for (b, chunk) in samples.chunks(INFERENCE_BATCH).enumerate() {
        let mut rng = StdRng::seed_from_u64(b as u64);
        let refs: Vec<&PoseSample> = chunk.iter().collect();
        let input = stack_inputs(&refs, crop.crop_size, spec, &mut rng, device);
        let run = run_network(model, input, setup.refine_iterations);
        let confidence: Vec<f32> = host_values(run.confidence.into_data(), "confidences")?;
        let estimator = host_poses(run.estimator)?;
        let refined = match run.refined {
            Some(r) => host_poses(r)?,
            None => estimator.clone(),
        };
        for j in 0..chunk.len() {
            let estimate = PoseEstimate {
                pose: refined[j],
                estimator_pose: estimator[j],
                confidence: f64::from(confidence[j]),
            };
            if !(estimate.pose.is_finite() && estimate.confidence.is_finite()) {
                return Err(RunError::Decode(DecodeError::Tensor {
                    what: "pose estimates",
                    reason: format!("non-finite estimate for query {}", slots[done + j]),
                }));
            }
            out[slots[done + j]] = Ok(estimate);
        }
        done += chunk.len();
    }
    Ok(out)
}

/// The part of a run's `config.json` task section on DenseFusion's
/// schedule that running the network needs (the training crate writes
/// more).
#[derive(Debug, Clone, Deserialize)]
#[serde(bound(deserialize = "A: DensePoseArch"))]
struct SavedNetwork<A> {
    model: A,
    crop: PoseCropConfig,
    schedule: SavedSchedule,
    class_ids: Vec<u32>,
}

/// The schedule's inference setting.
#[derive(Debug, Clone, Copy, Deserialize)]
struct SavedSchedule {
    refine_iterations: usize,
}

/// A trained network on DenseFusion's scheme (DenseFusion, the three-stream
/// CBAM pose network) with what its run knows.
///
/// ```no_run
/// use std::path::Path;
///
/// use burn::tensor::Device;
/// use posekit_data::bop::BopDataset;
/// use posekit_models::DenseFusion;
/// use posekit_models::dense_pose::Trained;
/// use posekit_models::densefusion::DenseFusionArch;
///
/// # fn main() -> Result<(), Box<dyn std::error::Error>> {
/// let device = Device::flex();
/// let frame = BopDataset::open("data")?.scene("test", 0)?.load_frame(0)?;
/// // A run of `posekit train densefusion --out runs/df` (a three-stream-pose
/// // run loads the same way, as `Trained::<ThreeStreamPose>` with
/// // `ThreeStreamPoseArch`); the frame's instance masks say where the
/// // objects are.
/// let trained = Trained::<DenseFusion>::load_as::<DenseFusionArch>(Path::new("runs/df"), &device)?;
/// for e in trained.estimate(&frame, &device)? {
///     println!("object {}: {:?} (confidence {:.2})", e.obj_id, e.pose, e.score);
/// }
/// # Ok(())
/// # }
/// ```
#[derive(Debug)]
pub struct Trained<M> {
    /// The network (best checkpoint, or the latest without validation).
    pub model: M,
    /// Object id of each class.
    pub class_ids: Vec<u32>,
    /// Cropping and point counts of the run.
    pub crop: PoseCropConfig,
    /// Refinement iterations at inference (the run's schedule).
    pub refine_iterations: usize,
}

impl<M: DensePoseModel> Trained<M> {
    /// Loads the best checkpoint of the run in directory `run` (falling
    /// back to the latest) onto `device`; `A` is the run's architecture
    /// section (its network kind).
    ///
    /// # Errors
    /// When the directory, its `config.json` or its weights are missing or
    /// do not fit one another.
    pub fn load_as<A: DensePoseArch<Model = M>>(
        run: &Path,
        device: &Device,
    ) -> Result<Self, RunError> {
        let files = RunFiles::open(run)?;
        let task: SavedNetwork<A> = files.read_task(A::kind())?;
        task.crop
            .validate()
            .map_err(|e| files.config_error(e.to_string()))?;
        let model = task
            .model
            .build(task.class_ids.len(), device)
            .map_err(|e| files.config_error(e.to_string()))?;
        Ok(Self {
            model: files.load_best_weights(model)?,
            class_ids: task.class_ids,
            crop: task.crop,
            refine_iterations: task.schedule.refine_iterations,
        })
    }

    /// What [`estimate_queries`] needs of this run.
    pub fn setup(&self) -> PoseSetup<'_> {
        PoseSetup {
            class_ids: &self.class_ids,
            crop: &self.crop,
            refine_iterations: self.refine_iterations,
        }
    }

    /// The pose of each `(mask, object id)` query in `view`, or why it has
    /// none ([`estimate_queries`]).
    ///
    /// # Errors
    /// As [`estimate_queries`].
    pub fn estimate_masks(
        &self,
        view: &RgbdView<'_>,
        queries: &[(&Mask, u32)],
        device: &Device,
    ) -> Result<Vec<Result<PoseEstimate, NoPose>>, RunError> {
        estimate_queries(&self.model, self.setup(), view, queries, device)
    }

    /// The pose of every instance of `frame` that is one of the run's
    /// objects and has a mask (from a segmenter, or the dataset's
    /// annotation); the score is the estimator's confidence.
    ///
    /// # Errors
    /// As [`estimate_queries`].
    pub fn estimate(&self, frame: &Frame, device: &Device) -> Result<Vec<Estimate>, RunError> {
        let queries: Vec<(&Mask, u32)> = frame
            .instances
            .iter()
            .filter(|i| self.class_ids.contains(&i.obj_id))
            .filter_map(|i| Some((i.mask_visib.as_ref().or(i.mask.as_ref())?, i.obj_id)))
            .collect();
        let view = RgbdView::of(frame);
        Ok(self
            .estimate_masks(&view, &queries, device)?
            .into_iter()
            .zip(&queries)
            .filter_map(|(p, &(_, obj_id))| {
                p.ok().map(|p| Estimate {
                    obj_id,
                    pose: p.pose,
                    score: p.confidence,
                })
            })
            .collect())
    }
}
