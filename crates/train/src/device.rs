//! Choosing the backend at run time.
//!
//! `flex` (burn's pure-Rust CPU backend) is always available and the
//! default; `ndarray` and `wgpu` come with this crate's features of the same
//! names (on by default), `cuda` with the `cuda` feature.

use std::fmt;
use std::str::FromStr;

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError};

/// A device a run can use, as named on the command line (`flex`, `ndarray`,
/// `wgpu`, `cuda`; `cuda:1` / `wgpu:1` pick a GPU by index).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(into = "String", try_from = "String")]
pub enum DeviceChoice {
    /// burn's `flex` CPU backend (threaded, SIMD).
    #[default]
    Flex,
    /// burn's `ndarray` CPU backend (deprecated upstream, slow convolutions).
    Ndarray,
    /// WebGPU through Vulkan/Metal/DX12 (lavapipe on machines without a GPU).
    Wgpu {
        /// Discrete GPU index; `None` = the default adapter.
        index: Option<usize>,
    },
    /// NVIDIA CUDA (feature `cuda`).
    Cuda {
        /// GPU index.
        index: usize,
    },
}

impl DeviceChoice {
    /// Every device name this build accepts.
    pub fn available_names() -> Vec<&'static str> {
        let mut names = vec!["flex"];
        if cfg!(feature = "ndarray") {
            names.push("ndarray");
        }
        if cfg!(feature = "wgpu") {
            names.push("wgpu");
        }
        if cfg!(feature = "cuda") {
            names.push("cuda");
        }
        names
    }

    /// The plain (inference) device. Training uses its `.autodiff()`.
    pub fn device(self) -> Result<Device> {
        let missing = |name: &str, feature: &str| TrainError::Device {
            name: name.to_string(),
            reason: format!(
                "not compiled in (build posekit-train with the `{feature}` feature); available: {}",
                Self::available_names().join(", ")
            ),
        };
        match self {
            DeviceChoice::Flex => Ok(Device::flex()),
            DeviceChoice::Ndarray => {
                #[cfg(feature = "ndarray")]
                {
                    #[allow(deprecated)]
                    Ok(Device::ndarray())
                }
                #[cfg(not(feature = "ndarray"))]
                Err(missing("ndarray", "ndarray"))
            }
            DeviceChoice::Wgpu { index } => {
                #[cfg(feature = "wgpu")]
                {
                    use burn::tensor::DeviceKind;
                    let kind = match index {
                        None => DeviceKind::DefaultDevice,
                        Some(i) => DeviceKind::DiscreteGpu(i),
                    };
                    Ok(Device::wgpu(kind))
                }
                #[cfg(not(feature = "wgpu"))]
                {
                    let _ = index;
                    Err(missing("wgpu", "wgpu"))
                }
            }
            DeviceChoice::Cuda { index } => {
                #[cfg(feature = "cuda")]
                {
                    Ok(Device::cuda(index))
                }
                #[cfg(not(feature = "cuda"))]
                {
                    let _ = index;
                    Err(missing("cuda", "cuda"))
                }
            }
        }
    }
}

impl fmt::Display for DeviceChoice {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            DeviceChoice::Flex => f.write_str("flex"),
            DeviceChoice::Ndarray => f.write_str("ndarray"),
            DeviceChoice::Wgpu { index: None } => f.write_str("wgpu"),
            DeviceChoice::Wgpu { index: Some(i) } => write!(f, "wgpu:{i}"),
            DeviceChoice::Cuda { index } => write!(f, "cuda:{index}"),
        }
    }
}

impl From<DeviceChoice> for String {
    fn from(d: DeviceChoice) -> String {
        d.to_string()
    }
}

impl TryFrom<String> for DeviceChoice {
    type Error = TrainError;

    fn try_from(s: String) -> Result<Self> {
        s.parse()
    }
}

impl FromStr for DeviceChoice {
    type Err = TrainError;

    fn from_str(s: &str) -> Result<Self> {
        let (name, index) = match s.split_once(':') {
            Some((n, i)) => {
                let i = i.parse::<usize>().map_err(|_| TrainError::Device {
                    name: s.to_string(),
                    reason: format!("`{i}` is not a device index"),
                })?;
                (n, Some(i))
            }
            None => (s, None),
        };
        match (name.to_ascii_lowercase().as_str(), index) {
            ("flex", None) => Ok(DeviceChoice::Flex),
            ("ndarray", None) => Ok(DeviceChoice::Ndarray),
            ("wgpu", index) => Ok(DeviceChoice::Wgpu { index }),
            ("cuda", index) => Ok(DeviceChoice::Cuda {
                index: index.unwrap_or(0),
            }),
            _ => Err(TrainError::Device {
                name: s.to_string(),
                reason: format!(
                    "unknown device; expected one of flex, ndarray, wgpu[:N], cuda[:N] (this build: {})",
                    Self::available_names().join(", ")
                ),
            }),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_prints_device_names() {
        for (text, choice) in [
            ("flex", DeviceChoice::Flex),
            ("ndarray", DeviceChoice::Ndarray),
            ("wgpu", DeviceChoice::Wgpu { index: None }),
            ("wgpu:1", DeviceChoice::Wgpu { index: Some(1) }),
            ("cuda:2", DeviceChoice::Cuda { index: 2 }),
        ] {
            assert_eq!(text.parse::<DeviceChoice>().unwrap(), choice);
            assert_eq!(choice.to_string(), text);
        }
        assert_eq!(
            "CUDA".parse::<DeviceChoice>().unwrap(),
            DeviceChoice::Cuda { index: 0 }
        );
        let err = "tpu".parse::<DeviceChoice>().unwrap_err().to_string();
        assert!(err.starts_with("device `tpu`: unknown device"), "{err}");
        let err = "cuda:x".parse::<DeviceChoice>().unwrap_err().to_string();
        assert_eq!(err, "device `cuda:x`: `x` is not a device index");
    }

    #[test]
    fn cuda_without_the_feature_is_a_clear_error() {
        if cfg!(feature = "cuda") {
            return;
        }
        let err = DeviceChoice::Cuda { index: 0 }.device().unwrap_err();
        assert!(
            err.to_string()
                .contains("not compiled in (build posekit-train with the `cuda` feature)"),
            "{err}"
        );
    }
}
