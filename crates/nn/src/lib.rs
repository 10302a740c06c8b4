//! # posekit-nn
//!
//! Network building blocks shared by posekit's models, on burn 0.22's
//! backend-erased API. Library code never names a backend; tests run on
//! `flex` ([`testing::test_device`]).
#![warn(missing_docs)]

pub mod blocks;
pub mod testing;
