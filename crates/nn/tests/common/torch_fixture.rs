//! The PyTorch fixtures of `scripts/gen_torch_fixtures.py` (and
//! `gen_ssd_fixtures.py`): weights rebuilt from the shared formula and
//! written under torch's keys, the committed outputs, and the comparison.
//! Shared by posekit-nn's and posekit-models' parity tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use burn::tensor::{Device, Tensor, TensorData};
use posekit_nn::weights::{LoadOptions, LoadReport, TorchWeights};
use safetensors::tensor::{Dtype, TensorView};

pub fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/torch")
}

pub struct Fixture {
    /// Weights file under torch's keys.
    pub weights: tempfile::TempPath,
    pub outputs: HashMap<String, (Vec<usize>, Vec<f32>)>,
    pub input: Vec<usize>,
}

pub fn formula(n: usize, ti: usize, scale: f64, offset: f64) -> Vec<f32> {
    (0..n)
        .map(|e| (offset + scale * (0.37 * e as f64 + 1.3 * ti as f64 + 0.1).sin()) as f32)
        .collect()
}

pub fn input(shape: [usize; 4], device: &Device) -> Tensor<4> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n)
        .map(|e| (0.11 * e as f64 + 0.5).sin() as f32)
        .collect();
    Tensor::from_data(TensorData::new(v, shape), device)
}

/// A JSON array of dimensions.
pub fn shape_of(v: &serde_json::Value) -> Vec<usize> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|d| d.as_u64().unwrap() as usize)
        .collect()
}

/// Every weight of a `keys.json` (its `tensors`: `[key, shape, scale,
/// offset]` in state-dict order) rebuilt from [`formula`].
pub fn formula_weights(keys: &serde_json::Value) -> Vec<(String, Vec<usize>, Vec<f32>)> {
    keys["tensors"]
        .as_array()
        .unwrap()
        .iter()
        .enumerate()
        .map(|(ti, e)| {
            let shape = shape_of(&e[1]);
            let n = shape.iter().product::<usize>().max(1);
            let v = formula(n, ti, e[2].as_f64().unwrap(), e[3].as_f64().unwrap());
            (e[0].as_str().unwrap().to_string(), shape, v)
        })
        .collect()
}

/// `(key, shape, values)` in a temporary `.safetensors`.
pub fn write_f32_safetensors(tensors: &[(String, Vec<usize>, Vec<f32>)]) -> tempfile::TempPath {
    let bytes: Vec<Vec<u8>> = tensors
        .iter()
        .map(|(_, _, v)| v.iter().flat_map(|f| f.to_le_bytes()).collect())
        .collect();
    let views: Vec<(String, TensorView<'_>)> = tensors
        .iter()
        .zip(&bytes)
        .map(|((k, s, _), b)| {
            (
                k.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        })
        .collect();
    let file = tempfile::Builder::new()
        .suffix(".safetensors")
        .tempfile()
        .unwrap();
    safetensors::serialize_to_file(views, None, file.path()).unwrap();
    file.into_temp_path()
}

pub fn load_fixture(name: &str) -> Fixture {
    let dir = fixture_dir();
    let keys: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join(format!("{name}.keys.json"))).unwrap(),
    )
    .unwrap();
    let weights = write_f32_safetensors(&formula_weights(&keys));
    let bytes = std::fs::read(dir.join(format!("{name}.safetensors"))).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let outputs = st
        .tensors()
        .into_iter()
        .map(|(k, v)| {
            let f: Vec<f32> = v
                .data()
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                .collect();
            (k, (v.shape().to_vec(), f))
        })
        .collect();
    // Fixtures whose input is not one `[B, C, H, W]` tensor have none.
    let input = keys["meta"]["input"]
        .as_array()
        .map(|a| a.iter().map(|d| d.as_u64().unwrap() as usize).collect())
        .unwrap_or_default();
    Fixture {
        weights,
        outputs,
        input,
    }
}

impl Fixture {
    pub fn input(&self, device: &Device) -> Tensor<4> {
        input(self.input.clone().try_into().unwrap(), device)
    }

    pub fn check<const D: usize>(&self, name: &str, ours: Tensor<D>) {
        let (shape, want) = &self.outputs[name];
        assert_eq!(&ours.dims().to_vec(), shape, "{name}: shape");
        let got: Vec<f32> = ours.into_data().convert::<f32>().try_into_vec().unwrap();
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let err = got
            .iter()
            .zip(want)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(
            err <= 1e-4 * scale,
            "{name}: max |ours − torch| = {err:e} > 1e-4 · {scale:e}"
        );
    }
}

pub fn loaded<M: TorchWeights>(mut module: M, fx: &Fixture) -> (M, LoadReport) {
    let report = module
        .load_torch(&fx.weights, &LoadOptions::default())
        .unwrap();
    (module, report)
}

pub fn device() -> Device {
    Device::flex()
}
