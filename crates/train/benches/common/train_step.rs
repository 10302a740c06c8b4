//! The training-step benchmark the network benches share.

use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::Tensor;
use criterion::BenchmarkGroup;
use criterion::measurement::WallTime;

/// Times `name` in `group`: one training step of `model`, the scalar
/// `loss(model)` (the forward pass and the loss), its backward pass and
/// `optim`'s update at learning rate `lr`. The updated model carries over
/// from one step to the next, as in training.
pub fn bench_train_step<M: Module + Clone>(
    group: &mut BenchmarkGroup<'_, WallTime>,
    name: impl Into<String>,
    model: &mut M,
    optim: &mut ModuleOptimizer,
    lr: f64,
    loss: impl Fn(&M) -> Tensor<1>,
) {
    group.bench_function(name.into(), |b| {
        b.iter(|| {
            let grads = GradientsParams::from_grads(loss(model).backward(), model);
            *model = optim.step(lr, model.clone(), grads);
        })
    });
}
