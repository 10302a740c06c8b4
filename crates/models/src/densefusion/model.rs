//! DenseFusion: the estimator and the refiner as one module.

use burn::module::Module;

use crate::dense_pose::{
    DenseFusionPoseNet, DensePoseInput, DensePoseModel, PoseNetOutput, PoseRefineNet,
};

/// The estimator and the refiner as one module (one checkpoint). The
/// refiner trains in its own phase (see posekit-train's DenseFusion task).
#[derive(Module, Debug)]
pub struct DenseFusion {
    /// The per-point pose estimator.
    pub estimator: DenseFusionPoseNet,
    /// The iterative refiner.
    pub refiner: PoseRefineNet,
}

impl DenseFusion {
    /// Pairs an estimator with a refiner.
    ///
    /// # Panics
    /// When they were built for different object counts.
    pub fn new(estimator: DenseFusionPoseNet, refiner: PoseRefineNet) -> Self {
        assert_eq!(
            estimator.num_objects, refiner.num_objects,
            "DenseFusion: the estimator and the refiner must have the same object count"
        );
        Self { estimator, refiner }
    }
}

impl DensePoseModel for DenseFusion {
    fn uses_mask(&self) -> bool {
        false
    }

    fn hypotheses(&self, input: DensePoseInput) -> PoseNetOutput {
        self.estimator
            .forward(input.image, input.points, input.choose, input.obj)
    }

    fn refiner(&self) -> &PoseRefineNet {
        &self.refiner
    }
}
