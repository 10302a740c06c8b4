//! The UAV vision system end to end (the UAV-system paper): a synthetic approach in
//! which the camera flies from 6 m to 0.5 m towards a scene of objects,
//! and the trained stages run on every frame as the measured distance
//! calls for them: tiled SSD detection beyond 3 m, crop tracking from 3 m
//! to 1 m, then RGB-D segmentation, look-alike classification and
//! DenseFusion pose estimation with refinement.
//!
//! ```text
//! cargo run --release --example train_ssd
//! cargo run --release --example train_rgbd_classifier
//! cargo run --release --example train_rgbd_unet
//! cargo run --release --example train_densefusion
//! cargo run --release --example uav_pipeline
//! ```
//!
//! It reads the four trained runs those examples leave under
//! `target/posekit-examples/` (`--ssd`, `--segmenter`, `--classifier` and
//! `--pose` name other run directories; `--classifier none` leaves the
//! look-alike correction out), renders the approach and prints a per-frame
//! table (true and measured distance, stage, the target's box or mask IoU,
//! its class, the ADD-S of its pose, per-stage latency, stage switches) and
//! a summary: the switches, the detection recall in the Detect and Track
//! stages, the segmentation IoU, and the ADD-S AUC of the target's poses in
//! the final metre. It writes the table as `report.md` and a few annotated
//! frames (`frame-NNN.png`: boxes, masks, projected model points) under
//! `target/posekit-examples/uav-pipeline/`.
//!
//! The camera is the paper's 1280×960 frame with a 44° horizontal field of
//! view (fx = fy = 1600 px; the paper gives no intrinsics for the UAV's
//! camera), depth in millimetres with 1 mm noise, so the 5–10 cm objects
//! are 15–50 px at the detection distances, the tiles' regime.

mod common;

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use nalgebra::{Rotation3, Vector3};
use posekit_data::bop::Frame;
use posekit_data::image_io::Mask;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::{Intrinsics, LengthUnit, Pose};
use posekit_metrics::HeadlineReport;
use posekit_metrics::ObjectModel;
use posekit_metrics::auc::{accuracy_below, ycb_auc};
use posekit_metrics::pose_errors::{add_m, add_s_m};
use posekit_models::dense_pose::RgbdView;
use posekit_models::ssd::tiling::TrackerConfig;
use posekit_pipeline::annotate::{AnnotationSources, write_annotated};
use posekit_pipeline::{FrameResult, Pipeline, PipelineConfig, PipelineModels, PipelineStage};

/// Frames of the approach.
const FRAMES: usize = 50;
/// Start and end distance of the camera to the scene, metres.
const START_M: f64 = 6.0;
const END_M: f64 = 0.5;
/// The default target: the mug (object 6). Its look-alike, the cup, is not
/// in the scene: the SSD detects the two as one class (the classifier
/// tells them apart once segmentation runs), so beside a cup the detector
/// and the tracker could follow either until then. The classifier still
/// checks the mug's region, which the segmentation may label as the cup.
const DEFAULT_TARGET: u32 = 6;

/// The scene, in the scene's frame (x right, y down, z away from the
/// camera, metres): object index (id − 1), position and rotation (axis
/// angle, radians).
const SCENE: [(usize, [f64; 3], [f64; 3]); 5] = [
    (5, [0.0, 0.0, 0.0], [0.4, 0.9, 0.2]),      // mug
    (0, [-0.13, 0.02, 0.03], [0.6, -0.4, 0.3]), // box
    (2, [0.13, -0.03, 0.02], [-0.3, 0.5, 0.1]), // cone
    (1, [0.05, 0.1, 0.04], [1.2, 0.2, -0.3]),   // cylinder
    (3, [-0.06, -0.1, 0.01], [0.9, 0.0, 0.7]),  // torus
];

struct Runs {
    ssd: PathBuf,
    segmenter: PathBuf,
    classifier: Option<PathBuf>,
    pose: PathBuf,
    target: u32,
}

/// Flies the UAV system (detect, track, segment, classify, estimate) through a synthetic approach.
#[derive(clap::Parser)]
struct Cli {
    /// SSD300 run directory [default: the `train_ssd` example's].
    #[arg(long, value_name = "DIR")]
    ssd: Option<PathBuf>,
    /// Segmentation U-Net run directory [default: the `train_rgbd_unet`
    /// example's].
    #[arg(long, value_name = "DIR")]
    segmenter: Option<PathBuf>,
    /// RGB-D classifier run directory, or `none` to keep the segmentation's
    /// classes [default: the `train_rgbd_classifier` example's].
    #[arg(long, value_name = "DIR|none")]
    classifier: Option<String>,
    /// DenseFusion run directory [default: the `train_densefusion`
    /// example's].
    #[arg(long, value_name = "DIR")]
    pose: Option<PathBuf>,
    /// Object id of the target the UAV approaches.
    #[arg(long, value_name = "OBJ_ID", default_value_t = DEFAULT_TARGET)]
    target: u32,
}

fn runs(examples: &Path) -> Result<Runs, String> {
    let cli: Cli = clap::Parser::parse();
    if !SCENE.iter().any(|o| o.0 + 1 == cli.target as usize) {
        return Err(format!(
            "--target {}: not an object of the scene",
            cli.target
        ));
    }
    let r = Runs {
        ssd: cli.ssd.unwrap_or_else(|| examples.join("ssd/run")),
        segmenter: cli
            .segmenter
            .unwrap_or_else(|| examples.join("rgbd-unet/run-0")),
        classifier: match cli.classifier.as_deref() {
            Some("none") => None,
            Some(dir) => Some(PathBuf::from(dir)),
            None => Some(examples.join("rgbd-classifier/run")),
        },
        pose: cli
            .pose
            .unwrap_or_else(|| examples.join("densefusion/run-rrb")),
        target: cli.target,
    };
    let example = [
        (&r.ssd, "train_ssd"),
        (&r.segmenter, "train_rgbd_unet"),
        (&r.pose, "train_densefusion"),
    ];
    let mut missing: Vec<String> = example
        .iter()
        .filter(|(p, _)| !p.join("config.json").is_file())
        .map(|(p, e)| format!("{} (cargo run --release --example {e})", p.display()))
        .collect();
    if let Some(c) = &r.classifier
        && !c.join("config.json").is_file()
    {
        missing.push(format!(
            "{} (cargo run --release --example train_rgbd_classifier, or --classifier none)",
            c.display()
        ));
    }
    if missing.is_empty() {
        Ok(r)
    } else {
        Err(format!(
            "no trained run at:\n  {}\ntrain the stages first",
            missing.join("\n  ")
        ))
    }
}

fn main() {
    common::main(run);
}

/// The camera's distance to the scene at frame `k`: decelerating, so the
/// final metre, where the pose is estimated, has the most frames.
fn distance(k: usize) -> f64 {
    let s = k as f64 / (FRAMES - 1) as f64;
    END_M + (START_M - END_M) * (1.0 - s).powi(2)
}

/// The objects' poses in the camera frame at frame `k`: the camera flies
/// along its axis with a slow sideways sway (±3 cm) and a slight roll.
fn placed(k: usize) -> Vec<(usize, Pose)> {
    let d = distance(k);
    let t = k as f64 * 0.35;
    let sway = Vector3::new(0.03 * t.sin(), 0.02 * (0.7 * t).cos(), d);
    let roll = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.05 * (0.5 * t).sin());
    SCENE
        .iter()
        .map(|&(index, p, r)| {
            let rot = Rotation3::new(Vector3::from(r));
            let pose = Pose::new(roll * rot, roll * (Vector3::from(p) + sway));
            (index, pose)
        })
        .collect()
}

/// IoU of two masks.
fn mask_iou(a: &Mask, b: &Mask) -> f64 {
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.data.iter().zip(&b.data) {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    if union == 0 {
        0.0
    } else {
        inter as f64 / union as f64
    }
}

/// What the example scores on one frame.
struct Scored {
    true_m: f64,
    /// Box IoU (Detect, Track) or mask IoU (Segment) of the target.
    target_iou: Option<f64>,
    /// The target's ground truth is visible enough to count.
    target_visible: bool,
    add_s_m: Option<f64>,
    /// ADD (the mug is not symmetric: ADD-S forgives a turn of its handle).
    add_m: Option<f64>,
    /// Mean mask IoU of the scene's objects (Segment).
    objects_iou: Option<f64>,
    /// Regions the classifier relabelled or kept: correct, all.
    classified: (usize, usize),
}

fn score(
    frame: &Frame,
    r: &FrameResult,
    true_m: f64,
    target: u32,
    models: &std::collections::BTreeMap<u32, ObjectModel>,
) -> Scored {
    // Instances are in the scene's order; the target appears once.
    let Some(index) = frame.instances.iter().position(|i| i.obj_id == target) else {
        unreachable!("the target is part of the scene");
    };
    let gt = &frame.instances[index];
    let gt_box = frame.visible_box(index);
    let target_visible = gt_box.is_some_and(|(_, px)| px >= 100);
    let mut s = Scored {
        true_m,
        target_iou: None,
        target_visible,
        add_s_m: None,
        add_m: None,
        objects_iou: None,
        classified: (0, 0),
    };
    match r.stage {
        PipelineStage::Detect | PipelineStage::Track => {
            s.target_iou = match (r.target_box, gt_box) {
                (Some(b), Some((g, _))) => Some(b.iou(&g)),
                _ => Some(0.0),
            };
        }
        PipelineStage::Segment => {
            let visib = gt.mask_visib.as_ref();
            s.target_iou = Some(match (r.target(), visib) {
                (Some(t), Some(v)) if t.obj_id == target => mask_iou(&t.mask, v),
                _ => 0.0,
            });
            let pose = r
                .target()
                .filter(|t| t.obj_id == target)
                .and_then(|t| t.pose.as_ref())
                .and_then(|p| p.as_ref().ok())
                .map(|est| est.pose);
            s.add_s_m = pose.map(|p| add_s_m(&p, &gt.pose, &models[&target]));
            s.add_m = pose.map(|p| add_m(&p, &gt.pose, &models[&target]));
            // Each classified region: the object it mostly covers.
            for o in r.objects.iter().filter(|o| o.class_probability.is_some()) {
                let shown = frame
                    .instances
                    .iter()
                    .filter_map(|inst| {
                        let v = inst.mask_visib.as_ref()?;
                        let common = v.data.iter().zip(&o.mask.data).filter(|(a, b)| **a && **b);
                        Some((common.count(), inst.obj_id))
                    })
                    .max();
                if let Some((n, id)) = shown
                    && n > 0
                {
                    s.classified.0 += usize::from(id == o.obj_id);
                    s.classified.1 += 1;
                }
            }
            // Each object: the best IoU of a region labelled as it.
            let ious: Vec<f64> = frame
                .instances
                .iter()
                .filter_map(|inst| {
                    let v = inst.mask_visib.as_ref()?;
                    (v.count() >= 100).then(|| {
                        r.objects
                            .iter()
                            .filter(|o| o.obj_id == inst.obj_id)
                            .map(|o| mask_iou(&o.mask, v))
                            .fold(0.0, f64::max)
                    })
                })
                .collect();
            if !ious.is_empty() {
                s.objects_iou = Some(ious.iter().sum::<f64>() / ious.len() as f64);
            }
        }
    }
    s
}

fn opt_ms(v: Option<f64>) -> String {
    v.map_or("·".into(), |v| format!("{v:.0}"))
}

fn run() -> Result<(), Box<dyn std::error::Error>> {
    let examples = Path::new(env!("CARGO_MANIFEST_DIR")).join("target/posekit-examples");
    let runs = runs(&examples)?;
    let out = examples.join("uav-pipeline");
    std::fs::create_dir_all(&out)?;
    // Pictures of an earlier run would mix with this one's.
    for entry in std::fs::read_dir(&out)? {
        let path = entry?.path();
        let name = path.file_name().unwrap_or_default().to_string_lossy();
        if name.starts_with("frame-") && name.ends_with(".png") {
            std::fs::remove_file(&path)?;
        }
    }
    let device = burn::tensor::Device::flex();
    let t_load = Instant::now();
    let models = PipelineModels::load(
        &runs.ssd,
        &runs.segmenter,
        runs.classifier.as_deref(),
        &runs.pose,
        &device,
    )?;
    let load_s = t_load.elapsed().as_secs_f64();

    let intrinsics = Intrinsics::new(1600.0, 1600.0, 640.0, 480.0)?;
    let generator = SyntheticGenerator::new(SynthConfig {
        width: 1280,
        height: 960,
        intrinsics,
        distance_m: (0.45, START_M + 0.5),
        depth_scale_mm: 1.0,
        depth_noise_mm: 1.0,
        seed: 2026,
        ..SynthConfig::default()
    })?;
    let look_alikes: Vec<u32> = generator
        .look_alikes()
        .iter()
        .flat_map(|l| [l.object, l.twin])
        .collect();
    let info = generator.models_info()?;
    let mut eval_models = std::collections::BTreeMap::new();
    let mut sources = AnnotationSources::default();
    for (i, obj) in generator.objects().iter().enumerate() {
        let id = i as u32 + 1;
        let symmetric = info.get(&id).is_some_and(|m| m.is_symmetric());
        eval_models.insert(
            id,
            ObjectModel::new(&obj.name, &obj.mesh.positions, LengthUnit::Metre, symmetric)?,
        );
        sources.names.insert(id, obj.name.clone());
        sources
            .points
            .insert(id, obj.mesh.positions.iter().step_by(7).copied().collect());
    }
    let target = runs.target;
    let config = PipelineConfig {
        target: Some(target),
        look_alikes,
        // A 45 px square at 1280×960: the segmentation's stray specks
        // (it runs at 160×120) are no objects.
        min_region_pixels: 2000,
        tracker: TrackerConfig {
            expand: 3.0,
            ..TrackerConfig::default()
        },
        ..PipelineConfig::default()
    };
    let mut pipeline = Pipeline::new(models, config, &device)?;

    let mut table = vec![
        "| frame | distance (m) | stage | measured (m) | target IoU | class | ADD-S (cm) | pose conf. | detect / track / segment / classify / pose (ms) | switch |".to_string(),
        "|---:|---:|---|---:|---:|---|---:|---:|---|---|".to_string(),
    ];
    let mut scored = Vec::with_capacity(FRAMES);
    let mut results = Vec::with_capacity(FRAMES);
    let (mut render_s, mut pipeline_s) = (0.0, 0.0);
    let mut pictures = Vec::new();
    let mut last_stage = None;
    let backdrop = 0.35;
    for k in 0..FRAMES {
        let true_m = distance(k);
        let t = Instant::now();
        let frame = generator.render_placed_before(0, k as u32, &placed(k), true_m + backdrop)?;
        render_s += t.elapsed().as_secs_f64();
        let view = RgbdView::of(&frame);
        let t = Instant::now();
        let r = pipeline.process(&view)?;
        pipeline_s += t.elapsed().as_secs_f64();
        let s = score(&frame, &r, true_m, target, &eval_models);
        let target = r.target();
        let class = target.map_or("·".into(), |t| {
            let name = |id: u32| sources.names.get(&id).cloned().unwrap_or_default();
            if t.segmented_as == t.obj_id {
                name(t.obj_id)
            } else {
                format!("{} → {}", name(t.segmented_as), name(t.obj_id))
            }
        });
        let conf = target
            .and_then(|t| t.pose.as_ref())
            .and_then(|p| p.as_ref().ok())
            .map_or("·".into(), |e| format!("{:.2}", e.confidence));
        let l = &r.latency;
        let line = format!(
            "| {k} | {true_m:.2} | {:?} | {} | {} | {class} | {} | {conf} | {} / {} / {} / {} / {} | {} |",
            r.stage,
            r.distance_m.map_or("·".into(), |d| format!("{d:.2}")),
            s.target_iou.map_or("·".into(), |v| format!("{v:.2}")),
            s.add_s_m
                .map_or("·".into(), |v| format!("{:.1}", v * 100.0)),
            opt_ms(l.detect_ms),
            opt_ms(l.track_ms),
            opt_ms(l.segment_ms),
            opt_ms(l.classify_ms),
            opt_ms(l.pose_ms),
            r.switch.map_or(String::new(), |s| format!(
                "{:?} → {:?} ({:?})",
                s.from, s.to, s.reason
            )),
        );
        println!("{line}");
        table.push(line);
        // Pictures: the first frame, the first of each later stage, the last.
        if last_stage != Some(r.stage) || k + 1 == FRAMES {
            let path = out.join(format!("frame-{k:03}.png"));
            write_annotated(&path, &frame.rgb, &r, &frame.intrinsics, &sources)?;
            pictures.push(path);
        }
        last_stage = Some(r.stage);
        scored.push(s);
        results.push(r);
    }

    // Summary.
    let mut md = String::new();
    writeln!(
        md,
        "# UAV pipeline on a synthetic approach\n\n{FRAMES} frames of 1280×960 from {START_M} m to {END_M} m; target: the {} (object {target}), among the box, the cone, the cylinder and the torus. Runs: SSD `{}`, segmentation `{}`, classifier `{}`, pose `{}`.\n",
        sources.names[&target],
        runs.ssd.display(),
        runs.segmenter.display(),
        runs.classifier
            .as_ref()
            .map_or("none".into(), |p| p.display().to_string()),
        runs.pose.display(),
    )?;
    writeln!(md, "## Stage switches\n")?;
    for (k, r) in results.iter().enumerate() {
        if let Some(s) = r.switch {
            writeln!(
                md,
                "- frame {k} at {:.2} m (measured {}): {:?} → {:?} ({:?})",
                scored[k].true_m,
                r.distance_m.map_or("·".into(), |d| format!("{d:.2} m")),
                s.from,
                s.to,
                s.reason
            )?;
        }
    }
    let recall = |stage: PipelineStage| {
        let frames: Vec<&Scored> = results
            .iter()
            .zip(&scored)
            .filter(|(r, s)| r.stage == stage && s.target_visible)
            .map(|(_, s)| s)
            .collect();
        let found = frames
            .iter()
            .filter(|s| s.target_iou.is_some_and(|v| v >= 0.5))
            .count();
        (found, frames.len())
    };
    let (df, dn) = recall(PipelineStage::Detect);
    let (tf, tn) = recall(PipelineStage::Track);
    let seg: Vec<&Scored> = results
        .iter()
        .zip(&scored)
        .filter(|(r, _)| r.stage == PipelineStage::Segment)
        .map(|(_, s)| s)
        .collect();
    let mean = |v: &[f64]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().sum::<f64>() / v.len() as f64
        }
    };
    let target_ious: Vec<f64> = seg.iter().filter_map(|s| s.target_iou).collect();
    let object_ious: Vec<f64> = seg.iter().filter_map(|s| s.objects_iou).collect();
    // ADD-S of the target in every frame of the final metre; a frame
    // without a pose of the target counts as missed.
    let final_metre: Vec<f64> = scored
        .iter()
        .filter(|s| s.true_m <= 1.0)
        .map(|s| s.add_s_m.unwrap_or(f64::INFINITY))
        .collect();
    let final_add: Vec<f64> = scored
        .iter()
        .filter(|s| s.true_m <= 1.0)
        .map(|s| s.add_m.unwrap_or(f64::INFINITY))
        .collect();
    let (auc, add_auc) = if final_metre.is_empty() {
        (f64::NAN, f64::NAN)
    } else {
        (ycb_auc(&final_metre, 0.1)?, ycb_auc(&final_add, 0.1)?)
    };
    let pct = |a: usize, b: usize| {
        if b == 0 {
            "—".to_string()
        } else {
            format!("{a}/{b} ({:.0} %)", 100.0 * a as f64 / b as f64)
        }
    };
    writeln!(md, "\n## Summary\n")?;
    writeln!(md, "| measure | value |\n|---|---:|")?;
    writeln!(
        md,
        "| target found (IoU ≥ 0.5), Detect frames | {} |",
        pct(df, dn)
    )?;
    writeln!(
        md,
        "| target found (IoU ≥ 0.5), Track frames | {} |",
        pct(tf, tn)
    )?;
    writeln!(
        md,
        "| target mask IoU, Segment frames (mean of {}) | {:.3} |",
        target_ious.len(),
        mean(&target_ious)
    )?;
    writeln!(
        md,
        "| objects' mask IoU, Segment frames (mean) | {:.3} |",
        mean(&object_ious)
    )?;
    let (right, asked) = scored
        .iter()
        .fold((0, 0), |(a, b), s| (a + s.classified.0, b + s.classified.1));
    writeln!(
        md,
        "| look-alike regions classified right, Segment frames | {} |",
        pct(right, asked)
    )?;
    writeln!(
        md,
        "| target ADD-S AUC (< 10 cm), final metre ({} frames) | {:.1} |",
        final_metre.len(),
        100.0 * auc
    )?;
    writeln!(
        md,
        "| target ADD AUC (< 10 cm), final metre | {:.1} |",
        100.0 * add_auc
    )?;
    if !final_metre.is_empty() {
        writeln!(
            md,
            "| target ADD-S < 2 cm, final metre | {:.1} % |",
            100.0 * accuracy_below(&final_metre, 0.02)
        )?;
    }
    let stage_ms = |f: fn(&FrameResult) -> Option<f64>| {
        let v: Vec<f64> = results.iter().filter_map(f).collect();
        if v.is_empty() {
            "·".to_string()
        } else {
            format!("{:.0} ms ({} frames)", mean(&v), v.len())
        }
    };
    writeln!(
        md,
        "| detect, mean | {} |",
        stage_ms(|r| r.latency.detect_ms)
    )?;
    writeln!(md, "| track, mean | {} |", stage_ms(|r| r.latency.track_ms))?;
    writeln!(
        md,
        "| segment, mean | {} |",
        stage_ms(|r| r.latency.segment_ms)
    )?;
    writeln!(
        md,
        "| classify, mean | {} |",
        stage_ms(|r| r.latency.classify_ms)
    )?;
    writeln!(md, "| pose, mean | {} |", stage_ms(|r| r.latency.pose_ms))?;
    writeln!(
        md,
        "| wall time: loading {load_s:.1} s, rendering {render_s:.1} s, pipeline {pipeline_s:.1} s | {:.1} s |",
        load_s + render_s + pipeline_s
    )?;
    writeln!(md, "\n## Frames\n\n{}", table.join("\n"))?;
    writeln!(
        md,
        "\nPictures: {}.",
        pictures
            .iter()
            .filter_map(|p| p.file_name())
            .map(|n| format!("`{}`", n.to_string_lossy()))
            .collect::<Vec<_>>()
            .join(", ")
    )?;
    std::fs::write(out.join("report.md"), &md)?;
    let share = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            100.0 * a as f64 / b as f64
        }
    };
    let mut headline = HeadlineReport::new("uav_pipeline");
    headline.seconds = load_s + render_s + pipeline_s;
    headline
        .set("detect.found", share(df, dn))
        .set("track.found", share(tf, tn))
        .set("segment.target_mask_iou", mean(&target_ious))
        .set("segment.objects_mask_iou", mean(&object_ious))
        .set("classify.right", share(right, asked))
        .set("final_metre.add_s_auc", 100.0 * auc)
        .set("final_metre.add_auc", 100.0 * add_auc)
        .set(
            "final_metre.add_s_2cm",
            if final_metre.is_empty() {
                f64::NAN
            } else {
                100.0 * accuracy_below(&final_metre, 0.02)
            },
        );
    headline.write(&out.join("report.json"))?;
    let summary = md
        .split("\n## Frames")
        .next()
        .unwrap_or_default()
        .to_string();
    println!("\n{summary}\nReport: {}", out.join("report.md").display());
    Ok(())
}
