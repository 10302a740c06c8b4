//! Whole-network numerical parity with PyTorch: each network's twin
//! (`scripts/bench_torch_*.py`, the module the benchmarks time) at a small
//! configuration, with weights from one formula, one batch, and the
//! reference's eval-mode outputs, train-mode loss terms and gradients
//! (`scripts/gen_network_fixtures.py`). Each test loads the weights through
//! `posekit_nn::weights::load_torch` and requires every tensor within
//! [`fixture::TOLERANCE`] relative; each network also has a test that one
//! weight off by 1e-3 is caught. Every test runs on posekit's kernels and
//! again on burn's (`posekit_nn::ops::ConvKernels::Burn`), so that a
//! difference of one of posekit's kernels shows as the first run failing
//! alone.
//!
//! `PARITY_EXPLORE=1 cargo test --test network_parity -- --nocapture`
//! prints every comparison's relative error without failing on any, to
//! investigate a difference.

mod fixture;
#[path = "../../../nn/tests/common/torch_fixture.rs"]
mod torch_fixture;

mod center_voting;
mod dense_pose;
mod keypoint_voting;
mod multitask_vgg;
mod rgbd_classifier;
mod segmentation;
mod wrong_checkpoints;
