use burn::grad_clipping::GradientClippingConfig;
use burn::optim::decay::WeightDecayConfig;
use burn::optim::momentum::MomentumConfig;
use burn::optim::{AdamConfig, ModuleOptimizer, RmsPropConfig, SgdConfig};
use posekit_models::ConfigError;
use serde::{Deserialize, Serialize};

use crate::device::DeviceChoice;

/// How the learning rate changes over the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LrSchedule {
    /// The same rate throughout.
    Constant,
    /// Cosine decay from `learning_rate` to `min_lr_factor · learning_rate`
    /// at the last step.
    #[default]
    Cosine,
    /// Multiply by `gamma` every `every_epochs` epochs (DenseFusion and
    /// PVNet style step decay).
    Step {
        /// Epochs between decays.
        every_epochs: usize,
        /// Factor per decay.
        gamma: f64,
    },
}

/// The optimiser of a run. Weight decay and gradient clipping
/// ([`TrainConfig::weight_decay`], [`TrainConfig::grad_clip_norm`]) apply to
/// each.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case", tag = "kind", deny_unknown_fields)]
pub enum OptimizerChoice {
    /// Adam with burn's defaults (β₁ 0.9, β₂ 0.999, ε 1e-5).
    #[default]
    Adam,
    /// RMSprop: `a ← ρ·a + (1 − ρ)·g²` (from `a = 0`), then
    /// `v ← μ·v + g / (√a + ε)` and `θ ← θ − lr·v`. Keras' RMSprop is
    /// `rho` 0.9, `epsilon` 1e-7, `momentum` 0 ([`OptimizerChoice::keras_rmsprop`]);
    /// burn's and PyTorch's defaults differ.
    RmsProp {
        /// Smoothing constant ρ of the squared-gradient average.
        rho: f64,
        /// ε, added to the root of the average.
        epsilon: f64,
        /// Momentum μ (0 = none).
        momentum: f64,
    },
    /// SGD, with momentum `μ` when it is positive (`v ← μ·v + g`, no
    /// dampening, no Nesterov: PyTorch's and burn's form).
    Sgd {
        /// Momentum μ (0 = plain SGD).
        momentum: f64,
    },
}

impl OptimizerChoice {
    /// Keras' `RMSprop()` (`rho` 0.9, `epsilon` 1e-7, no momentum), with ε
    /// outside the square root as Keras has it.
    pub fn keras_rmsprop() -> Self {
        OptimizerChoice::RmsProp {
            rho: 0.9,
            epsilon: 1e-7,
            momentum: 0.0,
        }
    }

    /// Checks the constants.
    fn validate(&self) -> Result<(), ConfigError> {
        match *self {
            OptimizerChoice::Adam => Ok(()),
            OptimizerChoice::RmsProp {
                rho,
                epsilon,
                momentum,
            } => {
                if !(0.0..1.0).contains(&rho) {
                    return Err(ConfigError::new(
                        "optimizer",
                        format!("RMSprop rho {rho} must lie in [0, 1)"),
                    ));
                }
                if !(epsilon.is_finite() && epsilon > 0.0) {
                    return Err(ConfigError::new(
                        "optimizer",
                        format!("RMSprop epsilon {epsilon} must be positive"),
                    ));
                }
                if !(0.0..1.0).contains(&momentum) {
                    return Err(ConfigError::new(
                        "optimizer",
                        format!("RMSprop momentum {momentum} must lie in [0, 1)"),
                    ));
                }
                Ok(())
            }
            OptimizerChoice::Sgd { momentum } => {
                if !(0.0..1.0).contains(&momentum) {
                    return Err(ConfigError::new(
                        "optimizer",
                        format!("SGD momentum {momentum} must lie in [0, 1)"),
                    ));
                }
                Ok(())
            }
        }
    }

    /// The optimiser with `weight_decay` (0 = off) and gradient clipping.
    pub fn init(&self, weight_decay: f64, grad_clip_norm: Option<f64>) -> ModuleOptimizer {
        let decay = (weight_decay > 0.0).then(|| WeightDecayConfig::new(weight_decay as f32));
        let clip = grad_clip_norm.map(|c| GradientClippingConfig::Norm(c as f32));
        match *self {
            OptimizerChoice::Adam => AdamConfig::new()
                .with_weight_decay(decay)
                .with_grad_clipping(clip)
                .init(),
            OptimizerChoice::RmsProp {
                rho,
                epsilon,
                momentum,
            } => RmsPropConfig::new()
                .with_alpha(rho as f32)
                .with_epsilon(epsilon as f32)
                .with_momentum(momentum as f32)
                .with_weight_decay(decay)
                .with_grad_clipping(clip)
                .init(),
            OptimizerChoice::Sgd { momentum } => SgdConfig::new()
                .with_momentum((momentum > 0.0).then(|| {
                    MomentumConfig::new()
                        .with_momentum(momentum)
                        .with_dampening(0.0)
                        .with_nesterov(false)
                }))
                .with_weight_decay(decay)
                .with_gradient_clipping(clip)
                .init(),
        }
    }
}

/// Settings of a training run shared by every network. Every field can be
/// set from a JSON or TOML file (`posekit train --config`); unknown fields
/// are an error.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Passes over the training set.
    pub epochs: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// The optimiser.
    pub optimizer: OptimizerChoice,
    /// Peak learning rate.
    pub learning_rate: f64,
    /// Schedule of the learning rate.
    pub lr_schedule: LrSchedule,
    /// Final rate of the cosine schedule, as a fraction of `learning_rate`.
    pub min_lr_factor: f64,
    /// L2 weight decay added to the gradients (0 = off).
    pub weight_decay: f64,
    /// Clip the global gradient norm to this value (`None` = off).
    pub grad_clip_norm: Option<f64>,
    /// Seed of initialisation, shuffling, augmentation and the device RNG.
    pub seed: u64,
    /// Stop after this many consecutive steps with a non-finite loss.
    pub max_nonfinite_in_a_row: usize,
    /// Steps between progress lines when not on a terminal.
    pub log_every: usize,
    /// The device to train on (the main device: validation, optimizer and
    /// checkpoints live on it).
    pub device: DeviceChoice,
    /// Further devices for data parallelism: each step's batch is split
    /// into equal shards over `device` and these, every device computes its
    /// shard's gradients on its own thread, and their sum (each shard's loss
    /// weighted by its share of the batch, so the sum is the gradient of the
    /// whole batch's mean loss) updates the weights on `device`. Batch norm
    /// sees per-shard statistics, as in burn's and PyTorch's data parallel.
    pub extra_devices: Vec<DeviceChoice>,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            epochs: 10,
            batch_size: 32,
            optimizer: OptimizerChoice::Adam,
            learning_rate: 1e-3,
            lr_schedule: LrSchedule::Cosine,
            min_lr_factor: 0.05,
            weight_decay: 0.0,
            grad_clip_norm: None,
            seed: 0,
            max_nonfinite_in_a_row: 5,
            log_every: 20,
            device: DeviceChoice::Flex,
            extra_devices: Vec::new(),
        }
    }
}

impl TrainConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.epochs == 0 {
            return Err(ConfigError::new("epochs", "must be at least 1"));
        }
        if self.batch_size == 0 {
            return Err(ConfigError::new("batch_size", "must be at least 1"));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(ConfigError::new(
                "learning_rate",
                format!("{} must be positive", self.learning_rate),
            ));
        }
        if !(0.0..=1.0).contains(&self.min_lr_factor) {
            return Err(ConfigError::new(
                "min_lr_factor",
                format!("{} must be in [0, 1]", self.min_lr_factor),
            ));
        }
        if let LrSchedule::Step {
            every_epochs,
            gamma,
        } = self.lr_schedule
            && (every_epochs == 0 || !(gamma.is_finite() && gamma > 0.0))
        {
            return Err(ConfigError::new(
                "lr_schedule",
                format!("step every {every_epochs} epochs by {gamma}: need ≥ 1 epoch and γ > 0"),
            ));
        }
        self.optimizer.validate()?;
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(ConfigError::new(
                "weight_decay",
                format!("{} must be ≥ 0", self.weight_decay),
            ));
        }
        if let Some(c) = self.grad_clip_norm
            && !(c.is_finite() && c > 0.0)
        {
            return Err(ConfigError::new(
                "grad_clip_norm",
                format!("{c} must be positive"),
            ));
        }
        if self.max_nonfinite_in_a_row == 0 {
            return Err(ConfigError::new(
                "max_nonfinite_in_a_row",
                "must be at least 1",
            ));
        }
        if !self.extra_devices.is_empty() && self.batch_size <= self.extra_devices.len() {
            return Err(ConfigError::new(
                "batch_size",
                format!(
                    "{} cannot be split over {} devices",
                    self.batch_size,
                    self.extra_devices.len() + 1
                ),
            ));
        }
        Ok(())
    }

    /// Learning rate of global step `step` (from 1) of `total` steps, in
    /// epoch `epoch` (from 1).
    pub fn lr_at(&self, step: usize, total: usize, epoch: usize) -> f64 {
        match self.lr_schedule {
            LrSchedule::Constant => self.learning_rate,
            LrSchedule::Cosine => {
                let t = if total <= 1 {
                    0.0
                } else {
                    (step.saturating_sub(1)) as f64 / (total - 1) as f64
                };
                let f = self.min_lr_factor
                    + (1.0 - self.min_lr_factor) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos());
                self.learning_rate * f
            }
            LrSchedule::Step {
                every_epochs,
                gamma,
            } => {
                let k = (epoch.saturating_sub(1) / every_epochs.max(1)) as i32;
                self.learning_rate * gamma.powi(k)
            }
        }
    }
}
