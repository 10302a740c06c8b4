//! SSD300 (Liu et al., ECCV 2016, <https://arxiv.org/abs/1512.02325>), the
//! detector of the UAV vision system (the UAV-system paper),
//! laid out as torchvision's `ssd300_vgg16`.
//!
//! The network is the VGG16 base of [`posekit_nn::backbones::SsdVggBase`]
//! (`pool3` in ceil mode, `pool5` 3×3/1, `fc6` dilated 6, `fc7` 1×1), the
//! L2-normalised `conv4_3` with a learned per-channel scale (initialised to
//! 20), four extra blocks (1×1 reduction, then a 3×3 convolution), and on
//! each of the six maps (38, 19, 10, 5, 3, 1 for a 300×300 input) a 3×3
//! classification and a 3×3 box-regression convolution for 4, 6, 6, 6, 4, 4
//! default boxes per cell: 8732 in all.
//!
//! The pieces around the network are separate, pure and tested on their
//! own: [`priors`] (the default boxes), [`coder`] (centre-size offsets with
//! variances 0.1/0.2), [`matcher`] (IoU 0.5, every ground truth keeps its
//! best prior) and [`postprocess()`] (softmax, decoding, per-class top-k and
//! NMS). The multibox loss with 3:1 hard-negative mining is
//! [`posekit_nn::losses::MultiboxLoss`].
//!
//! **torchvision checkpoints.** [`Ssd300::torch_layout`](posekit_nn::weights::TorchWeights::torch_layout) maps every key of
//! torchvision's `ssd300_vgg16` state dict onto this module (a fixed table:
//! torchvision numbers its `Sequential`s over activations and pools too), so
//! `Ssd300::load_torch` takes a torchvision checkpoint as it is. With 91
//! classes both have 35,641,826 parameters (tested against the key list and
//! shapes of torchvision 0.29). To start from ImageNet instead, load a
//! torchvision VGG16 checkpoint into the base alone:
//! `net.backbone.base.load_torch(path, &LoadOptions { allow_missing: true, ..Default::default() })`
//! (its 13 convolutions load; `fc6`/`fc7` keep their initialisation).
//!
//! \[VAGUE\] in the UAV-system paper: the SSD variant, backbone,
//! classes and default boxes. posekit takes SSD300 on VGG16 with
//! torchvision's defaults (scales 0.07 … 1.05, steps 8 … 300, image mean and
//! the 0–255 input range), so a torchvision checkpoint detects as it does in
//! torchvision. `width_divisor` and `batch_norm` (\[EXT\]) give the
//! reduced-width base that CPU-budget configs train from scratch.

//!
//! **Running a trained run.** [`Trained`] loads a run directory of
//! `posekit train ssd` and detects boxes in an image of any size: resized
//! to 300×300, or tile by tile ([`tiling`]) for a frame larger than a tile.

pub mod classes;
pub mod coder;
pub mod matcher;
mod model;
pub mod postprocess;
pub mod priors;
pub mod tiling;
mod trained;

pub use classes::DetectionClasses;
pub use coder::BoxCoder;
pub use matcher::{MatchConfig, SsdTargets, match_priors};
pub use model::{
    Ssd300, Ssd300Backbone, Ssd300Config, SsdError, SsdExtraBlock, SsdHead, SsdOutput,
};
pub use postprocess::{PostprocessConfig, postprocess};
pub use priors::{DefaultBoxConfig, DefaultBoxes};
pub use trained::{
    INPUT_SIZE, SsdArch, Trained, detect_batch, image_tensor, input_rgb, ssd300_priors,
};
