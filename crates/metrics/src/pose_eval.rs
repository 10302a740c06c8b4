//! Accumulating pose evaluation over a test set: per-instance errors per
//! object, then every standard pose metric per object, as the mean over
//! objects, and pooled over all instances.
//!
//! The YCB-Video "ALL" row pools every instance before computing the AUC,
//! which differs from the mean of per-object AUCs (the UAV-system paper); both
//! are reported. LINEMOD tables report the mean over objects.

use std::collections::BTreeMap;

use posekit_geometry::{Intrinsics, Pose};
use serde::{Deserialize, Serialize};

use crate::auc::{accuracy_below, ycb_auc};
use crate::error::{MetricsError, Result};
use crate::model::ObjectModel;
use crate::pose_config::PoseMetricsConfig;
use crate::pose_errors::{add_m, add_s_m, proj_2d_px, rotation_error_deg, translation_error_m};
use crate::report::{PoseReport, PoseRow, json_float};

/// The errors of one test instance. A missed detection has every error
/// set to infinity, so it counts as a failure everywhere.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct InstanceErrors {
    /// ADD, metres.
    #[serde(with = "json_float")]
    pub add_m: f64,
    /// ADD-S, metres.
    #[serde(with = "json_float")]
    pub add_s_m: f64,
    /// ADD-S if the object is symmetric, else ADD, metres.
    #[serde(with = "json_float")]
    pub add_or_add_s_m: f64,
    /// Mean 2D projection error, pixels (infinite if the prediction puts
    /// the model behind the camera).
    #[serde(with = "json_float")]
    pub proj_2d_px: f64,
    /// Rotation error, degrees.
    #[serde(with = "json_float")]
    pub rotation_deg: f64,
    /// Translation error, metres.
    #[serde(with = "json_float")]
    pub translation_m: f64,
}

impl InstanceErrors {
    /// The errors of a missed instance.
    pub const MISSED: Self = Self {
        add_m: f64::INFINITY,
        add_s_m: f64::INFINITY,
        add_or_add_s_m: f64::INFINITY,
        proj_2d_px: f64::INFINITY,
        rotation_deg: f64::INFINITY,
        translation_m: f64::INFINITY,
    };

    /// Computes every error of one prediction.
    pub fn compute(pred: &Pose, gt: &Pose, model: &ObjectModel, intrinsics: &Intrinsics) -> Self {
        if !pred.is_finite() {
            return Self::MISSED;
        }
        let add = add_m(pred, gt, model);
        let add_s = add_s_m(pred, gt, model);
        Self {
            add_m: add,
            add_s_m: add_s,
            add_or_add_s_m: if model.symmetric() { add_s } else { add },
            proj_2d_px: proj_2d_px(pred, gt, model, intrinsics).unwrap_or(f64::INFINITY),
            rotation_deg: rotation_error_deg(pred, gt),
            translation_m: translation_error_m(pred, gt),
        }
    }
}

/// Collects instance errors per object and turns them into a [`PoseReport`].
#[derive(Debug)]
pub struct PoseEvaluator {
    config: PoseMetricsConfig,
    models: BTreeMap<u32, ObjectModel>,
    errors: BTreeMap<u32, Vec<InstanceErrors>>,
}

impl PoseEvaluator {
    /// An evaluator with no objects yet.
    pub fn new(config: PoseMetricsConfig) -> Self {
        Self {
            config,
            models: BTreeMap::new(),
            errors: BTreeMap::new(),
        }
    }

    /// Registers the model of object `id`.
    pub fn add_object(&mut self, id: u32, model: ObjectModel) {
        self.models.insert(id, model);
    }

    /// The registered model of `id`.
    pub fn model(&self, id: u32) -> Option<&ObjectModel> {
        self.models.get(&id)
    }

    /// Records one instance of object `id`: `pred = None` is a missed
    /// detection (a failure under every metric).
    pub fn update(
        &mut self,
        id: u32,
        pred: Option<&Pose>,
        gt: &Pose,
        intrinsics: &Intrinsics,
    ) -> Result<InstanceErrors> {
        let model = self
            .models
            .get(&id)
            .ok_or(MetricsError::UnknownObject(id))?;
        let e = match pred {
            Some(p) => InstanceErrors::compute(p, gt, model, intrinsics),
            None => InstanceErrors::MISSED,
        };
        self.errors.entry(id).or_default().push(e);
        Ok(e)
    }

    /// Records precomputed errors (e.g. from another tool).
    pub fn update_errors(&mut self, id: u32, errors: InstanceErrors) -> Result<()> {
        if !self.models.contains_key(&id) {
            return Err(MetricsError::UnknownObject(id));
        }
        self.errors.entry(id).or_default().push(errors);
        Ok(())
    }

    /// Forgets every recorded instance (models stay registered).
    pub fn reset(&mut self) {
        self.errors.clear();
    }

    /// Every metric per object (objects with no instance are left out), the
    /// mean over objects, and all instances pooled.
    pub fn compute(&self) -> Result<PoseReport> {
        let mut rows = Vec::new();
        let mut pooled: Vec<(InstanceErrors, f64)> = Vec::new();
        for (id, errs) in &self.errors {
            let model = &self.models[id];
            let with_d: Vec<(InstanceErrors, f64)> =
                errs.iter().map(|e| (*e, model.diameter_m())).collect();
            rows.push(self.row(model.name(), Some(*id), &with_d)?);
            pooled.extend(with_d);
        }
        let mean = PoseRow::mean_of("MEAN (per object)", &rows);
        let all = self.row("ALL (pooled)", None, &pooled)?;
        Ok(PoseReport {
            config: self.config,
            objects: rows,
            mean,
            all,
        })
    }

    fn row(
        &self,
        name: &str,
        object_id: Option<u32>,
        errs: &[(InstanceErrors, f64)],
    ) -> Result<PoseRow> {
        let c = &self.config;
        let n = errs.len();
        let col =
            |f: fn(&InstanceErrors) -> f64| errs.iter().map(|(e, _)| f(e)).collect::<Vec<f64>>();
        let share = |pred: &dyn Fn(&(InstanceErrors, f64)) -> bool| {
            if n == 0 {
                0.0
            } else {
                errs.iter().filter(|x| pred(x)).count() as f64 / n as f64
            }
        };
        let add_s = col(|e| e.add_s_m);
        let add_or = col(|e| e.add_or_add_s_m);
        let add = col(|e| e.add_m);
        Ok(PoseRow {
            name: name.to_string(),
            object_id,
            instances: n,
            auc_add_s: 100.0 * ycb_auc(&add_s, c.auc_max_threshold_m)?,
            auc_add_or_add_s: 100.0 * ycb_auc(&add_or, c.auc_max_threshold_m)?,
            auc_add: 100.0 * ycb_auc(&add, c.auc_max_threshold_m)?,
            add_s_below_threshold: 100.0 * accuracy_below(&add_s, c.add_s_threshold_m),
            add_or_add_s_below_diameter_fraction: 100.0
                * share(&|(e, d)| e.add_or_add_s_m < c.add_diameter_fraction * d),
            add_below_diameter_fraction: 100.0
                * share(&|(e, d)| e.add_m < c.add_diameter_fraction * d),
            proj_2d_below_threshold: 100.0 * share(&|(e, _)| e.proj_2d_px < c.proj_2d_threshold_px),
            deg_cm: 100.0
                * share(&|(e, _)| {
                    e.rotation_deg < c.max_rotation_deg
                        && e.translation_m < c.max_translation_cm / 100.0
                }),
            median_add_s_m: median(&add_s),
            median_rotation_deg: median(&col(|e| e.rotation_deg)),
            median_translation_m: median(&col(|e| e.translation_m)),
        })
    }
}

/// Median (NaN for an empty list; infinities sort last).
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}
