//! The training loop every posekit network uses.
//!
//! A network plugs in through [`TrainTask`]: how to batch its samples, its
//! loss, and its validation metrics. [`Trainer::fit`] does the rest: device
//! selection, Adam with optional weight decay and gradient clipping, a
//! learning-rate schedule, deterministic shuffling and augmentation seeds,
//! skipping (and counting) steps with a non-finite loss, progress lines,
//! metric logs, atomic checkpoints with resume, the best checkpoint by the
//! validation metric, and loss plots.
//!
//! Determinism: shuffling, augmentation and the device's random stream are
//! all derived from `(seed, epoch, batch)`, and a checkpoint stores the
//! optimizer state with the weights, so a run resumed from the end of an
//! epoch repeats the uninterrupted run's loss curve.

mod config;

use std::collections::BTreeMap;
use std::time::Instant;

use burn::module::Module;
use burn::optim::{GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
pub use config::{LrSchedule, OptimizerChoice, TrainConfig};
use rand::{SeedableRng, rngs::StdRng, seq::SliceRandom};
use serde::{Deserialize, Serialize};

use crate::error::{Result, TrainError, io_err};
use crate::files::write_atomic;
use crate::history::{EpochRecord, MetricsLog, StepRecord, TrainState};
use crate::plot::{PlotSpec, Series, line_plot};
use crate::progress::{Output, Progress, Reporter};
use crate::run_dir::{CONFIG_FILE, RunDir, Slot};

/// Where a staged schedule stands: DenseFusion decays its learning rate and
/// starts its refiner once the validation distance drops under set margins.
/// A task derives it from the epochs so far ([`TrainTask::stage`]), so a
/// resumed run passes through the same stages at the same epochs.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Stage {
    /// Task-defined phase; 0 is the first (DenseFusion: 1 = the refiner's).
    pub phase: usize,
    /// How many margin-driven decays have fired.
    pub decays: usize,
    /// Factor on the scheduled learning rate.
    pub lr_factor: f64,
    /// Epochs completed before the current one. The trainer sets it (a
    /// task's [`TrainTask::stage`] need not): per-epoch loss schedules
    /// read it (the keypoint-voting net's λ₂).
    #[serde(default)]
    pub epochs_done: usize,
}

impl Default for Stage {
    fn default() -> Self {
        Self {
            phase: 0,
            decays: 0,
            lr_factor: 1.0,
            epochs_done: 0,
        }
    }
}

impl Stage {
    /// The same schedule position, ignoring the epoch count.
    fn same_schedule(&self, other: &Stage) -> bool {
        (self.phase, self.decays, self.lr_factor) == (other.phase, other.decays, other.lr_factor)
    }
}

/// A network's part of training. `Sync`: with several devices, shards of a
/// batch are built and run on their own threads.
pub trait TrainTask: Sync {
    /// The network.
    type Model: Module;
    /// A batch, already on the training device.
    type Batch;

    /// Training samples.
    fn train_len(&self) -> usize;

    /// Builds the batch of samples `indices` on `device` (the autodiff
    /// device) for `stage`. `rng` is seeded from `(seed, epoch, batch)`:
    /// use it for augmentation.
    fn batch(
        &self,
        indices: &[usize],
        stage: &Stage,
        rng: &mut StdRng,
        device: &Device,
    ) -> Result<Self::Batch>;

    /// The scalar training loss of a batch in `stage`.
    fn loss(&self, model: &Self::Model, batch: Self::Batch, stage: &Stage) -> Tensor<1>;

    /// Validation metrics of `model` in `stage` (in validation mode, on the
    /// plain device). Non-finite values are dropped from the logs with a
    /// warning.
    fn validate(
        &self,
        model: &Self::Model,
        device: &Device,
        stage: &Stage,
    ) -> Result<BTreeMap<String, f64>>;

    /// The stage of the next epoch, given the epochs so far (default: one
    /// stage throughout). The best checkpoint is chosen within the latest
    /// phase: the first epoch of a new phase replaces the best of the
    /// earlier ones.
    fn stage(&self, _epochs: &[EpochRecord]) -> Stage {
        Stage::default()
    }

    /// The validation metric that selects the best checkpoint, and whether
    /// higher is better; `None` = keep the last epoch as best. A tie goes
    /// to the later epoch, so a metric stuck at one value (an accuracy of
    /// 0 early in a short run) keeps the latest weights, not the first
    /// epoch's.
    fn selection_metric(&self) -> Option<(&str, bool)>;
}

/// The training settings a resumed run may change: more epochs, and other
/// devices (a run moved to another machine).
pub const RESUME_MAY_CHANGE: &[&str] = &["epochs", "device", "extra_devices"];

/// What a finished run returns.
#[derive(Debug)]
pub struct Outcome<M> {
    /// The weights after the last epoch.
    pub model: M,
    /// History and best metric.
    pub state: TrainState,
    /// The user stopped the run from the dashboard: the checkpoint holds the
    /// last full epoch and `resume` restarts the one that was cut.
    pub interrupted: bool,
}

/// Runs training into a run directory.
#[derive(Debug, Clone)]
pub struct Trainer {
    config: TrainConfig,
    run: RunDir,
    quiet: bool,
    dashboard: bool,
    stop_after: Option<usize>,
}

/// A 64-bit mix (SplitMix64 finaliser) for deriving seeds.
pub fn mix(a: u64, b: u64) -> u64 {
    let mut z = a ^ b
        .wrapping_add(0x9e37_79b9_7f4a_7c15)
        .wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

impl Trainer {
    /// A trainer writing into `run` (created if needed).
    pub fn new(config: TrainConfig, run: impl Into<std::path::PathBuf>) -> Result<Self> {
        config.validate()?;
        Ok(Self {
            config,
            run: RunDir::create(run)?,
            quiet: false,
            dashboard: true,
            stop_after: None,
        })
    }

    /// Whether to show burn's terminal dashboard when both output streams
    /// are terminals (default: yes; plain progress lines otherwise).
    pub fn dashboard(mut self, on: bool) -> Self {
        self.dashboard = on;
        self
    }

    /// Prints nothing (tests).
    pub fn quiet(mut self, quiet: bool) -> Self {
        self.quiet = quiet;
        self
    }

    /// Sets how progress is reported.
    pub fn output(self, output: Output) -> Self {
        self.quiet(output == Output::Quiet)
            .dashboard(output == Output::Auto)
    }

    /// Stops cleanly after `epochs` epochs of this call, checkpoint written,
    /// as an interrupted run would (time-sliced cluster jobs; the resume
    /// tests). A later `fit` with `resume` continues the same schedule.
    pub fn stop_after_epochs(mut self, epochs: usize) -> Self {
        self.stop_after = Some(epochs);
        self
    }

    /// The run directory.
    pub fn run_dir(&self) -> &RunDir {
        &self.run
    }

    /// The training settings.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }

    /// The plain device of the run, seeded with the run's seed: build the
    /// initial model on it so that initialisation is deterministic.
    pub fn init_device(&self) -> Result<Device> {
        let device = self.config.device.device()?;
        device.seed(self.config.seed);
        Ok(device)
    }

    /// Trains `model` (built on [`Trainer::init_device`]). With `resume`,
    /// continues from the run directory's latest checkpoint, whose
    /// `config.json` must equal this run's (only `epochs` and the devices may change, [`RESUME_MAY_CHANGE`]); without
    /// it, a run directory that already holds a checkpoint is refused rather
    /// than overwritten.
    /// `task_config` is saved with the training settings in `config.json`.
    pub fn fit<T: TrainTask>(
        &self,
        task: &T,
        model: T::Model,
        task_config: serde_json::Value,
        resume: bool,
    ) -> Result<Outcome<T::Model>> {
        let cfg = &self.config;
        let device = cfg.device.device()?;
        let ad = device.clone().autodiff();
        let extra = cfg
            .extra_devices
            .iter()
            .map(|d| Ok(d.device()?.autodiff()))
            .collect::<Result<Vec<_>>>()?;
        let n = task.train_len();
        if n == 0 {
            return Err(TrainError::EmptyData {
                path: self.run.path().to_path_buf(),
                reason: "the training set is empty".into(),
            });
        }

        if !resume && self.run.slot_dir(Slot::Latest).is_some() {
            return Err(TrainError::Config {
                field: self.run.path().display().to_string(),
                reason: "this run directory already has a checkpoint; resume it or choose a new run directory".into(),
            });
        }
        let effective = serde_json::json!({ "train": cfg, "task": task_config });
        self.write_or_check_config(&effective, resume)?;

        let mut optim: ModuleOptimizer = cfg.optimizer.init(cfg.weight_decay, cfg.grad_clip_norm);

        let mut state = TrainState::default();
        let mut model = model;
        if resume {
            if let Some(saved) = self.run.load_state(Slot::Latest)? {
                model = self.run.load_model_for_resume(model)?;
                optim = self.run.load_optimizer(Slot::Latest, optim)?;
                state = saved;
            } else if !self.quiet {
                crate::progress::note(format_args!(
                    "{}: no checkpoint yet; starting from the beginning",
                    self.run.path().display()
                ));
            }
        }
        let mut model = model.fork(&ad).train();

        let bs = cfg.batch_size.min(n);
        // Drop a last partial batch (batch norm on one sample is undefined).
        let per_epoch = (n / bs).max(1);
        let total = per_epoch * cfg.epochs;
        let mut log = MetricsLog::open(self.run.path(), &state)?;
        let label = self
            .run
            .path()
            .file_name()
            .map_or("training".into(), |n| n.to_string_lossy().into_owned());
        let mut progress = Reporter::new(
            self.use_dashboard(),
            Progress::new(total, state.steps_done, cfg.log_every, self.quiet),
            cfg.epochs,
            state.epochs_done,
            &label,
        );
        // The closure's errors pass through `progress.finish()`, which closes
        // the dashboard (restoring the terminal) before they are reported.
        let result = (|| -> Result<Outcome<T::Model>> {
            if state.epochs_done > 0 {
                progress.line(&format!(
                    "resuming {} after epoch {} (step {})",
                    self.run.path().display(),
                    state.epochs_done,
                    state.steps_done
                ));
            }

            let mut in_a_row = 0usize;
            let first_epoch = state.epochs_done + 1;
            let last_epoch = match self.stop_after {
                Some(k) => cfg.epochs.min(state.epochs_done + k),
                None => cfg.epochs,
            };
            let mut stage = task.stage(&state.epochs);
            for epoch in first_epoch..=last_epoch {
                let t0 = Instant::now();
                let next = Stage {
                    epochs_done: state.epochs.len(),
                    ..task.stage(&state.epochs)
                };
                if !next.same_schedule(&stage) {
                    progress.line(&format!(
                        "epoch {epoch}: stage {} (decays {}, learning rate ×{})",
                        next.phase, next.decays, next.lr_factor
                    ));
                }
                stage = next;
                let epoch_seed = mix(cfg.seed, epoch as u64);
                ad.seed(epoch_seed);
                for (k, d) in extra.iter().enumerate() {
                    d.seed(mix(epoch_seed, k as u64 + 1));
                }
                let mut order: Vec<usize> = (0..n).collect();
                order.shuffle(&mut StdRng::seed_from_u64(epoch_seed));
                let (mut sum, mut finite, mut skipped) = (0.0, 0usize, 0usize);
                progress.start_epoch(per_epoch, bs);
                for b in 0..per_epoch {
                    let step = state.steps_done + 1;
                    let indices = &order[b * bs..(b + 1) * bs];
                    let batch_seed = mix(epoch_seed, b as u64);
                    let lr = cfg.lr_at(step, total, epoch) * stage.lr_factor;
                    let (value, grads) = if extra.is_empty() {
                        let mut rng = StdRng::seed_from_u64(batch_seed);
                        let batch = task.batch(indices, &stage, &mut rng, &ad)?;
                        let loss = task.loss(&model, batch, &stage);
                        let value = scalar(&loss, "the loss")?;
                        let grads = value
                            .is_finite()
                            .then(|| GradientsParams::from_grads(loss.backward(), &model));
                        (value, grads)
                    } else {
                        parallel_step(task, &model, indices, batch_seed, &stage, &ad, &extra)?
                    };
                    let record = if let Some(grads) = grads {
                        in_a_row = 0;
                        model = optim.step(lr, model, grads);
                        sum += value;
                        finite += 1;
                        StepRecord {
                            step,
                            epoch,
                            loss: Some(value),
                            lr,
                        }
                    } else {
                        in_a_row += 1;
                        skipped += 1;
                        progress.line(&format!(
                        "warning: step {step} (epoch {epoch}, batch {b}): loss is {value}; step skipped ({in_a_row} in a row)"
                    ));
                        if in_a_row >= cfg.max_nonfinite_in_a_row {
                            return Err(TrainError::NonFinite {
                                count: in_a_row,
                                step,
                                epoch,
                                batch: b,
                                samples: indices.to_vec(),
                            });
                        }
                        StepRecord {
                            step,
                            epoch,
                            loss: None,
                            lr,
                        }
                    };
                    progress.step(epoch, cfg.epochs, step, b, record.loss, lr);
                    log.step(&record)?;
                    state.steps.push(record);
                    state.steps_done = step;
                    if progress.should_stop() {
                        progress.line(&format!(
                        "stopped from the dashboard at step {step}; the checkpoint holds epoch {} and --resume restarts epoch {epoch}",
                        state.epochs_done
                    ));
                        return Ok(Outcome {
                            model: model.valid(),
                            state,
                            interrupted: true,
                        });
                    }
                }

                let mut valid = task.validate(&model.valid(), &device, &stage)?;
                valid.retain(|name, v| {
                    let keep = v.is_finite();
                    if !keep {
                        progress.line(&format!(
                            "warning: validation metric {name} is {v}; not recorded"
                        ));
                    }
                    keep
                });
                let record = EpochRecord {
                    epoch,
                    train_loss: (finite > 0).then(|| sum / finite as f64),
                    skipped_steps: skipped,
                    valid,
                    seconds: t0.elapsed().as_secs_f64(),
                };
                // Validation values are finite here (filtered above).
                let selected = task
                    .selection_metric()
                    .map(|(name, higher)| (record.valid.get(name).copied(), higher));
                // A later phase supersedes the best of an earlier one
                // (DenseFusion's refiner phase: its metric is the refined
                // distance, and a checkpoint from before it has an untrained
                // refiner).
                let best_phase = state.best.map(|(_, e)| {
                    let before = state.epochs.get(..e.saturating_sub(1));
                    task.stage(before.unwrap_or(&state.epochs)).phase
                });
                let improved = match selected {
                    None => true,
                    Some((None, _)) => false,
                    Some((Some(_), _)) if best_phase.is_some_and(|p| stage.phase > p) => true,
                    Some((Some(v), higher)) => state
                        .best
                        .is_none_or(|(b, _)| at_least_as_good(v, b, higher)),
                };
                if improved {
                    state.best = selected.and_then(|(v, _)| v).map(|v| (v, epoch));
                }
                progress.end_epoch(epoch, &record.valid, task.selection_metric());
                progress.line(&epoch_line(&record, cfg.epochs, improved));
                state.epochs.push(record);
                state.epochs_done = epoch;
                self.run
                    .save_checkpoint(Slot::Latest, &model, Some(&optim), &state)?;
                if improved {
                    self.run.save_checkpoint(Slot::Best, &model, None, &state)?;
                }
                log.epoch(&state)?;
                if let Err(e) = self.plot_losses(&state, task.selection_metric()) {
                    progress.line(&format!("warning: {e}"));
                }
            }
            Ok(Outcome {
                model: model.valid(),
                state,
                interrupted: false,
            })
        })();
        progress.finish();
        result
    }

    /// burn's dashboard is used when it is compiled in and switched on, the
    /// trainer is not quiet, both output streams are terminals, and neither
    /// `CI` is set nor `TERM` is `dumb`.
    fn use_dashboard(&self) -> bool {
        use std::io::IsTerminal;
        cfg!(feature = "dashboard")
            && self.dashboard
            && !self.quiet
            && std::io::stdout().is_terminal()
            && std::io::stderr().is_terminal()
            && std::env::var_os("CI").is_none()
            && std::env::var("TERM").map_or(true, |t| t != "dumb")
    }

    fn write_or_check_config(&self, effective: &serde_json::Value, resume: bool) -> Result<()> {
        let path = self.run.file(CONFIG_FILE);
        if resume && path.is_file() {
            let text = std::fs::read_to_string(&path).map_err(io_err(&path))?;
            let mut saved: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| TrainError::Checkpoint {
                    path: path.clone(),
                    reason: format!("corrupt run config: {e}"),
                })?;
            // Settings added since the run started take their defaults.
            if let Some(train) = saved.get_mut("train")
                && let Ok(parsed) = serde_json::from_value::<TrainConfig>(train.clone())
                && let Ok(normalised) = serde_json::to_value(parsed)
            {
                *train = normalised;
            }
            let mut now = effective.clone();
            for v in [&mut saved, &mut now] {
                if let Some(train) = v.get_mut("train").and_then(|t| t.as_object_mut()) {
                    for field in RESUME_MAY_CHANGE {
                        train.remove(*field);
                    }
                }
            }
            if saved != now {
                return Err(TrainError::Config {
                    field: path.display().to_string(),
                    reason: "the run was started with a different configuration; resume with the same settings (only `epochs` and the devices may change) or use a new run directory".into(),
                });
            }
        }
        let text = serde_json::to_vec_pretty(effective).map_err(|e| TrainError::Config {
            field: "config".into(),
            reason: e.to_string(),
        })?;
        write_atomic(&path, &text)
    }

    fn plot_losses(&self, state: &TrainState, metric: Option<(&str, bool)>) -> Result<()> {
        let mut series = vec![Series {
            name: "training loss (step)".into(),
            points: state
                .steps
                .iter()
                .filter_map(|s| s.loss.map(|l| (s.step as f64, l)))
                .collect(),
        }];
        let per_epoch = state.steps_done as f64 / state.epochs_done.max(1) as f64;
        series.push(Series {
            name: "training loss (epoch mean)".into(),
            points: state
                .epochs
                .iter()
                .filter_map(|e| e.train_loss.map(|l| (e.epoch as f64 * per_epoch, l)))
                .collect(),
        });
        line_plot(
            &self.run.file("loss.png"),
            &PlotSpec {
                title: "training loss",
                x_label: "step",
                y_label: "loss",
                log_y: true,
            },
            &series,
        )?;
        // The selection metric in `validation.png`, every metric in its
        // own `validation-NAME.png`.
        let names: std::collections::BTreeSet<&str> = state
            .epochs
            .iter()
            .flat_map(|e| e.valid.keys().map(String::as_str))
            .collect();
        let plots = metric
            .map(|(name, _)| (name, "validation.png".to_string()))
            .into_iter()
            .chain(names.into_iter().map(|n| {
                let stem: String = n
                    .chars()
                    .map(|c| {
                        if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                            c
                        } else {
                            '_'
                        }
                    })
                    .collect();
                (n, format!("validation-{stem}.png"))
            }));
        for (name, file) in plots {
            let points: Vec<(f64, f64)> = state
                .epochs
                .iter()
                .filter_map(|e| e.valid.get(name).map(|&v| (e.epoch as f64, v)))
                .collect();
            if !points.is_empty() {
                line_plot(
                    &self.run.file(&file),
                    &PlotSpec {
                        title: &format!("validation {name}"),
                        x_label: "epoch",
                        y_label: name,
                        log_y: false,
                    },
                    &[Series {
                        name: name.to_string(),
                        points,
                    }],
                )?;
            }
        }
        Ok(())
    }
}

/// One data-parallel step: the loss of `indices` (the batch mean) and its
/// gradients on `main`, from equal shards run on `main` and `extra` at once.
/// `None` gradients when a shard's loss is not finite.
fn parallel_step<T: TrainTask>(
    task: &T,
    model: &T::Model,
    indices: &[usize],
    batch_seed: u64,
    stage: &Stage,
    main: &Device,
    extra: &[Device],
) -> Result<(f64, Option<GradientsParams>)> {
    let devices: Vec<&Device> = std::iter::once(main).chain(extra).collect();
    let per = indices.len().div_ceil(devices.len());
    let n = indices.len() as f64;
    // The workers run the kernels the calling thread chose.
    let kernels = posekit_nn::ops::current_conv_kernels();
    let results: Vec<Result<(f64, Option<GradientsParams>)>> = std::thread::scope(|scope| {
        let handles: Vec<_> = indices
            .chunks(per)
            .zip(&devices)
            .enumerate()
            .map(|(k, (shard, &device))| {
                let local = if k == 0 {
                    model.clone()
                } else {
                    model.clone().fork(device)
                };
                scope.spawn(move || -> Result<(f64, Option<GradientsParams>)> {
                    posekit_nn::ops::with_conv_kernels(kernels, || {
                        let mut rng = StdRng::seed_from_u64(mix(batch_seed, k as u64));
                        let batch = task.batch(shard, stage, &mut rng, device)?;
                        let share = shard.len() as f64 / n;
                        let loss = task.loss(&local, batch, stage).mul_scalar(share);
                        let value = scalar(&loss, "the loss")?;
                        if !value.is_finite() {
                            return Ok((value, None));
                        }
                        let grads = GradientsParams::from_grads(loss.backward(), &local);
                        Ok((value, Some(grads.to_device(main, &local))))
                    })
                })
            })
            .collect();
        handles
            .into_iter()
            .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
            .collect()
    });
    let mut sum = GradientsAccumulator::<T::Model>::new();
    let mut total = 0.0;
    let mut finite = true;
    for r in results {
        let (value, grads) = r?;
        total += value;
        match grads {
            Some(g) if finite => sum.accumulate(model, g),
            _ => finite = false,
        }
    }
    Ok((total, finite.then(|| sum.grads())))
}

fn epoch_line(e: &EpochRecord, epochs: usize, best: bool) -> String {
    let mut s = format!(
        "epoch {}/{} done in {:.1}s: train loss {}",
        e.epoch,
        epochs,
        e.seconds,
        e.train_loss.map_or("-".into(), |l| format!("{l:.4}"))
    );
    if e.skipped_steps > 0 {
        s.push_str(&format!(" ({} steps skipped)", e.skipped_steps));
    }
    for (k, v) in &e.valid {
        // Gradient norms and other small figures keep their digits.
        if *v != 0.0 && v.abs() < 1e-3 {
            s.push_str(&format!(", {k} {v:.3e}"));
        } else {
            s.push_str(&format!(", {k} {v:.4}"));
        }
    }
    if best {
        s.push_str(" (best)");
    }
    s
}

/// A tensor's values copied to the host as `E`; a failed copy is a
/// [`TrainError::Tensor`] naming `what`.
pub fn host_values<E: burn::tensor::Element>(
    data: burn::tensor::TensorData,
    what: &'static str,
) -> Result<Vec<E>> {
    data.convert::<E>()
        .try_into_vec()
        .map_err(|e| TrainError::Tensor {
            what,
            reason: format!("{e:?}"),
        })
}

/// Reads a one-element tensor back to the host.
pub fn scalar<const D: usize>(t: &Tensor<D>, what: &'static str) -> Result<f64> {
    let v: Vec<f64> = host_values(t.clone().into_data(), what)?;
    v.first().copied().ok_or(TrainError::Tensor {
        what,
        reason: "empty tensor".into(),
    })
}

/// Whether validation value `v` replaces the best so far, `best`: a tie
/// goes to the later epoch.
fn at_least_as_good(v: f64, best: f64, higher_is_better: bool) -> bool {
    if higher_is_better {
        v >= best
    } else {
        v <= best
    }
}

#[cfg(test)]
mod tests;
