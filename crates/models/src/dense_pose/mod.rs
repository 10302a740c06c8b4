//! What the networks on DenseFusion's scheme share (DenseFusion and the
//! three-stream CBAM pose network, which extends DenseFusion's estimator):
//! the colour stream, the per-point estimator and the iterative refiner;
//! at inference, instances cropped from an RGB-D frame with their points,
//! the estimator's most confident hypothesis refined, and a trained run
//! loaded from its directory.

mod color_stream;
mod estimator;
mod heads;
mod input;
mod network;
mod refiner;
mod released;
mod trained;

pub use color_stream::{ColorStream, ColorStreamConfig, ColorStreamVariant, PspUpsample};
pub use estimator::{
    BestHypotheses, DenseFusionPoseNet, DenseFusionPoseNetConfig, PoseNetOutput, best_hypotheses,
    gather_pixels,
};
pub use network::{DensePoseInput, DensePoseModel, object_indices};
pub use refiner::{PoseBatch, PoseRefineNet, PoseRefineNetConfig, PoseRefineOutput};
pub use released::{
    RELEASED_BINS, ReleasedBlock, ReleasedPsp, ReleasedResNet, ReleasedTrunk,
    released_estimator_remap,
};

pub use input::{AdaptivePoints, InputSpec, PoseCropConfig, PoseSample, crop_sample, stack_inputs};
pub use trained::{
    DensePoseArch, INFERENCE_BATCH, NoPose, PoseEstimate, PoseRun, PoseSetup, RgbdView, Trained,
    estimate_queries, host_poses, run_network,
};
