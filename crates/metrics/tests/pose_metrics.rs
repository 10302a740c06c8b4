//! Pose metrics on the real YCB-Video model point sets
//! (tests/fixtures/ycbv-sample/models, 2621 points each, metres).

use std::path::PathBuf;

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::{Intrinsics, LengthUnit, Pose};
use posekit_metrics::{
    InstanceErrors, ObjectModel, PoseEvaluator, PoseMetricsConfig, PoseReport, add_m, add_s_m,
    proj_2d_px,
};
use proptest::prelude::*;
use rand::{RngExt, SeedableRng, rngs::StdRng};

fn fixture_models() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/ycbv-sample/models")
}

fn read_xyz(name: &str) -> Vec<Point3<f64>> {
    let path = fixture_models().join(name).join("points.xyz");
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            Point3::new(v[0], v[1], v[2])
        })
        .collect()
}

fn ycb_camera() -> Intrinsics {
    Intrinsics::new(1066.778, 1067.487, 312.9869, 241.3109).unwrap()
}

fn random_pose(rng: &mut StdRng) -> Pose {
    Pose::random(rng, 0.1, 0.6..1.2)
}

#[test]
fn every_ycb_model_has_zero_error_at_the_ground_truth() {
    let mut rng = StdRng::seed_from_u64(1);
    let mut names: Vec<String> = std::fs::read_dir(fixture_models())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names.len(), 21);
    for name in &names {
        let pts = read_xyz(name);
        assert_eq!(pts.len(), 2621, "{name}");
        let model = ObjectModel::new(name.clone(), &pts, LengthUnit::Metre, false).unwrap();
        // YCB objects are 5–50 cm across.
        assert!(
            (0.05..0.5).contains(&model.diameter_m()),
            "{name}: {}",
            model.diameter_m()
        );
        let gt = random_pose(&mut rng);
        assert_eq!(add_m(&gt, &gt, &model), 0.0);
        assert!(add_s_m(&gt, &gt, &model) < 1e-12);
        assert!(proj_2d_px(&gt, &gt, &model, &ycb_camera()).unwrap() < 1e-12);
    }
}

#[test]
fn add_s_matches_brute_force_nearest_neighbours() {
    let pts = read_xyz("025_mug");
    let model = ObjectModel::new("mug", &pts, LengthUnit::Metre, false).unwrap();
    let mut rng = StdRng::seed_from_u64(2);
    for _ in 0..3 {
        let gt = random_pose(&mut rng);
        let pred = random_pose(&mut rng);
        let a = gt.transform_points(&pts);
        let b = pred.transform_points(&pts);
        let brute: f64 = a
            .iter()
            .map(|p| {
                b.iter()
                    .map(|q| (p - q).norm())
                    .fold(f64::INFINITY, f64::min)
            })
            .sum::<f64>()
            / pts.len() as f64;
        assert!((add_s_m(&pred, &gt, &model) - brute).abs() < 1e-12);
    }
}

#[test]
fn add_s_is_invariant_under_a_model_symmetry() {
    // A ring of 36 points × 5 heights is exactly symmetric under 10° about z.
    let pts: Vec<_> = (0..36)
        .flat_map(|i| {
            let a = (i as f64 * 10.0).to_radians();
            (0..5).map(move |h| Point3::new(0.04 * a.cos(), 0.04 * a.sin(), 0.02 * h as f64))
        })
        .collect();
    let model = ObjectModel::new("ring", &pts, LengthUnit::Metre, true).unwrap();
    let mut rng = StdRng::seed_from_u64(3);
    for k in 1..36 {
        let gt = random_pose(&mut rng);
        let sym = Rotation3::from_axis_angle(&Vector3::z_axis(), (k as f64 * 10.0).to_radians());
        let pred = gt.compose(&Pose::new(sym, Vector3::zeros()));
        assert!(add_s_m(&pred, &gt, &model) < 1e-12, "k = {k}");
        assert!(add_m(&pred, &gt, &model) > 1e-3, "k = {k}");
    }
}

#[test]
fn metrics_do_not_change_between_millimetres_and_metres() {
    let pts_m = read_xyz("061_foam_brick");
    let pts_mm: Vec<_> = pts_m.iter().map(|p| p * 1000.0).collect();
    let in_m = ObjectModel::new("brick", &pts_m, LengthUnit::Metre, false).unwrap();
    let in_mm = ObjectModel::new("brick", &pts_mm, LengthUnit::Millimetre, false).unwrap();
    assert!((in_m.diameter_m() - in_mm.diameter_m()).abs() < 1e-15);
    let mut rng = StdRng::seed_from_u64(4);
    for _ in 0..10 {
        let gt = random_pose(&mut rng);
        let pred = random_pose(&mut rng);
        // The same poses written with millimetre translations, unit stated.
        let gt_mm = Pose::from_rotation_translation_in(
            gt.rotation.matrix(),
            &gt.translation_in(LengthUnit::Millimetre),
            LengthUnit::Millimetre,
        )
        .unwrap();
        let pred_mm = Pose::from_rotation_translation_in(
            pred.rotation.matrix(),
            &(pred.translation * 1000.0),
            LengthUnit::Millimetre,
        )
        .unwrap();
        let a = InstanceErrors::compute(&pred, &gt, &in_m, &ycb_camera());
        let b = InstanceErrors::compute(&pred_mm, &gt_mm, &in_mm, &ycb_camera());
        let close = |x: f64, y: f64| (x - y).abs() <= 1e-12 * (1.0 + x.abs());
        assert!(
            close(a.add_m, b.add_m) && close(a.add_s_m, b.add_s_m),
            "{a:?} vs {b:?}"
        );
        assert!(close(a.proj_2d_px, b.proj_2d_px) && close(a.translation_m, b.translation_m));
    }
    // A diameter from models_info.json in mm lands in metres.
    let published = ObjectModel::new("brick", &pts_mm, LengthUnit::Millimetre, false)
        .unwrap()
        .with_diameter(122.0, LengthUnit::Millimetre)
        .unwrap();
    assert!((published.diameter_m() - 0.122).abs() < 1e-15);
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    /// ADD-S ≤ ADD for every pose pair: the nearest neighbour is never
    /// farther than the corresponding point.
    #[test]
    fn add_s_never_exceeds_add(seed in any::<u64>(), scale in 0.0f64..1.0) {
        thread_local! {
            static MODEL: ObjectModel =
                ObjectModel::new("drill", &read_xyz("035_power_drill"), LengthUnit::Metre, false).unwrap();
        }
        let mut rng = StdRng::seed_from_u64(seed);
        let gt = random_pose(&mut rng);
        // Predictions from near-perfect (scale → 0) to arbitrary.
        let delta = Pose::from_axis_angle_translation(
            &(random_rotation(&mut rng).scaled_axis() * scale),
            Vector3::new(rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05), rng.random_range(-0.05..0.05)) * scale,
        ).unwrap();
        let pred = delta.compose(&gt);
        MODEL.with(|m| {
            let add = add_m(&pred, &gt, m);
            let add_s = add_s_m(&pred, &gt, m);
            prop_assert!(add_s <= add + 1e-15, "ADD-S {add_s} > ADD {add}");
            Ok(())
        })?;
    }
}

// -------------------------------------------------------------------------
// Accumulated evaluation
// -------------------------------------------------------------------------

fn two_object_evaluator() -> PoseEvaluator {
    let mut ev = PoseEvaluator::new(PoseMetricsConfig::default());
    ev.add_object(
        1,
        ObjectModel::new("a", &read_xyz("009_gelatin_box"), LengthUnit::Metre, false).unwrap(),
    );
    ev.add_object(
        2,
        ObjectModel::new("b", &read_xyz("025_mug"), LengthUnit::Metre, true).unwrap(),
    );
    ev
}

fn errors_with_add_s(add_s_m: f64) -> InstanceErrors {
    InstanceErrors {
        add_m: add_s_m,
        add_s_m,
        add_or_add_s_m: add_s_m,
        proj_2d_px: 1.0,
        rotation_deg: 1.0,
        translation_m: 0.01,
    }
}

#[test]
fn pooled_auc_differs_from_the_mean_of_objects() {
    let mut ev = two_object_evaluator();
    for d in [0.01, 0.03] {
        ev.update_errors(1, errors_with_add_s(d)).unwrap();
    }
    for d in [0.0, 0.05, 0.2] {
        ev.update_errors(2, errors_with_add_s(d)).unwrap();
    }
    let r = ev.compute().unwrap();
    // Object a: d = [.01, .03], acc = [.5, 1]; area = .01·.5 + .02·1 + .07·1 = .095 → 95%.
    assert!(
        (r.objects[0].auc_add_s - 95.0).abs() < 1e-9,
        "{}",
        r.objects[0].auc_add_s
    );
    // Object b: n = 3, finite d = [0, .05], acc = [1/3, 2/3];
    // area = 0·1/3 + .05·2/3 + .05·2/3 = 1/15 → 66.67%.
    assert!((r.objects[1].auc_add_s - 200.0 / 3.0).abs() < 1e-9);
    // Mean of objects: (95 + 66.67)/2 = 80.83%.
    assert!((r.mean.auc_add_s - (95.0 + 200.0 / 3.0) / 2.0).abs() < 1e-9);
    // Pooled: n = 5, d = [0, .01, .03, .05], acc = [.2, .4, .6, .8];
    // area = .01·.4 + .02·.6 + .02·.8 + .05·.8 = .072 → 72%.
    assert!((r.all.auc_add_s - 72.0).abs() < 1e-9, "{}", r.all.auc_add_s);
    // < 2 cm: a has 0.01 of 2 (50%), b has 0.0 of 3 (33.3%), pooled 2 of 5 (40%).
    assert!((r.objects[0].add_s_below_threshold - 50.0).abs() < 1e-9);
    assert!((r.objects[1].add_s_below_threshold - 100.0 / 3.0).abs() < 1e-9);
    assert!((r.all.add_s_below_threshold - 40.0).abs() < 1e-9);
    assert_eq!(r.all.instances, 5);
}

#[test]
fn missed_detections_fail_every_metric_and_reports_serialise() {
    let mut ev = two_object_evaluator();
    let k = ycb_camera();
    let gt = Pose::new(Rotation3::identity(), Vector3::new(0.0, 0.0, 0.8));
    let near = Pose::new(Rotation3::identity(), Vector3::new(0.001, 0.0, 0.8));
    let e = ev.update(1, Some(&near), &gt, &k).unwrap();
    assert!((e.add_m - 0.001).abs() < 1e-12);
    // A 1 mm shift along x moves each projection by fx · 0.001 / Z along u
    // (about 1066.778 · 0.001 / 0.8 = 1.33 px), Z = 0.8 + z of the point.
    let pts = ev.model(1).unwrap().points_m();
    let expected = pts.iter().map(|p| k.fx * 0.001 / (0.8 + p.z)).sum::<f64>() / pts.len() as f64;
    assert!(
        (e.proj_2d_px - expected).abs() < 1e-9,
        "{} vs {expected}",
        e.proj_2d_px
    );
    assert!((expected - 1.3335).abs() < 0.01);
    ev.update(1, None, &gt, &k).unwrap();
    let nan_pose = Pose::new(
        Rotation3::from_matrix_unchecked(Matrix3::from_element(f64::NAN)),
        gt.translation,
    );
    assert_eq!(
        ev.update(1, Some(&nan_pose), &gt, &k).unwrap(),
        InstanceErrors::MISSED
    );
    assert!(
        ev.update(9, Some(&gt), &gt, &k).is_err(),
        "unknown object id"
    );
    let r = ev.compute().unwrap();
    let row = &r.objects[0];
    assert_eq!(row.instances, 3);
    assert!((row.add_or_add_s_below_diameter_fraction - 100.0 / 3.0).abs() < 1e-9);
    assert!((row.proj_2d_below_threshold - 100.0 / 3.0).abs() < 1e-9);
    assert!((row.deg_cm - 100.0 / 3.0).abs() < 1e-9);
    let md = r.to_markdown();
    assert!(md.lines().count() == 2 + 1 + 2, "{md}");
    assert!(md.contains("| ALL (pooled) | 3 |"), "{md}");
    let back: PoseReport = serde_json::from_str(&r.to_json()).unwrap();
    assert_eq!(back.objects[0].instances, 3);
    assert_eq!(back.all.auc_add_s, r.all.auc_add_s);
}

#[test]
fn non_finite_errors_round_trip_through_json() {
    let json = serde_json::to_string(&InstanceErrors::MISSED).unwrap();
    assert!(json.contains("\"add_m\":\"inf\""), "{json}");
    let back: InstanceErrors = serde_json::from_str(&json).unwrap();
    assert_eq!(back, InstanceErrors::MISSED);
}

#[test]
fn auc_of_add_scores_add_for_every_object() {
    // ADD twice ADD-S: d = [.02, .06], acc = [.5, 1];
    // area = .02·.5 + .04·1 + .04·1 = .09 → 90%, while ADD-S gives 95%.
    let mut ev = two_object_evaluator();
    for d in [0.01, 0.03] {
        let mut e = errors_with_add_s(d);
        e.add_m = 2.0 * d;
        ev.update_errors(1, e).unwrap();
    }
    let r = ev.compute().unwrap();
    assert!(
        (r.objects[0].auc_add - 90.0).abs() < 1e-9,
        "{}",
        r.objects[0].auc_add
    );
    assert!((r.objects[0].auc_add_s - 95.0).abs() < 1e-9);
    assert!((r.mean.auc_add - 90.0).abs() < 1e-9);
    assert!(
        r.to_markdown().contains("| 95.00 | 95.00 | 90.00 |"),
        "{}",
        r.to_markdown()
    );
}
