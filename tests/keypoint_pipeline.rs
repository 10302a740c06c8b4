//! The keypoint pipeline through the facade, on a real YCB-Video model
//! (tests/fixtures/ycbv-sample/models/006_mustard_bottle): FPS keypoints,
//! direction fields over the projected silhouette (exact, then with 30%
//! outlier pixels), RANSAC voting, RANSAC-PnP, and ADD against the ground
//! truth.

use std::collections::BTreeSet;

use nalgebra::{Point2, Point3, Vector2, Vector3};
use posekit::geometry::pnp::{PnpRansacConfig, solve_pnp_ransac};
use posekit::geometry::points::{FpsStart, farthest_point_sampling};
use posekit::geometry::rotation::random_rotation;
use posekit::geometry::voting::{DirectionField, VotingConfig, vote_point};
use posekit::geometry::{Intrinsics, LengthUnit, Pose};
use posekit::metrics::{ObjectModel, add_m};
use rand::{RngExt, SeedableRng, rngs::StdRng};

fn mustard_points() -> Vec<Point3<f64>> {
    let path = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/fixtures/ycbv-sample/models/006_mustard_bottle/points.xyz"
    );
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .map(|l| {
            let v: Vec<f64> = l.split_whitespace().map(|t| t.parse().unwrap()).collect();
            Point3::new(v[0], v[1], v[2])
        })
        .collect()
}

#[test]
fn voting_and_pnp_recover_the_pose_of_a_real_model() {
    let points = mustard_points();
    let model = ObjectModel::new("006_mustard_bottle", &points, LengthUnit::Metre, false).unwrap();
    let keypoints: Vec<Point3<f64>> = farthest_point_sampling(&points, 8, FpsStart::Centroid)
        .unwrap()
        .into_iter()
        .map(|i| points[i])
        .collect();
    let k = Intrinsics::new(1066.778, 1067.487, 312.9869, 241.3109).unwrap();
    let mut rng = StdRng::seed_from_u64(31);
    for trial in 0..10 {
        // Trials 0–4: exact fields; 5–9: 30% of the pixels point anywhere.
        let outliers = if trial < 5 { 0.0 } else { 0.3 };
        let gt = Pose::new(
            random_rotation(&mut rng),
            Vector3::new(0.02, -0.01, rng.random_range(0.7..1.0)),
        );
        let silhouette: BTreeSet<(i64, i64)> = k
            .project_points(&gt.transform_points(&points))
            .unwrap()
            .iter()
            .map(|p| (p.x.round() as i64, p.y.round() as i64))
            .collect();
        let pixels: Vec<Point2<f64>> = silhouette
            .iter()
            .map(|&(x, y)| Point2::new(x as f64, y as f64))
            .collect();
        let targets = k.project_points(&gt.transform_points(&keypoints)).unwrap();
        let mut voted = Vec::new();
        for target in &targets {
            let dirs: Vec<Vector2<f64>> = pixels
                .iter()
                .map(|p| {
                    if rng.random::<f64>() < outliers {
                        let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                        Vector2::new(a.cos(), a.sin())
                    } else {
                        target - p
                    }
                })
                .collect();
            let field = DirectionField::new(&pixels, &dirs).unwrap();
            let v = vote_point(&field, &VotingConfig::default(), &mut rng).unwrap();
            // Exact fields vote exactly. With outliers, the few random rays
            // that fall inside the inlier cone (θ = 0.99, ±8.1°) join the
            // least-squares refinement and move the point slightly.
            let tolerance = if trial < 5 { 1e-6 } else { 0.5 };
            let err = (v.point - target).norm();
            assert!(err < tolerance, "trial {trial}: {err} px");
            voted.push(v.point);
        }
        let est = solve_pnp_ransac(
            &keypoints,
            &voted,
            &k,
            &PnpRansacConfig::default(),
            &mut rng,
        )
        .unwrap();
        assert_eq!(est.inliers.len(), 8);
        let add = add_m(&est.pose, &gt, &model);
        let tolerance = if trial < 5 {
            1e-6
        } else {
            0.01 * model.diameter_m()
        };
        assert!(add < tolerance, "trial {trial}: ADD {add} m");
    }
}
