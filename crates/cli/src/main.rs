//! The `posekit` command: synthesise, check, convert, train, evaluate.
//!
//! This is the only place in posekit that parses arguments. Every error is
//! one line naming the file, flag or value at fault, with a non-zero exit
//! (1 for failures, 2 for usage mistakes).

mod commands;
mod out;

use crate::out::warn_line;
use commands::Failure;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand, ValueEnum};

/// mimalloc, keeping freed activation buffers for reuse (`posekit_nn::alloc`).
#[global_allocator]
static ALLOC: posekit_nn::alloc::Allocator = posekit_nn::alloc::Allocator;

#[derive(Parser)]
#[command(
    name = "posekit",
    version,
    about = "6D object pose estimation: data, training, evaluation"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Write a BOP dataset with the built-in synthetic generator.
    Synth(SynthArgs),
    /// Check a dataset (BOP or native YCB-Video, detected).
    Doctor(DoctorArgs),
    /// Convert a native dataset to BOP.
    Convert(ConvertArgs),
    /// Train a network on a BOP dataset.
    Train(TrainArgs),
    /// Run a trained network over a BOP split and write its predictions.
    ///
    /// rgbd-classifier: one row per annotated instance crop
    /// (scene_id,im_id,instance,obj_id,label_obj_id,predicted_obj_id,probability).
    /// densefusion: BOP results (scene_id,im_id,obj_id,score,R,t,time), one
    /// row per annotated instance with enough visible depth, from its
    /// visible mask.
    /// multitask-vgg: BOP results, one row per annotated instance with a
    /// visible pixel, from its visible mask (standing in for the paper's
    /// Mask R-CNN).
    /// ssd300: a JSON array of COCO-style detections (scene_id, image_id,
    /// category_id, category, bbox as [x, y, w, h], score); frames larger
    /// than 300×300 are detected tile by tile.
    /// rgbd-unet, three-stream-seg: a folder of 8-bit label PNGs,
    /// OUT/SCENE/IMAGE.png (six-digit ids), pixel = object id (0 =
    /// background), at the frame's size; prints mIoU and mPA against the
    /// split's visible masks (three-stream-seg also the paper's aHash,
    /// dHash, pHash distances and histogram similarities).
    /// three-stream-pose: BOP results like densefusion, from the visible
    /// masks, or with `--segmentation` from the regions a three-stream-seg
    /// run segments (the paper's two-stage inference).
    Predict(PredictArgs),
    /// Classification accuracy of a trained RGB-D classifier on a BOP split.
    EvalClassifier(EvalClassifierArgs),
    /// Every pose metric of a BOP results CSV against a dataset's ground truth.
    Eval(EvalArgs),
    /// Parameter count and layer summary of a network.
    Info(InfoArgs),
    /// Poses for your own frames (colour, and depth where a stage needs
    /// it; no annotations) from trained runs: a segmenter and a pose run,
    /// or one keypoint- or centre-voting run. Writes BOP results
    /// (scene_id 0, im_id from the file name or its place in the list)
    /// and, with --overlay, a picture of each frame and a contact sheet.
    Estimate(EstimateArgs),
}

/// The arguments of `posekit estimate`.
#[derive(Args)]
struct EstimateArgs {
    /// A run directory of `posekit train` (its network.json names the
    /// network), or NETWORK=DIR; repeat for each stage.
    #[arg(long = "run", value_name = "RUN", required = true)]
    runs: Vec<String>,
    /// The colour images: a folder (PNG, JPEG or TIFF, in name order) or
    /// one file.
    #[arg(long)]
    images: PathBuf,
    /// The depth images (16-bit PNG): a folder whose files have the colour
    /// images' names, or one file.
    #[arg(long)]
    depth: Option<PathBuf>,
    /// The camera: a BOP camera.json (fx, fy, cx, cy, width, height,
    /// depth_scale) or scene_camera.json (cam_K and depth_scale per image
    /// id). Or give --fx, --fy, --cx, --cy.
    #[arg(long, conflicts_with_all = ["fx", "fy", "cx", "cy"])]
    camera: Option<PathBuf>,
    /// Focal length x, pixels.
    #[arg(long, requires_all = ["fy", "cx", "cy"])]
    fx: Option<f64>,
    /// Focal length y, pixels.
    #[arg(long)]
    fy: Option<f64>,
    /// Principal point x, pixels.
    #[arg(long)]
    cx: Option<f64>,
    /// Principal point y, pixels.
    #[arg(long)]
    cy: Option<f64>,
    /// Millimetres per depth unit (BOP's depth_scale) [default: the
    /// camera file's, else 1].
    #[arg(long)]
    depth_scale: Option<f64>,
    /// The objects' models: a BOP models folder (models_info.json and
    /// obj_NNNNNN.ply, millimetres), or a dataset root with one. Needed
    /// for --overlay; checked against the objects the runs estimate.
    #[arg(long)]
    models: Option<PathBuf>,
    /// Results CSV to write.
    #[arg(long)]
    out: PathBuf,
    /// Folder for one PNG per frame with the poses drawn over it, and
    /// contact_sheet.png of the first 12.
    #[arg(long, requires = "models")]
    overlay: Option<PathBuf>,
    /// Device.
    #[arg(long, default_value = "flex")]
    device: String,
}

/// The arguments of `posekit synth`.
#[derive(Args)]
struct SynthArgs {
    /// Dataset root (created; other splits in it are kept).
    #[arg(long)]
    out: PathBuf,
    /// Split to write.
    #[arg(long, default_value = "train")]
    split: String,
    /// Scenes [default: 2, or the config file's].
    #[arg(long)]
    scenes: Option<usize>,
    /// Frames per scene [default: 10, or the config file's].
    #[arg(long)]
    frames_per_scene: Option<usize>,
    /// Objects to draw from, comma-separated (box, cylinder, cone, torus,
    /// l_bracket, mug, cup; and drill, camera, duck, kettle, which no
    /// rotation maps onto themselves) [default: the first seven, or the
    /// config file's].
    #[arg(long, value_delimiter = ',')]
    objects: Option<Vec<String>>,
    /// Seed of the scenes [default: 0, or the config file's].
    #[arg(long)]
    seed: Option<u64>,
    /// Every generator setting from a JSON or TOML file, over the preset's
    /// (flags override it; image size, intrinsics, distances, noise, the
    /// placement's ranges: see datasets-spec/synthetic.md).
    #[arg(long)]
    config: Option<PathBuf>,
    /// The data regime.
    #[arg(long, value_enum, default_value = "classic")]
    preset: SynthPreset,
    /// The linemod preset's target object (box, cylinder, cone, torus,
    /// l_bracket, mug, cup, drill, camera, duck, kettle; with `--models`, a
    /// mesh's file stem such as
    /// obj_000001).
    #[arg(long, required_if_eq("preset", "linemod"))]
    object: Option<String>,
    /// Render your own objects instead of the built-in ones: a BOP models
    /// folder (or a dataset root with one) of obj_NNNNNN.ply meshes in
    /// millimetres with vertex colours or a texture image (TextureFile and
    /// per-vertex texture_u/texture_v); symmetries from its
    /// models_info.json.
    #[arg(long, value_name = "DIR", conflicts_with = "objects")]
    models: Option<PathBuf>,
    /// Replace the split when it already holds files (without it, synth
    /// refuses: a new run's frames beside an old run's would mix).
    #[arg(long)]
    overwrite: bool,
}

/// The data regimes of `posekit synth --preset`.
#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum SynthPreset {
    /// 2–4 instances a frame drawn with replacement from the objects, any
    /// rotation, 0.45–0.9 m away.
    Classic,
    /// LINEMOD's: one target object (`--object`) in every frame, seen from
    /// the upper hemisphere within 45° of upright, spanning 10–30 % of the
    /// image width, with up to three other objects as distractors at its
    /// depth or behind it.
    Linemod,
    /// Occlusion-LINEMOD's: 3–6 different objects crowded around one point
    /// of the image so that they hide one another, 0.6–1 m away, seen as
    /// in linemod.
    Occlusion,
    /// YCB-Video's: 3–6 different objects standing upright on a table the
    /// camera looks down on (35–60°, 0.7–1.1 m), with YCB-Video's camera.
    Ycbv,
}

/// The arguments of `posekit doctor`.
#[derive(Args)]
struct DoctorArgs {
    /// Dataset root (BOP or native YCB-Video, detected).
    #[arg(long, value_name = "DIR", required_unless_present = "dir")]
    data: Option<PathBuf>,
    /// The dataset root as a positional argument (the same as `--data`).
    #[arg(hide = true, conflicts_with = "data")]
    dir: Option<PathBuf>,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Exit 0 when nothing failed but some checks could not run on every
    /// item (by default that exits with status 3: a dataset without masks
    /// or meshes was not checked, which is not a pass).
    #[arg(long)]
    allow_incomplete: bool,
}

/// The arguments of `posekit convert`.
#[derive(Args)]
struct ConvertArgs {
    /// Source format.
    format: SourceFormat,
    /// Source dataset root (YCB-Video: the folder with data/, models/,
    /// image_sets/; LINEMOD: DenseFusion's Linemod_preprocessed).
    #[arg(long, value_name = "DIR", required_unless_present = "src")]
    data: Option<PathBuf>,
    /// The source root as a positional argument (the same as `--data`).
    #[arg(hide = true, conflicts_with = "data")]
    src: Option<PathBuf>,
    /// BOP output root.
    #[arg(long)]
    out: PathBuf,
    /// Output split name.
    #[arg(long, default_value = "test")]
    split: String,
    /// YCB-Video: image-set list relative to SRC.
    #[arg(long, default_value = "image_sets/keyframe.txt")]
    image_set: PathBuf,
    /// LINEMOD: object ids (default: every object of models_info.yml).
    #[arg(long, value_delimiter = ',')]
    objects: Option<Vec<u32>>,
    /// LINEMOD: source split list (train or test).
    #[arg(long, default_value = "test")]
    source_split: String,
}

/// The arguments of `posekit train`.
#[derive(Args)]
struct TrainArgs {
    /// The network.
    model: Model,
    /// BOP dataset root.
    #[arg(long)]
    data: PathBuf,
    /// Every setting from a JSON or TOML file (flags override it).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Device: flex, ndarray, wgpu (or wgpu:N), cuda (or cuda:N); a
    /// comma-separated list trains data-parallel on all of them, the
    /// first being the main device [default: the config's, flex].
    #[arg(long)]
    device: Option<String>,
    /// Plain progress lines instead of burn's terminal dashboard.
    #[arg(long)]
    plain: bool,
    /// Run directory.
    #[arg(long, default_value = "runs/latest")]
    out: PathBuf,
    /// Continue the run in --out from its latest checkpoint.
    #[arg(long)]
    resume: bool,
    /// Epochs (overrides the config) [default: the config's, else the
    /// network's default run].
    #[arg(long)]
    epochs: Option<usize>,
    /// Seed of the weights and batches (overrides the config) [default:
    /// the config's, 0].
    #[arg(long)]
    seed: Option<u64>,
    /// Split to train on (overrides the config) [default: train].
    #[arg(long)]
    train_split: Option<String>,
    /// Split to validate on and keep the best checkpoint by (overrides the
    /// config; a split the dataset does not have means no validation: the
    /// latest checkpoint is also the best) [default: val].
    #[arg(long)]
    val_split: Option<String>,
}

/// The arguments of `posekit predict`.
#[derive(Args)]
struct PredictArgs {
    /// The network.
    model: Model,
    /// Run directory of `posekit train MODEL`.
    #[arg(long)]
    run: PathBuf,
    /// BOP dataset root.
    #[arg(long)]
    data: PathBuf,
    /// Split.
    #[arg(long, default_value = "test")]
    split: String,
    /// Output file (CSV, or JSON for ssd300), or folder (rgbd-unet).
    #[arg(long)]
    out: PathBuf,
    /// Device.
    #[arg(long, default_value = "flex")]
    device: String,
    /// densefusion, three-stream-pose: the refined poses (`iter`) or
    /// the estimator's (`per`).
    #[arg(long, value_enum, default_value = "iter")]
    stage: PoseStage,
    /// three-stream-pose: run directory of `posekit train
    /// three-stream-seg` whose regions are the masks (default: the
    /// split's visible masks).
    #[arg(long)]
    segmentation: Option<PathBuf>,
}

/// The arguments of `posekit eval-classifier`.
#[derive(Args)]
struct EvalClassifierArgs {
    /// Run directory of `posekit train rgbd-classifier`.
    #[arg(long)]
    run: PathBuf,
    /// BOP dataset root.
    #[arg(long)]
    data: PathBuf,
    /// Split.
    #[arg(long, default_value = "test")]
    split: String,
    /// Device.
    #[arg(long, default_value = "flex")]
    device: String,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
}

/// The arguments of `posekit eval`.
#[derive(Args)]
struct EvalArgs {
    /// BOP dataset root.
    #[arg(long)]
    data: PathBuf,
    /// Split with the ground truth.
    #[arg(long, default_value = "test")]
    split: String,
    /// Results CSV (BOP format: scene_id,im_id,obj_id,score,R,t,time).
    #[arg(long)]
    results: PathBuf,
    /// Also write the report as JSON.
    #[arg(long)]
    json: Option<PathBuf>,
    /// Also plot accuracy vs. threshold (ADD-S and ADD(-S), 0–10 cm) as PNG.
    #[arg(long)]
    plot: Option<PathBuf>,
    /// Score only these objects' ground truth (ids, comma-separated): the
    /// LINEMOD protocol, where one network estimates one object and the
    /// others in the frame are clutter. Default: every object.
    #[arg(long, value_delimiter = ',')]
    objects: Vec<u32>,
    /// Exit 0 even when no estimate matched a ground-truth instance (by
    /// default that exits with status 3: an empty results file, or ids of
    /// another dataset, would otherwise read as a real 0 % result).
    #[arg(long)]
    allow_unmatched: bool,
}

/// The arguments of `posekit info`.
#[derive(Args)]
struct InfoArgs {
    /// The network.
    model: Model,
    /// Settings from a JSON or TOML file.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Classes (for networks with per-class outputs).
    #[arg(long, default_value_t = 7)]
    classes: usize,
}

#[derive(Clone, Copy, ValueEnum)]
enum SourceFormat {
    /// Native YCB-Video.
    Ycbv,
    /// DenseFusion's preprocessed LINEMOD.
    Linemod,
}

#[derive(Clone, Copy, ValueEnum)]
enum Model {
    /// The two-branch RGB-D object classifier (the UAV-system paper).
    RgbdClassifier,
    /// The UAV system's pose network: DenseFusion with the ResNet-18-PPM-RRB
    /// colour stream and the iterative refiner (the UAV-system paper).
    Densefusion,
    /// The UAV system's detector: SSD300 on VGG16 (the UAV-system paper).
    Ssd300,
    /// The multi-task VGG16 pose network: translation and quaternion
    /// regressed from the image and the object's mask (the multi-task VGG paper).
    MultitaskVgg,
    /// The UAV system's two-branch RGB-D segmentation U-Net with PPM and
    /// RRBs (the UAV-system paper).
    RgbdUnet,
    /// The keypoint-voting network: per-pixel classes and keypoint
    /// directions from a ResNet-50 v2 pyramid, RANSAC voting and EPnP
    /// (the keypoint-voting paper).
    KeypointVoting,
    /// The centre-voting network: EfficientDet with a BiFPN over P2–P7,
    /// per-pixel classes, centre directions, depth and quaternions, one
    /// RANSAC voting layer for centres, instances and rotation (the centre-voting paper).
    CenterVoting,
    /// The hybrid network's segmentation: RGB, depth and fused streams with
    /// cross-modal and cross-layer modules (the three-stream paper).
    ThreeStreamSeg,
    /// The hybrid network's pose stage: RGB, mask and point features with
    /// CBAM, DenseFusion's heads and refiner (the three-stream paper).
    ThreeStreamPose,
}

#[derive(Clone, Copy, PartialEq, Eq, ValueEnum)]
enum PoseStage {
    /// The estimator's most confident hypothesis.
    Per,
    /// After the refiner's iterations.
    Iter,
}

fn main() -> ExitCode {
    posekit_nn::alloc::keep_freed_memory();
    let cli = Cli::parse();
    // `POSEKIT_CONV=burn` runs the command on burn's kernels (`posekit_nn::ops`).
    let kernels = posekit_nn::ops::ConvKernels::from_env();
    match posekit_nn::ops::with_conv_kernels(kernels, || run(cli.command)) {
        Ok(code) => code,
        Err(e) => {
            warn_line!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

fn run(command: Command) -> Result<ExitCode, Failure> {
    match command {
        Command::Synth(args) => commands::data::synth(args),
        Command::Doctor(args) => commands::data::doctor(args),
        Command::Convert(args) => commands::data::convert(args),
        Command::Train(args) => {
            let (model, out) = (args.model, args.out.clone());
            let code = (model.commands().train)(args)?;
            commands::estimate::record_network(model, &out)?;
            Ok(code)
        }
        Command::Predict(args) => (args.model.commands().predict)(args),
        Command::EvalClassifier(args) => commands::report::eval_classifier(args),
        Command::Eval(args) => commands::report::eval(args),
        Command::Info(args) => (args.model.commands().info)(args),
        Command::Estimate(args) => commands::estimate::estimate(args),
    }
}
