//! What a network on DenseFusion's scheme is: its inputs and the trait
//! the training and inference code runs it through.

use burn::module::Module;
use burn::tensor::{Device, Int, Tensor, TensorData};

use super::estimator::PoseNetOutput;
use super::refiner::PoseRefineNet;

/// The inputs of a per-point pose estimator for one batch of crops.
#[derive(Debug, Clone)]
pub struct DensePoseInput {
    /// ImageNet-normalised crops `[B, 3, H, W]`.
    pub image: Tensor<4>,
    /// The object's mask in each crop, 1 inside and 0 outside,
    /// `[B, 1, H, W]`; only networks with [`DensePoseModel::uses_mask`]
    /// read it.
    pub mask: Option<Tensor<4>>,
    /// Chosen points, camera frame, metres, `[B, N, 3]`.
    pub points: Tensor<3>,
    /// Their crop pixel indices `[B, N]`.
    pub choose: Tensor<2, Int>,
    /// Class index of each sample `[B]`.
    pub obj: Tensor<1, Int>,
}

impl DensePoseInput {
    /// The same batch as plain (non-recording) tensors.
    pub fn inner(&self) -> Self {
        Self {
            image: self.image.clone().inner(),
            mask: self.mask.clone().map(Tensor::inner),
            points: self.points.clone().inner(),
            choose: self.choose.clone().inner(),
            obj: self.obj.clone().inner(),
        }
    }
}

/// A network that trains and runs on DenseFusion's schedule: a per-point
/// estimator with DenseFusion's outputs (a quaternion, a translation
/// offset and a confidence per point) and DenseFusion's refiner.
/// Implemented by [`DenseFusion`](crate::densefusion::DenseFusion) (the UAV-system paper) and the three-stream CBAM pose
/// network ([`crate::three_stream_pose::ThreeStreamPose`]).
pub trait DensePoseModel: Module {
    /// Whether the estimator reads [`DensePoseInput::mask`].
    fn uses_mask(&self) -> bool;

    /// Per-point hypotheses.
    ///
    /// # Panics
    /// On inconsistent shapes, or a missing mask for a network that reads
    /// it (a caller's bug: the data pipeline builds the batch).
    fn hypotheses(&self, input: DensePoseInput) -> PoseNetOutput;

    /// The iterative refiner.
    fn refiner(&self) -> &PoseRefineNet;
}

/// Object class indices as a tensor (helper for callers holding `usize`s).
pub fn object_indices(obj: &[usize], device: &Device) -> Tensor<1, Int> {
    Tensor::from_data(
        TensorData::new(obj.iter().map(|&o| o as i64).collect(), [obj.len()]),
        device,
    )
}
