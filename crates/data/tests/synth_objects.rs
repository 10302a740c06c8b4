//! The built-in objects' declared symmetries, checked by rendering: a
//! declared symmetry leaves the picture unchanged, and no candidate
//! rotation does for the objects declared asymmetric.

use std::f64::consts::{PI, TAU};

use nalgebra::{Rotation3, Unit, Vector3};
use posekit_data::bop::Frame;
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::Pose;

const DETAIL: usize = 24;

fn generator(object: BuiltinObject) -> SyntheticGenerator {
    SyntheticGenerator::new(SynthConfig {
        objects: vec![object],
        detail: DETAIL,
        ..SynthConfig::default()
    })
    .unwrap()
}

/// The object at 0.35 m on the optical axis, turned by `r` and then `s`
/// (a candidate symmetry, in the object's frame).
fn render(g: &SyntheticGenerator, r: &Rotation3<f64>, s: &Rotation3<f64>) -> Frame {
    let pose = Pose::new(r * s, Vector3::new(0.0, 0.0, 0.35));
    g.render_placed(0, 0, &[(0, pose)]).unwrap()
}

/// Mean absolute colour difference (0–255) over the pixels either picture
/// shows the object in, and the silhouettes' IoU.
fn difference(a: &Frame, b: &Frame) -> (f64, f64) {
    let (ma, mb) = (
        a.instances[0].mask.as_ref().unwrap(),
        b.instances[0].mask.as_ref().unwrap(),
    );
    let (mut sum, mut union, mut both) = (0.0, 0usize, 0usize);
    for (i, (&x, &y)) in ma.data.iter().zip(&mb.data).enumerate() {
        if !(x || y) {
            continue;
        }
        union += 1;
        both += usize::from(x && y);
        let (p, q) = (a.rgb.as_raw(), b.rgb.as_raw());
        sum += (0..3)
            .map(|c| (f64::from(p[3 * i + c]) - f64::from(q[3 * i + c])).abs())
            .sum::<f64>()
            / 3.0;
    }
    (sum / union as f64, both as f64 / union as f64)
}

fn turn(axis: Vector3<f64>, angle: f64) -> Rotation3<f64> {
    Rotation3::from_axis_angle(&Unit::new_normalize(axis), angle)
}

/// Viewpoints: a few rotations that show the object from different sides.
fn views() -> Vec<Rotation3<f64>> {
    vec![
        turn(Vector3::new(1.0, 0.3, 0.0), 1.1),
        turn(Vector3::new(-0.2, 1.0, 0.5), 2.0),
        turn(Vector3::new(0.4, -0.5, 1.0), -0.7),
    ]
}

#[test]
fn declared_symmetries_leave_the_picture_unchanged() {
    let half_turns = [Vector3::x(), Vector3::y(), Vector3::z()].map(|a| turn(a, PI));
    // A turn about z by whole segments of the lathe maps the tessellated
    // mesh onto itself; any angle does for the continuous symmetry.
    let segment = turn(Vector3::z(), 5.0 * TAU / DETAIL as f64);
    for (object, symmetries) in [
        (BuiltinObject::Box, half_turns.to_vec()),
        (BuiltinObject::Cylinder, vec![segment]),
        (BuiltinObject::Cone, vec![segment]),
    ] {
        let g = generator(object);
        for r in views() {
            let reference = render(&g, &r, &Rotation3::identity());
            for s in &symmetries {
                let (colour, iou) = difference(&reference, &render(&g, &r, s));
                assert!(
                    colour < 2.0 && iou > 0.99,
                    "{}: colour {colour:.2}, IoU {iou:.3}",
                    object.name()
                );
            }
        }
    }
}

#[test]
fn no_candidate_rotation_leaves_an_asymmetric_object_unchanged() {
    let mut candidates: Vec<Rotation3<f64>> = Vec::new();
    for axis in [
        Vector3::x(),
        Vector3::y(),
        Vector3::z(),
        Vector3::new(1.0, 1.0, 1.0),
        Vector3::new(1.0, -1.0, 0.0),
    ] {
        for angle in [PI / 2.0, 2.0 * PI / 3.0, PI] {
            candidates.push(turn(axis, angle));
        }
    }
    for object in BuiltinObject::ASYMMETRIC {
        let g = generator(object);
        let declared = &g.models_info().unwrap()[&1];
        assert!(
            declared.symmetries_discrete.is_empty() && declared.symmetries_continuous.is_empty(),
            "{}",
            object.name()
        );
        for r in views() {
            let reference = render(&g, &r, &Rotation3::identity());
            for s in &candidates {
                let (colour, iou) = difference(&reference, &render(&g, &r, s));
                // Either the silhouette or the colours change clearly.
                assert!(
                    colour > 12.0 || iou < 0.9,
                    "{}: a turn of {:.0}° about {:?} changes colour by {colour:.1} and \
                     leaves IoU {iou:.3}",
                    object.name(),
                    s.angle().to_degrees(),
                    s.axis().map(|a| a.into_inner())
                );
            }
        }
    }
}

#[test]
fn the_asymmetric_objects_render_and_pass_the_doctor() {
    let dir = tempfile::tempdir().unwrap();
    let config = SynthConfig {
        objects: BuiltinObject::ASYMMETRIC.to_vec(),
        scenes: 1,
        frames_per_scene: 4,
        seed: 2,
        ..SynthConfig::linemod("drill")
    };
    SyntheticGenerator::new(config)
        .unwrap()
        .write_bop(dir.path(), "train")
        .unwrap();
    let report =
        posekit_data::doctor::doctor(dir.path(), &posekit_data::doctor::DoctorConfig::default())
            .unwrap();
    assert!(report.passed(), "{}", report.to_markdown());
    for (obj, median) in &report.pose_consistency_by_object_m {
        assert!(*median < 1e-3, "object {obj}: {median} m");
    }
}
