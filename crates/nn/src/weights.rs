//! Loading PyTorch (torchvision / timm) checkpoints into posekit's backbones.
//!
//! A checkpoint saved as `.safetensors` or `.pth`/`.pt` loads through
//! burn-store with PyTorch's conventions adapted (`weight`/`bias` of a batch
//! norm become `gamma`/`beta`, linear weights are transposed). Each backbone
//! says how torch's keys map onto its paths in one [`TorchLayout`]. A load
//! never leaves the module half-written: it loads into a copy and replaces
//! the module only on success. A module's enum is transparent in the keys
//! (torch has none): the fields of the variant in use sit under the field
//! holding the enum, in `.safetensors` as in `.pth` files. Shape mismatches
//! always fail; parameters the file lacks fail unless
//! [`LoadOptions::allow_missing`] is set. Only local files are read;
//! nothing downloads.

use std::fmt;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::store::{
    ApplyError, KeyRemapper, ModuleSnapshot, PyTorchToBurnAdapter, PytorchStore, SafetensorsStore,
};

/// How a checkpoint's keys map onto a module's parameter paths.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TorchLayout {
    /// `(regex, replacement)` pairs applied in order to every key of the file.
    pub remap: Vec<(String, String)>,
    /// Renumber list indices contiguously (torch `Sequential`s that number
    /// activations and pools too, e.g. VGG's `features.0, 2, 5, …`).
    pub contiguous_indices: bool,
}

impl TorchLayout {
    /// The module path that checkpoint key `key` loads into under
    /// [`Self::remap`] (the patterns applied in order, as a load does;
    /// `contiguous_indices` renumbering is not applied). For key-set tests
    /// and for debugging a layout.
    ///
    /// # Errors
    /// A pattern that is not a valid regular expression.
    pub fn remap_key(&self, key: &str) -> Result<String, String> {
        let remapper = KeyRemapper::from_patterns(
            self.remap
                .iter()
                .map(|(from, to)| (from.as_str(), to.as_str()))
                .collect(),
        )
        .map_err(|e| e.to_string())?;
        let mut out = key.to_string();
        for (pattern, replacement) in &remapper.patterns {
            out = pattern.replace_all(&out, replacement.as_str()).into_owned();
        }
        Ok(out)
    }
}

/// Backbones whose parameters load from a torchvision/timm checkpoint.
pub trait TorchWeights: Module + Clone {
    /// The key mapping for this backbone.
    fn torch_layout() -> TorchLayout;

    /// Loads a checkpoint, see the [module docs](self).
    fn load_torch(
        &mut self,
        path: &Path,
        options: &LoadOptions,
    ) -> Result<LoadReport, WeightsError> {
        load_torch(self, path, &Self::torch_layout(), options)
    }
}

/// Options of a load.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoadOptions {
    /// Accept a file that lacks some of the module's parameters (they keep
    /// their initialisation and are listed in [`LoadReport::missing`]).
    pub allow_missing: bool,
    /// For `.pth` files that nest the state dict (e.g. `"state_dict"`, `"model"`).
    pub top_level_key: Option<String>,
}

/// What a load did.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct LoadReport {
    /// Module paths that received a tensor.
    pub applied: Vec<String>,
    /// Module paths the file had no tensor for.
    pub missing: Vec<String>,
    /// File keys (after the remap) that matched no parameter, e.g. a
    /// classifier when loading a headless backbone.
    pub unused: Vec<String>,
    /// File keys with no counterpart by design: batch norm's
    /// `num_batches_tracked` counters.
    pub ignored: Vec<String>,
}

impl fmt::Display for LoadReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} tensors loaded, {} missing, {} unused, {} ignored",
            self.applied.len(),
            self.missing.len(),
            self.unused.len(),
            self.ignored.len()
        )?;
        for (what, keys) in [("missing", &self.missing), ("unused", &self.unused)] {
            if !keys.is_empty() {
                write!(f, "\n  {what}: {}", preview(keys))?;
            }
        }
        Ok(())
    }
}

fn preview(keys: &[String]) -> String {
    let shown: Vec<&str> = keys.iter().take(5).map(String::as_str).collect();
    let more = keys.len().saturating_sub(shown.len());
    if more > 0 {
        format!("{} … and {more} more", shown.join(", "))
    } else {
        shown.join(", ")
    }
}

/// One tensor whose shape differs between the module and the file.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShapeMismatch {
    /// Module path.
    pub key: String,
    /// Shape in the module.
    pub expected: Vec<usize>,
    /// Shape in the file.
    pub found: Vec<usize>,
}

/// Why a checkpoint did not load. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum WeightsError {
    /// The file does not exist.
    #[error("{path}: no such weights file")]
    NotFound {
        /// The file.
        path: PathBuf,
    },
    /// The extension is not one burn-store reads.
    #[error("{path}: unknown weights format (expected .safetensors, .pth or .pt)")]
    UnknownFormat {
        /// The file.
        path: PathBuf,
    },
    /// The file could not be parsed.
    #[error("{path}: cannot read the weights: {message}")]
    Read {
        /// The file.
        path: PathBuf,
        /// burn-store's message.
        message: String,
    },
    /// Tensors whose shapes differ from the module's.
    #[error("{path}: {} tensor(s) have the wrong shape, first `{}`: model {:?}, file {:?}", .mismatches.len(), .mismatches[0].key, .mismatches[0].expected, .mismatches[0].found)]
    ShapeMismatch {
        /// The file.
        path: PathBuf,
        /// Every mismatch (at least one).
        mismatches: Vec<ShapeMismatch>,
    },
    /// The file lacks parameters of the module.
    #[error("{path}: {} parameter(s) of the model are not in the file: {} (set allow_missing to load anyway)", .missing.len(), preview(.missing))]
    Missing {
        /// The file.
        path: PathBuf,
        /// Module paths without a tensor.
        missing: Vec<String>,
    },
    /// A remap pattern of the layout is not a valid regex.
    #[error("{path}: invalid remap pattern in the weights layout: {message}")]
    Layout {
        /// The file.
        path: PathBuf,
        /// The regex error.
        message: String,
    },
    /// Any other problem applying a tensor (dtype, adapter).
    #[error("{path}: cannot apply `{key}`: {message}")]
    Apply {
        /// The file.
        path: PathBuf,
        /// Module path.
        key: String,
        /// What went wrong.
        message: String,
    },
}

/// Loads `path` into `module` with `layout`; see the [module docs](self).
pub fn load_torch<M: Module + Clone>(
    module: &mut M,
    path: &Path,
    layout: &TorchLayout,
    options: &LoadOptions,
) -> Result<LoadReport, WeightsError> {
    let owned = || path.to_path_buf();
    if !path.is_file() {
        return Err(WeightsError::NotFound { path: owned() });
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let remapper = KeyRemapper::from_patterns(
        layout
            .remap
            .iter()
            .map(|(from, to)| (from.as_str(), to.as_str()))
            .collect(),
    )
    .map_err(|e| WeightsError::Layout {
        path: owned(),
        message: e.to_string(),
    })?;
    let mut candidate = module.clone();
    let read_err = |e: &dyn fmt::Display| WeightsError::Read {
        path: owned(),
        message: e.to_string(),
    };
    let result = match ext.as_deref() {
        Some("safetensors") => {
            // A PyTorch module has no enums: a variant's fields sit
            // directly under the field that holds the enum, as in `.pth`
            // files (burn-store skips variant names there by default).
            let mut store = SafetensorsStore::from_file(path)
                .with_from_adapter(PyTorchToBurnAdapter)
                .skip_enum_variants(true)
                .validate(false)
                .allow_partial(true)
                .map_indices_contiguous(layout.contiguous_indices)
                .remap(remapper);
            candidate.load_from(&mut store).map_err(|e| read_err(&e))?
        }
        Some("pth") | Some("pt") => {
            let mut store = PytorchStore::from_file(path)
                .validate(false)
                .allow_partial(true)
                .map_indices_contiguous(layout.contiguous_indices)
                .remap(remapper);
            if let Some(key) = &options.top_level_key {
                store = store.with_top_level_key(key);
            }
            candidate.load_from(&mut store).map_err(|e| read_err(&e))?
        }
        _ => return Err(WeightsError::UnknownFormat { path: owned() }),
    };
    let mut mismatches = Vec::new();
    for e in &result.errors {
        match e {
            ApplyError::ShapeMismatch {
                path: key,
                expected,
                found,
            } => mismatches.push(ShapeMismatch {
                key: key.clone(),
                expected: expected.to_vec(),
                found: found.to_vec(),
            }),
            ApplyError::DTypeMismatch { path: key, .. }
            | ApplyError::AdapterError { path: key, .. }
            | ApplyError::LoadError { path: key, .. } => {
                return Err(WeightsError::Apply {
                    path: owned(),
                    key: key.clone(),
                    message: e.to_string(),
                });
            }
        }
    }
    if !mismatches.is_empty() {
        return Err(WeightsError::ShapeMismatch {
            path: owned(),
            mismatches,
        });
    }
    let missing: Vec<String> = result.missing.iter().map(|(p, _)| p.clone()).collect();
    if !missing.is_empty() && !options.allow_missing {
        return Err(WeightsError::Missing {
            path: owned(),
            missing,
        });
    }
    let (ignored, unused) = result
        .unused
        .iter()
        .cloned()
        .partition(|k| k.ends_with("num_batches_tracked"));
    *module = candidate;
    Ok(LoadReport {
        applied: result.applied.clone(),
        missing,
        unused,
        ignored,
    })
}

/// Number of learned scalars of a module, as PyTorch's
/// `sum(p.numel() for p in model.parameters())`: batch-norm running
/// statistics are buffers, not parameters, and are left out (burn's
/// `Module::num_params` counts them).
pub fn parameter_count<M: Module>(module: &M) -> usize {
    module
        .collect(None, None, false)
        .iter()
        .filter(|t| !(t.name.ends_with(".running_mean") || t.name.ends_with(".running_var")))
        .map(|t| t.shape.num_elements())
        .sum()
}

/// All parameter paths of a module in visiting order (for key-list fixtures
/// and remap debugging).
pub fn parameter_paths<M: Module>(module: &M) -> Vec<String> {
    module
        .collect(None, None, false)
        .into_iter()
        .map(|t| t.name)
        .collect()
}

/// Every parameter path of a module with its shape, in visiting order
/// (batch-norm running statistics included, as torch's state dict).
pub fn parameter_shapes<M: Module>(module: &M) -> Vec<(String, Vec<usize>)> {
    module
        .collect(None, None, false)
        .into_iter()
        .map(|t| {
            let shape = t.shape.to_vec();
            (t.name, shape)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::blocks::{ConvNormAct, ConvNormActConfig};
    use crate::testing::test_device;
    use safetensors::tensor::{Dtype, TensorView};

    /// Writes `(key, shape)` tensors filled with `value` (and an i64
    /// `num_batches_tracked` where asked) to a temporary `.safetensors`.
    fn write(tensors: &[(&str, Vec<usize>, f32)], counter: Option<&str>) -> tempfile::TempPath {
        let mut data: Vec<(String, Vec<usize>, Dtype, Vec<u8>)> = tensors
            .iter()
            .map(|(k, s, v)| {
                let n: usize = s.iter().product();
                (
                    k.to_string(),
                    s.clone(),
                    Dtype::F32,
                    std::iter::repeat_n(v.to_le_bytes(), n).flatten().collect(),
                )
            })
            .collect();
        if let Some(k) = counter {
            data.push((
                k.to_string(),
                vec![],
                Dtype::I64,
                7i64.to_le_bytes().to_vec(),
            ));
        }
        let views: Vec<(String, TensorView<'_>)> = data
            .iter()
            .map(|(k, s, t, b)| (k.clone(), TensorView::new(*t, s.clone(), b).unwrap()))
            .collect();
        let file = tempfile::Builder::new()
            .suffix(".safetensors")
            .tempfile()
            .unwrap();
        safetensors::serialize_to_file(views, None, file.path()).unwrap();
        file.into_temp_path()
    }

    fn load_default(module: &mut ConvNormAct, path: &Path) -> Result<LoadReport, WeightsError> {
        load_torch(
            module,
            path,
            &TorchLayout::default(),
            &LoadOptions::default(),
        )
    }

    fn block() -> ConvNormAct {
        ConvNormActConfig::new(2, 3).init(&test_device())
    }

    fn torch_keys(conv_shape: Vec<usize>) -> Vec<(&'static str, Vec<usize>, f32)> {
        vec![
            ("conv.weight", conv_shape, 0.5),
            ("bn.weight", vec![3], 2.0),
            ("bn.bias", vec![3], 0.25),
            ("bn.running_mean", vec![3], 0.0),
            ("bn.running_var", vec![3], 1.0),
        ]
    }

    #[test]
    fn torch_batch_norm_names_load_and_counters_are_ignored() {
        let path = write(
            &torch_keys(vec![3, 2, 3, 3]),
            Some("bn.num_batches_tracked"),
        );
        let mut b = block();
        let report = load_default(&mut b, &path).unwrap();
        assert_eq!(report.applied.len(), 5);
        assert!(report.missing.is_empty() && report.unused.is_empty());
        assert_eq!(report.ignored, vec!["bn.num_batches_tracked".to_string()]);
        let bn = b.bn.as_ref().unwrap();
        let gamma: Vec<f32> = bn.gamma.val().into_data().try_into_vec().unwrap();
        assert_eq!(gamma, vec![2.0; 3]);
        let w: f32 = b.conv.weight.val().max().into_scalar();
        assert_eq!(w, 0.5);
    }

    #[test]
    fn a_shape_mismatch_fails_and_leaves_the_module_untouched() {
        let path = write(&torch_keys(vec![3, 2, 5, 5]), None);
        let mut b = block();
        let before: Vec<f32> = b.conv.weight.val().into_data().try_into_vec().unwrap();
        let err = load_default(&mut b, &path).unwrap_err();
        match &err {
            WeightsError::ShapeMismatch { mismatches, .. } => {
                assert_eq!(mismatches[0].key, "conv.weight");
                assert_eq!(mismatches[0].expected, vec![3, 2, 3, 3]);
                assert_eq!(mismatches[0].found, vec![3, 2, 5, 5]);
            }
            other => panic!("expected a shape mismatch, got {other}"),
        }
        assert!(err.to_string().contains("conv.weight"), "{err}");
        let after: Vec<f32> = b.conv.weight.val().into_data().try_into_vec().unwrap();
        assert_eq!(before, after);
        let gamma: Vec<f32> =
            b.bn.as_ref()
                .unwrap()
                .gamma
                .val()
                .into_data()
                .try_into_vec()
                .unwrap();
        assert_eq!(gamma, vec![1.0; 3], "batch norm must not be half-loaded");
    }

    #[test]
    fn missing_keys_fail_unless_allowed() {
        let path = write(&torch_keys(vec![3, 2, 3, 3])[..1], None);
        let mut b = block();
        let err = load_default(&mut b, &path).unwrap_err();
        assert!(
            matches!(&err, WeightsError::Missing { missing, .. } if missing.len() == 4),
            "{err}"
        );
        let options = LoadOptions {
            allow_missing: true,
            ..LoadOptions::default()
        };
        let report = load_torch(&mut b, &path, &TorchLayout::default(), &options).unwrap();
        assert_eq!(report.applied, vec!["conv.weight".to_string()]);
        assert_eq!(report.missing.len(), 4);
    }

    #[test]
    fn remap_renames_before_matching() {
        let keys: Vec<(String, Vec<usize>, f32)> = torch_keys(vec![3, 2, 3, 3])
            .into_iter()
            .map(|(k, s, v)| (k.replace("conv.", "0.").replace("bn.", "1."), s, v))
            .collect();
        let keys: Vec<(&str, Vec<usize>, f32)> = keys
            .iter()
            .map(|(k, s, v)| (k.as_str(), s.clone(), *v))
            .collect();
        let path = write(&keys, None);
        let layout = TorchLayout {
            remap: vec![
                (r"^0\.".into(), "conv.".into()),
                (r"^1\.".into(), "bn.".into()),
            ],
            contiguous_indices: false,
        };
        let report = load_torch(&mut block(), &path, &layout, &LoadOptions::default()).unwrap();
        assert_eq!(report.applied.len(), 5);
    }

    fn load_err(path: &Path) -> WeightsError {
        load_torch(
            &mut block(),
            path,
            &TorchLayout::default(),
            &LoadOptions::default(),
        )
        .unwrap_err()
    }

    #[test]
    fn bad_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let err = load_err(&dir.path().join("nope.safetensors"));
        assert!(matches!(err, WeightsError::NotFound { .. }));
        assert!(err.to_string().contains("nope.safetensors"), "{err}");
        let write = |name: &str, bytes: &[u8]| {
            let p = dir.path().join(name);
            std::fs::write(&p, bytes).unwrap();
            p
        };
        let err = load_err(&write("model.onnx", b"x"));
        assert!(matches!(err, WeightsError::UnknownFormat { .. }), "{err}");
        let corrupt = write(
            "corrupt.safetensors",
            b"\x08\x00\x00\x00\x00\x00\x00\x00{garbage",
        );
        let err = load_err(&corrupt);
        assert!(matches!(err, WeightsError::Read { .. }), "{err}");
        assert!(
            err.to_string().starts_with(&corrupt.display().to_string()),
            "{err}"
        );
        let err = load_err(&write("corrupt.pth", b"PK\x03\x04 not really a zip"));
        assert!(matches!(err, WeightsError::Read { .. }), "{err}");
        let bad_regex = TorchLayout {
            remap: vec![("(".into(), "x".into())],
            contiguous_indices: false,
        };
        let path = write("ok.safetensors", b"");
        let err = load_torch(&mut block(), &path, &bad_regex, &LoadOptions::default()).unwrap_err();
        assert!(matches!(err, WeightsError::Layout { .. }), "{err}");
    }

    #[test]
    fn parameter_paths_follow_the_field_names() {
        let paths = parameter_paths(&block());
        for p in [
            "conv.weight",
            "bn.gamma",
            "bn.beta",
            "bn.running_mean",
            "bn.running_var",
        ] {
            assert!(paths.iter().any(|q| q == p), "{p} not in {paths:?}");
        }
        assert_eq!(parameter_count(&block()), 3 * 2 * 9 + 3 + 3);
    }
}
