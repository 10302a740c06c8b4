//! The commands, one module per group, and what they share.

pub mod data;
pub mod estimate;
pub mod network;
pub mod predict;
pub mod report;
pub mod train;

use crate::out::{say, warn_line};
use posekit_train::tasks::dense_pose::{DensePoseArch, DensePoseRun};
use posekit_train::tasks::rgbd_classifier::{ClassifierDataset, TrainedClassifier};
use posekit_train::tasks::segmentation::{SegmentationRun, SegmenterConfig};
use posekit_train::{DeviceChoice, TrainConfig};
use std::path::Path;
use std::process::ExitCode;

/// Applies `--device`, `--epochs` and `--seed` to a run's training settings.
fn override_training(
    train: &mut TrainConfig,
    device: Option<&str>,
    epochs: Option<usize>,
    seed: Option<u64>,
) -> Result<(), Failure> {
    if let Some(d) = device {
        let mut all = d.split(',').map(|one| {
            one.trim()
                .parse::<DeviceChoice>()
                .map_err(|e| Message(format!("--device: {e}")))
        });
        if let Some(main) = all.next() {
            train.device = main?;
        }
        train.extra_devices = all.collect::<Result<_, _>>()?;
    }
    if let Some(e) = epochs {
        train.epochs = e;
    }
    if let Some(s) = seed {
        train.seed = s;
    }
    Ok(())
}

fn parse_device(device: &str) -> Result<burn::tensor::Device, Failure> {
    let choice: DeviceChoice = device
        .parse()
        .map_err(|e| Message(format!("--device: {e}")))?;
    Ok(choice.device()?)
}

pub(crate) type Failure = Box<dyn std::error::Error>;

/// The exit status of a command that ran but whose outcome is not a usable
/// result (documented in each command's `--help`): `eval` when no estimate
/// matched a ground-truth instance, `doctor` when some checks could not
/// run.
pub const NOT_A_RESULT: u8 = 3;

/// The classifier of run directory `run` on device `device` (as the user
/// spelled it), with the crops of BOP split `split` of `data`.
fn classifier_on_split(
    run: &Path,
    data: &Path,
    split: &str,
    device: &str,
) -> Result<(TrainedClassifier, ClassifierDataset, burn::tensor::Device), Failure> {
    let device = parse_device(device)?;
    let trained = TrainedClassifier::load(run, &device)?;
    let crops = trained.crops(data, split)?;
    Ok((trained, crops, device))
}

/// An error that is just a message.
#[derive(Debug)]
struct Message(String);

impl std::fmt::Display for Message {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Message {}

fn fail<T>(msg: impl Into<String>) -> Result<T, Failure> {
    Err(Box::new(Message(msg.into())))
}

/// The settings in `path` (see [`settings_over`]), or the defaults.
fn settings_or_default<T>(path: Option<&Path>) -> Result<T, Failure>
where
    T: serde::de::DeserializeOwned + serde::Serialize + Default,
{
    settings_over(T::default(), path)
}

/// `base` with the JSON or TOML settings file at `path` (by extension;
/// JSON otherwise) merged over it: the file names only what it changes,
/// the rest keeps `base`'s values, and a key the settings do not have is
/// an error naming it.
fn settings_over<T>(base: T, path: Option<&Path>) -> Result<T, Failure>
where
    T: serde::de::DeserializeOwned + serde::Serialize,
{
    let Some(path) = path else {
        return Ok(base);
    };
    let text =
        std::fs::read_to_string(path).map_err(|e| Message(format!("{}: {e}", path.display())))?;
    let text = text.strip_prefix('\u{feff}').unwrap_or(&text);
    let is_toml = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("toml"));
    let value: serde_json::Value = if is_toml {
        toml::from_str(text).map_err(|e| Message(format!("{}: {}", path.display(), e.message())))?
    } else {
        serde_json::from_str(text).map_err(|e| Message(format!("{}: {e}", path.display())))?
    };
    let value = run_settings(&base, value, path)?;
    posekit_train::settings::merged_over(&base, value)
        .map_err(|e| Box::new(Message(format!("{}: {e}", path.display()))) as Failure)
}

/// A run's saved `config.json` (`{"task": …, "train": …}`) as the settings
/// it was trained with: the task section with the training settings as its
/// `train`. What the run derived from its data (the object ids of its
/// classes, say) is not a setting; it is dropped, with a note, and the new
/// run derives it again. Any other file is returned as it is.
fn run_settings<T: serde::Serialize>(
    base: &T,
    value: serde_json::Value,
    path: &Path,
) -> Result<serde_json::Value, Failure> {
    let base = serde_json::to_value(base)?;
    let (Some(known), serde_json::Value::Object(file)) = (base.as_object(), &value) else {
        return Ok(value);
    };
    let saved_run = file.len() == 2
        && !known.contains_key("task")
        && file.get("task").is_some_and(|t| t.is_object())
        && file.get("train").is_some_and(|t| t.is_object());
    if !saved_run {
        return Ok(value);
    }
    let mut settings = file["task"].as_object().cloned().unwrap_or_default();
    let derived: Vec<String> = settings
        .keys()
        .filter(|k| !known.contains_key(*k))
        .cloned()
        .collect();
    for k in &derived {
        settings.remove(k);
    }
    // The class count a network derives from the data when its setting is
    // 0 ("leave it 0") is saved as the number it derived.
    let mut derived = derived;
    if let (Some(serde_json::Value::Object(model)), Some(0)) = (
        settings.get_mut("model"),
        known
            .get("model")
            .and_then(|m| m.get("num_classes"))
            .and_then(serde_json::Value::as_u64),
    ) && model.contains_key("num_classes")
    {
        model.insert("num_classes".into(), 0.into());
        derived.push("model.num_classes".into());
    }
    if !derived.is_empty() {
        warn_line!(
            "note: {} is a run's saved configuration; what it derived from its data ({}) is \
             derived again",
            path.display(),
            derived.join(", ")
        );
    }
    settings.insert("train".into(), file["train"].clone());
    Ok(serde_json::Value::Object(settings))
}

fn write_file(path: &Path, text: &str) -> Result<(), Failure> {
    std::fs::write(path, text)
        .map_err(|e| Box::new(Message(format!("{}: {e}", path.display()))) as Failure)
}

/// Applies `--train-split` and `--val-split` to a run's splits.
fn override_splits(
    train: &mut String,
    valid: &mut String,
    train_split: Option<impl Into<String>>,
    val_split: Option<impl Into<String>>,
) {
    if let Some(s) = train_split {
        *train = s.into();
    }
    if let Some(s) = val_split {
        *valid = s.into();
    }
}

/// `posekit info` of a segmentation network; `classes` counts objects
/// (the network adds the background).
fn info_segmenter<C: SegmenterConfig>(
    name: &str,
    config: Option<&Path>,
    classes: usize,
) -> Result<ExitCode, Failure>
where
    SegmentationRun<C>: Default,
{
    let c: SegmentationRun<C> = settings_or_default(config)?;
    if classes == 0 {
        return fail("--classes: must be at least 1");
    }
    let net = c
        .model_config(classes)?
        .build(&burn::tensor::Device::flex());
    print_summary(&net, name);
    Ok(ExitCode::SUCCESS)
}

/// `posekit info` of a network on DenseFusion's schedule.
fn info_dense_pose<A: DensePoseArch>(
    name: &str,
    config: Option<&Path>,
    classes: usize,
) -> Result<ExitCode, Failure>
where
    DensePoseRun<A>: Default,
{
    let c: DensePoseRun<A> = settings_or_default(config)?;
    if classes == 0 {
        return fail("--classes: must be at least 1");
    }
    let net = c.model.build(classes, &burn::tensor::Device::flex())?;
    print_summary(&net, name);
    Ok(ExitCode::SUCCESS)
}

/// "last epoch: train loss L, best validation METRIC V (epoch E)".
fn run_summary(
    state: &posekit_train::TrainState,
    metric: &str,
    value: impl Fn(f64) -> String,
) -> String {
    format!(
        "last epoch: train loss {}, best validation {metric} {}",
        state
            .epochs
            .last()
            .and_then(|e| e.train_loss)
            .map_or("-".into(), |l| format!("{l:.4}")),
        state
            .best
            .map_or("-".into(), |(v, e)| format!("{} (epoch {e})", value(v)))
    )
}

fn output_of(plain: bool) -> posekit_train::Output {
    if plain {
        posekit_train::Output::Lines
    } else {
        posekit_train::Output::Auto
    }
}

/// Parameter count and one line per tensor, grouped by layer.
fn print_summary<M: burn::module::Module>(net: &M, name: &str) {
    use burn::store::ModuleSnapshot;
    let tensors = net.collect(None, None, false);
    say!("| tensor | shape | parameters |\n|---|---|---|");
    let total = posekit_nn::weights::parameter_count(net);
    for t in &tensors {
        let n: usize = t.shape.iter().product();
        let buffer = t.name.ends_with("running_mean") || t.name.ends_with("running_var");
        say!(
            "| {}{} | {:?} | {n} |",
            t.name,
            if buffer { " (buffer)" } else { "" },
            t.shape.as_slice()
        );
    }
    say!(
        "\n{name}: {total} trainable parameters ({:.2} M)",
        total as f64 / 1e6
    );
}
