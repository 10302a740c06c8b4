//! The whole-network fixtures of `scripts/gen_network_fixtures.py`: the
//! weights rebuilt from the formula the layer fixtures share
//! (`crates/nn/tests/common/torch_fixture.rs`) and written under the twin's
//! keys, the committed batch, outputs, loss terms and gradients, and the
//! comparison.

use std::cell::RefCell;
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};

use burn::module::{Module, ModuleVisitor, Param};
use burn::tensor::{Device, Gradients, Int, Tensor, TensorData};
use posekit_nn::weights::{LoadOptions, LoadReport, TorchLayout, load_torch};
use safetensors::tensor::Dtype;

use crate::torch_fixture::{formula_weights, write_f32_safetensors};

/// Relative tolerance of every comparison: `max |ours − torch|` over the
/// tensor must not exceed this times `max |torch|`.
pub const TOLERANCE: f32 = 1e-4;

/// The tolerance of the parameters after one optimiser step (`step.*`).
pub const STEP_TOLERANCE: f32 = 1e-5;

fn fixture_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/networks")
}

enum Values {
    F32(Vec<f32>),
    I64(Vec<i64>),
}

/// One network's fixture.
pub struct Fixture {
    name: String,
    /// The configuration the twin was built with.
    pub meta: serde_json::Value,
    /// `(key, shape, values)` of every weight, state-dict order.
    weights: Vec<(String, Vec<usize>, Vec<f32>)>,
    tensors: HashMap<String, (Vec<usize>, Values)>,
    /// The committed outputs, losses and gradients compared so far.
    checked: RefCell<BTreeSet<String>>,
}

impl Fixture {
    pub fn load(name: &str) -> Self {
        let dir = fixture_dir();
        let keys: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("{name}.keys.json"))).unwrap(),
        )
        .unwrap();
        let weights = formula_weights(&keys);
        let bytes = std::fs::read(dir.join(format!("{name}.safetensors"))).unwrap();
        let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
        let tensors = st
            .tensors()
            .into_iter()
            .map(|(k, v)| {
                let values = match v.dtype() {
                    Dtype::F32 => Values::F32(
                        v.data()
                            .chunks_exact(4)
                            .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                            .collect(),
                    ),
                    Dtype::I64 => Values::I64(
                        v.data()
                            .chunks_exact(8)
                            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
                            .collect(),
                    ),
                    other => panic!("{name}: {k} has dtype {other:?}"),
                };
                (k, (v.shape().to_vec(), values))
            })
            .collect();
        Self {
            name: name.to_string(),
            meta: keys["meta"].clone(),
            weights,
            tensors,
            checked: RefCell::default(),
        }
    }

    /// `module` (loaded on a plain device) on `device`'s autodiff twin in
    /// the batch-norm mode of the fixture's gradients (`meta.grad_mode`):
    /// `"train"` (batch statistics) or `"eval"` (running statistics, every
    /// parameter still tracked; `scripts/gen_network_fixtures.py` says
    /// which networks and why).
    pub fn for_gradients<M: Module>(&self, module: M, device: &Device) -> M {
        self.in_mode(module, device, "grad_mode")
    }

    /// `module` on `device`'s autodiff twin in the batch-norm mode of the
    /// fixture's loss terms (`meta.loss_mode`).
    pub fn for_loss<M: Module>(&self, module: M, device: &Device) -> M {
        self.in_mode(module, device, "loss_mode")
    }

    fn in_mode<M: Module>(&self, module: M, device: &Device, key: &str) -> M {
        let module = module.fork(&device.clone().autodiff()).train();
        match self.meta[key].as_str() {
            Some("train") => module,
            Some("eval") => module
                .freeze_group(burn::module::ParamGroup::from_regex(r"(^|\.)training$").unwrap()),
            other => panic!("{}: {key} {other:?}", self.name),
        }
    }

    /// The meta entry `key` as a list of sizes.
    pub fn sizes(&self, key: &str) -> Vec<usize> {
        self.meta[key]
            .as_array()
            .unwrap_or_else(|| panic!("{}: meta {key}", self.name))
            .iter()
            .map(|d| d.as_u64().unwrap() as usize)
            .collect()
    }

    /// The meta entry `key` as a number.
    pub fn number(&self, key: &str) -> f64 {
        self.meta[key]
            .as_f64()
            .unwrap_or_else(|| panic!("{}: meta {key}", self.name))
    }

    /// The formula's values of weight `key`.
    pub fn weight(&self, key: &str) -> &[f32] {
        self.weights
            .iter()
            .find(|(k, _, _)| k == key)
            .map(|(_, _, v)| v.as_slice())
            .unwrap_or_else(|| panic!("{}: no weight {key}", self.name))
    }

    /// The path of fixture file `file` (beside the fixtures' `.safetensors`).
    pub fn file(file: &str) -> PathBuf {
        fixture_dir().join(file)
    }

    /// The weights, under the twin's keys, in a temporary `.safetensors`.
    pub fn weights(&self) -> tempfile::TempPath {
        self.weights_file(None)
    }

    /// [`Self::weights`] with `key` off by 1e-3 in every element.
    pub fn weights_perturbed(&self, key: &str) -> tempfile::TempPath {
        self.weights_file(Some(key))
    }

    /// The weights whose keys start with `prefix`, the prefix dropped: the
    /// state dict of one of the twin's submodules, as a checkpoint of that
    /// module alone holds it.
    pub fn weights_under(&self, prefix: &str) -> tempfile::TempPath {
        let part: Vec<(String, Vec<usize>, Vec<f32>)> = self
            .weights
            .iter()
            .filter_map(|(k, shape, v)| {
                k.strip_prefix(prefix)
                    .map(|k| (k.to_string(), shape.clone(), v.clone()))
            })
            .collect();
        assert!(!part.is_empty(), "{}: no weight under {prefix}", self.name);
        write_f32_safetensors(&part)
    }

    /// Writes the weights under the twin's keys, `perturb` (a key) with
    /// 1e-3 added to every element.
    fn weights_file(&self, perturb: Option<&str>) -> tempfile::TempPath {
        if let Some(key) = perturb {
            assert!(
                self.weights.iter().any(|(k, _, _)| k == key),
                "{}: no weight {key}",
                self.name
            );
        }
        let data: Vec<(String, Vec<usize>, Vec<f32>)> = self
            .weights
            .iter()
            .map(|(k, s, v)| {
                let delta = if perturb == Some(k.as_str()) {
                    1e-3
                } else {
                    0.0
                };
                (k.clone(), s.clone(), v.iter().map(|f| f + delta).collect())
            })
            .collect();
        write_f32_safetensors(&data)
    }

    /// Loads the weights into `module` under `layout`; every parameter of
    /// the module and every key of the file must be used.
    pub fn load_into<M: Module + Clone>(&self, module: M, layout: &TorchLayout) -> M {
        self.load_perturbed(module, layout, None).0
    }

    /// [`Self::load_into`] with one weight perturbed (see [`Self::weights_file`]).
    pub fn load_perturbed<M: Module + Clone>(
        &self,
        mut module: M,
        layout: &TorchLayout,
        perturb: Option<&str>,
    ) -> (M, LoadReport) {
        let file = self.weights_file(perturb);
        let report = load_torch(&mut module, &file, layout, &LoadOptions::default())
            .unwrap_or_else(|e| panic!("{}: {e}", self.name));
        assert!(
            report.missing.is_empty() && report.unused.is_empty(),
            "{}: {report}",
            self.name
        );
        (module, report)
    }

    fn floats(&self, name: &str) -> (&[usize], &[f32]) {
        match self.tensors.get(name) {
            Some((shape, Values::F32(v))) => (shape, v),
            _ => panic!("{}: no float tensor {name}", self.name),
        }
    }

    /// Whether the fixture has the parameters after one Adam step.
    pub fn has_steps(&self) -> bool {
        self.tensors.keys().any(|k| k.starts_with("step."))
    }

    /// Whether the fixture has a tensor `name`.
    pub fn has(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    /// The float tensor `name` (e.g. `input.rgb`) on `device`.
    pub fn float<const D: usize>(&self, name: &str, device: &Device) -> Tensor<D> {
        let (shape, v) = self.floats(name);
        Tensor::from_data(TensorData::new(v.to_vec(), shape.to_vec()), device)
    }

    /// The integer tensor `name` on `device`.
    pub fn int<const D: usize>(&self, name: &str, device: &Device) -> Tensor<D, Int> {
        match self.tensors.get(name) {
            Some((shape, Values::I64(v))) => {
                Tensor::from_data(TensorData::new(v.clone(), shape.clone()), device)
            }
            _ => panic!("{}: no int64 tensor {name}", self.name),
        }
    }

    /// The integer tensor `name` as host values.
    pub fn ints(&self, name: &str) -> Vec<i64> {
        match self.tensors.get(name) {
            Some((_, Values::I64(v))) => v.clone(),
            _ => panic!("{}: no int64 tensor {name}", self.name),
        }
    }

    /// `max |ours − torch| / max |torch|` of the committed tensor `name`.
    pub fn relative_error<const D: usize>(&self, name: &str, ours: Tensor<D>) -> f32 {
        let shape = ours.dims().to_vec();
        self.values_error(name, &shape, &host(ours))
    }

    fn values_error(&self, name: &str, shape: &[usize], got: &[f32]) -> f32 {
        let (want_shape, want) = self.floats(name);
        assert_eq!(shape, want_shape, "{}: {name}: shape", self.name);
        let scale = want.iter().fold(0.0f32, |m, v| m.max(v.abs()));
        let err = got
            .iter()
            .zip(want)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        if err.is_nan() || got.iter().any(|v| !v.is_finite()) {
            return f32::INFINITY;
        }
        err / scale.max(f32::MIN_POSITIVE)
    }

    /// [`Self::check`] if `check`, else [`Self::relative_error`].
    pub fn compare<const D: usize>(&self, name: &str, ours: Tensor<D>, check: bool) -> f32 {
        if check {
            self.check(name, ours)
        } else {
            self.relative_error(name, ours)
        }
    }

    /// Requires [`Self::relative_error`] ≤ [`TOLERANCE`]; returns it.
    pub fn check<const D: usize>(&self, name: &str, ours: Tensor<D>) -> f32 {
        let shape = ours.dims().to_vec();
        self.check_values(name, &shape, &host(ours))
    }

    fn check_values(&self, name: &str, shape: &[usize], got: &[f32]) -> f32 {
        let err = self.values_error(name, shape, got);
        let tolerance = if name.starts_with("step.") {
            STEP_TOLERANCE
        } else {
            TOLERANCE
        };
        if std::env::var_os("PARITY_EXPLORE").is_none() {
            assert!(
                err <= tolerance,
                "{}: {name}: relative error {err:e} > {tolerance:e}",
                self.name
            );
        }
        println!("{}: {name}: relative error {err:.1e}", self.name);
        self.checked.borrow_mut().insert(name.to_string());
        err
    }

    /// Requires that every committed `eval.`, `loss.`, `grad.` and `step.` tensor was
    /// compared, so that a fixture entry cannot go unchecked.
    pub fn assert_all_checked(&self) {
        let checked = self.checked.borrow();
        let left: Vec<String> = ["eval.", "loss.", "grad.", "step."]
            .iter()
            .flat_map(|p| self.names(p))
            .filter(|n| !checked.contains(n))
            .collect();
        assert!(left.is_empty(), "{}: not compared: {left:?}", self.name);
    }

    /// The names of the committed tensors starting with `prefix`.
    pub fn names(&self, prefix: &str) -> Vec<String> {
        let mut names: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| k.starts_with(prefix))
            .cloned()
            .collect();
        names.sort();
        names
    }
}

impl Fixture {
    /// Compares every committed `grad.<key>` with the gradient `grads` holds
    /// for the parameter of `module` that `key` names under `layout` (the
    /// one the weights loaded with; a batch norm's `weight`/`bias` are
    /// burn's `gamma`/`beta`, a linear weight is transposed). Returns the
    /// largest relative error.
    pub fn check_gradients<M: Module>(
        &self,
        module: &M,
        grads: &Gradients,
        layout: &TorchLayout,
    ) -> f32 {
        self.check_params("grad.", module, Some(grads), layout)
    }

    /// Takes one step of burn's Adam (the fixture's `adam_lr` and
    /// `adam_eps`, betas 0.9 / 0.999 as torch's) on `module` from `grads` and
    /// compares every committed `step.<key>` with the parameter after it.
    /// Returns the largest relative error.
    pub fn check_adam_step<M: Module + Clone>(
        &self,
        module: M,
        grads: Gradients,
        layout: &TorchLayout,
    ) -> f32 {
        use burn::optim::{AdamConfig, GradientsParams};
        let lr = self.number("adam_lr");
        let grads = GradientsParams::from_grads(grads, &module);
        let stepped = AdamConfig::new()
            .with_epsilon(self.number("adam_eps") as f32)
            .init()
            .step(lr, module, grads);
        self.check_params("step.", &stepped, None, layout)
    }

    /// Compares every committed `<prefix><key>` with the parameter of
    /// `module` that `key` names under `layout`, or with its gradient in
    /// `grads`.
    fn check_params<M: Module>(
        &self,
        prefix: &str,
        module: &M,
        grads: Option<&Gradients>,
        layout: &TorchLayout,
    ) -> f32 {
        let mut visitor = GradVisitor {
            grads,
            path: Vec::new(),
            containers: Vec::new(),
            found: HashMap::new(),
        };
        module.visit(&mut visitor);
        let mut worst = 0.0f32;
        for name in self.names(prefix) {
            let key = layout.remap_key(&name[prefix.len()..]).unwrap();
            let (shape, values) = visitor
                .found
                .remove(&key)
                .unwrap_or_else(|| panic!("{}: nothing at {key} for {name}", self.name));
            worst = worst.max(self.check_values(&name, &shape, &values));
        }
        worst
    }
}

/// Collects a module's parameters, or their gradients in `grads`, under
/// torch's keys.
struct GradVisitor<'a> {
    grads: Option<&'a Gradients>,
    path: Vec<String>,
    containers: Vec<String>,
    found: HashMap<String, (Vec<usize>, Vec<f32>)>,
}

impl ModuleVisitor for GradVisitor<'_> {
    // An enum's variant name is no part of torch's key (as burn-store's
    // loader skips it).
    fn enter_module(&mut self, name: &str, container_type: &str) {
        if !container_type.starts_with("Enum:") {
            self.path.push(name.to_string());
        }
        self.containers.push(container_type.to_string());
    }

    fn exit_module(&mut self, _name: &str, container_type: &str) {
        if !container_type.starts_with("Enum:") {
            self.path.pop();
        }
        self.containers.pop();
    }

    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let grad = match self.grads {
            Some(grads) => match param.val().grad(grads) {
                Some(grad) => grad,
                None => return,
            },
            None => param.val(),
        };
        let owner = self.containers.last().map(String::as_str);
        let mut path = self.path.clone();
        let leaf = path.last_mut().expect("a parameter has a name");
        let grad = match (owner, leaf.as_str()) {
            (Some("Struct:BatchNorm"), "gamma") => {
                *leaf = "weight".into();
                grad
            }
            (Some("Struct:BatchNorm"), "beta") => {
                *leaf = "bias".into();
                grad
            }
            (Some("Struct:Linear"), "weight") if D == 2 => grad.transpose(),
            _ => grad,
        };
        let grad = (grad.dims().to_vec(), host(grad));
        self.found.insert(path.join("."), grad);
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data()
        .convert::<f32>()
        .try_into_vec::<f32>()
        .unwrap()
}

/// The twins' keys on posekit's paths where they differ: torchvision's
/// ResNet shortcut (`ResNet::torch_remap`) and torch's PReLU `weight`
/// (burn's `alpha`).
pub fn twin_layout() -> TorchLayout {
    let mut remap = posekit_nn::backbones::ResNet::torch_remap();
    remap.push((r"\.prelu\.weight$".into(), ".prelu.alpha".into()));
    TorchLayout {
        remap,
        contiguous_indices: false,
    }
}

/// Runs `test` on posekit's kernels (flex's default) and again on burn's
/// (`ConvKernels::Burn`): a difference that only posekit's convolution,
/// batch norm or max pooling makes fails the first run alone.
pub fn on_both_kernels(test: impl Fn()) {
    use posekit_nn::ops::{ConvKernels, with_conv_kernels};
    for kernels in [ConvKernels::Posekit, ConvKernels::Burn] {
        println!("-- {kernels:?} kernels");
        with_conv_kernels(kernels, &test);
    }
}
