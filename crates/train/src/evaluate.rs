//! Pose evaluation of a BOP results CSV against a BOP dataset's ground
//! truth: every metric of [`posekit_metrics`] per object, averaged over
//! objects and pooled, plus the accuracy-vs-threshold curve.
//!
//! Estimates are matched to ground-truth instances per image and object:
//! in descending score order, each estimate takes the unmatched instance
//! it fits best (smallest ADD(-S)); instances left without an estimate
//! count as missed (a failure under every metric), as in the BOP toolkit.
//! Results from other tools work as long as they follow the BOP CSV format.

use std::collections::BTreeMap;
use std::path::Path;

use posekit_data::bop::{BopDataset, BopResult, ModelInfo, read_results_csv};
use posekit_geometry::{LengthUnit, Symmetries};
use posekit_metrics::PoseMetricsConfig;
use posekit_metrics::model::ObjectModel;
use posekit_metrics::pose_eval::{InstanceErrors, PoseEvaluator};
use posekit_metrics::report::PoseReport;

use crate::error::{Result, TrainError};
use crate::plot::{PlotSpec, Series, line_plot};

/// The outcome of [`evaluate_results`].
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// Every metric per object, mean over objects, pooled.
    pub report: PoseReport,
    /// Per object id: the errors of each ground-truth instance.
    pub errors: BTreeMap<u32, Vec<InstanceErrors>>,
    /// Estimates that matched no ground-truth instance (extra detections,
    /// or ids of another scene, image or object).
    pub unmatched_estimates: usize,
    /// Estimates that matched a ground-truth instance.
    pub matched_estimates: usize,
    /// Ground-truth instances of the split.
    pub instances: usize,
    /// Of those, the ones no estimate matched (scored as failures).
    pub missed_instances: usize,
}

/// The `models_info.json` entry of object `obj_id`; an object missing from
/// it is an error naming the file.
pub fn model_info(ds: &BopDataset, obj_id: u32) -> Result<&ModelInfo> {
    ds.models_info()
        .get(&obj_id)
        .ok_or_else(|| TrainError::Config {
            field: "objects".into(),
            reason: format!(
                "object {obj_id} is not in {}",
                ds.root().join("models/models_info.json").display()
            ),
        })
}

/// The symmetries (metres) `models_info.json` declares for each of
/// `obj_ids`; an entry that is missing or malformed is an error naming the
/// file.
pub fn object_symmetries(ds: &BopDataset, obj_ids: &[u32]) -> Result<Vec<Symmetries>> {
    obj_ids
        .iter()
        .map(|&id| {
            model_info(ds, id)?
                .symmetries()
                .map_err(|reason| TrainError::Config {
                    field: "objects".into(),
                    reason: format!(
                        "{}: object {id}: {reason}",
                        ds.root().join("models/models_info.json").display()
                    ),
                })
        })
        .collect()
}

/// The evaluation model of object `obj_id` of a BOP dataset: its mesh
/// vertices (mm → m) and its `models_info` symmetry, named `obj_NNNNNN`.
/// Errors: an object missing from `models_info.json`, an unreadable or
/// degenerate model file (named).
pub fn load_object_model(ds: &BopDataset, obj_id: u32) -> Result<ObjectModel> {
    let info = model_info(ds, obj_id)?;
    let mesh = ds.load_model(obj_id)?;
    Ok(ObjectModel::new(
        format!("obj_{obj_id:06}"),
        &mesh.positions,
        LengthUnit::Millimetre,
        info.is_symmetric(),
    )
    .map_err(|e| posekit_data::DatasetError::Format {
        path: ds.model_path(obj_id),
        reason: e.to_string(),
    })?)
}

/// Evaluates the results CSV at `results` against split `split` of the BOP
/// dataset at `data`.
pub fn evaluate_results(
    data: &Path,
    split: &str,
    results: &Path,
    config: PoseMetricsConfig,
) -> Result<Evaluation> {
    evaluate_results_of(data, split, results, config, None)
}

/// [`evaluate_results`] on the ground truth of the objects `objects` only
/// (`None`: every object). The LINEMOD protocol scores the one object a
/// network estimates; the other objects of its frames are clutter, and an
/// estimate of one of them counts as unmatched.
pub fn evaluate_results_of(
    data: &Path,
    split: &str,
    results: &Path,
    config: PoseMetricsConfig,
    objects: Option<&[u32]>,
) -> Result<Evaluation> {
    let ds = BopDataset::open(data)?;
    let estimates = read_results_csv(results)?;
    let mut by_key: BTreeMap<(u32, u32, u32), Vec<&BopResult>> = BTreeMap::new();
    for r in &estimates {
        by_key
            .entry((r.scene_id, r.im_id, r.obj_id))
            .or_default()
            .push(r);
    }
    let mut evaluator = PoseEvaluator::new(config);
    let mut errors: BTreeMap<u32, Vec<InstanceErrors>> = BTreeMap::new();
    let mut matched = 0usize;
    let mut missed = 0usize;
    let scenes = ds.scene_ids(split)?;
    if scenes.is_empty() {
        return Err(TrainError::EmptyData {
            path: data.join(split),
            reason: "the split has no scenes".into(),
        });
    }
    for scene_id in scenes {
        let scene = ds.scene(split, scene_id)?;
        let gt_path = scene.dir.join("scene_gt.json");
        for (&im_id, entries) in &scene.gt {
            let Some(cam) = scene.camera.get(&im_id) else {
                continue;
            };
            let k = cam
                .intrinsics()
                .map_err(|reason| posekit_data::DatasetError::Format {
                    path: scene.dir.join("scene_camera.json"),
                    reason: format!("image {im_id}: {reason}"),
                })?;
            let mut by_obj: BTreeMap<u32, Vec<posekit_geometry::Pose>> = BTreeMap::new();
            for e in entries {
                let pose = e
                    .pose()
                    .map_err(|reason| posekit_data::DatasetError::Format {
                        path: gt_path.clone(),
                        reason: format!("image {im_id}: {reason}"),
                    })?;
                by_obj.entry(e.obj_id).or_default().push(pose);
            }
            for (obj_id, gts) in by_obj {
                if objects.is_some_and(|o| !o.contains(&obj_id)) {
                    continue;
                }
                if evaluator.model(obj_id).is_none() {
                    evaluator.add_object(obj_id, load_object_model(&ds, obj_id)?);
                }
                let model = evaluator.model(obj_id).expect("registered above");
                let mut cands: Vec<&BopResult> = by_key
                    .get(&(scene_id, im_id, obj_id))
                    .cloned()
                    .unwrap_or_default();
                cands.sort_by(|a, b| b.score.total_cmp(&a.score));
                let mut best: Vec<Option<InstanceErrors>> = vec![None; gts.len()];
                for est in cands {
                    let choice = gts
                        .iter()
                        .enumerate()
                        .filter(|(i, _)| best[*i].is_none())
                        .map(|(i, gt)| (i, InstanceErrors::compute(&est.pose, gt, model, &k)))
                        .min_by(|a, b| a.1.add_or_add_s_m.total_cmp(&b.1.add_or_add_s_m));
                    if let Some((i, e)) = choice {
                        best[i] = Some(e);
                        matched += 1;
                    }
                }
                for e in best {
                    missed += usize::from(e.is_none());
                    let e = e.unwrap_or(InstanceErrors::MISSED);
                    evaluator
                        .update_errors(obj_id, e)
                        .map_err(|e| TrainError::Config {
                            field: "results".into(),
                            reason: e.to_string(),
                        })?;
                    errors.entry(obj_id).or_default().push(e);
                }
            }
        }
    }
    if errors.is_empty() {
        return Err(TrainError::EmptyData {
            path: data.join(split),
            reason: match objects {
                Some(o) => format!("no ground-truth instances of objects {o:?}"),
                None => "no ground-truth instances".into(),
            },
        });
    }
    let report = evaluator.compute().map_err(|e| TrainError::Config {
        field: "results".into(),
        reason: e.to_string(),
    })?;
    let instances = errors.values().map(Vec::len).sum();
    Ok(Evaluation {
        report,
        errors,
        unmatched_estimates: estimates.len() - matched,
        matched_estimates: matched,
        instances,
        missed_instances: missed,
    })
}

impl Evaluation {
    /// Share of instances (pooled) whose ADD-S and ADD(-S) are below each
    /// threshold from 0 to `max_m`, in `steps` steps: the accuracy-vs-threshold
    /// curves whose areas are the YCB-Video AUCs.
    pub fn accuracy_curves(&self, max_m: f64, steps: usize) -> [Series; 2] {
        let all: Vec<&InstanceErrors> = self.errors.values().flatten().collect();
        let n = all.len().max(1) as f64;
        let curve = |f: fn(&InstanceErrors) -> f64, name: &str| Series {
            name: name.into(),
            points: (0..=steps)
                .map(|i| {
                    let t = max_m * i as f64 / steps as f64;
                    let ok = all.iter().filter(|e| f(e) < t).count() as f64;
                    (t * 100.0, 100.0 * ok / n)
                })
                .collect(),
        };
        [
            curve(|e| e.add_s_m, "ADD-S"),
            curve(|e| e.add_or_add_s_m, "ADD(-S)"),
        ]
    }

    /// Writes the accuracy-vs-threshold plot (0–10 cm) to `path`.
    pub fn plot(&self, path: &Path) -> Result<()> {
        line_plot(
            path,
            &PlotSpec {
                title: "accuracy vs. threshold (all instances)",
                x_label: "threshold (cm)",
                y_label: "accuracy (%)",
                log_y: false,
            },
            &self.accuracy_curves(self.report.config.auc_max_threshold_m, 200),
        )
    }
}
