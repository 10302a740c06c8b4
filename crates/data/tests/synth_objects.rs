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
        (BuiltinObject::Torus, half_turns.to_vec()),
        (BuiltinObject::Cup, vec![half_turns[2]]),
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

/// Turns about the axes and diagonals by a quarter, a third and a half.
fn candidates() -> Vec<Rotation3<f64>> {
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
    candidates
}

/// Whether the object's declared symmetries include `s`, or (for a
/// continuous one) its axis is `s`'s.
fn declares(g: &SyntheticGenerator, s: &Rotation3<f64>) -> bool {
    let info = &g.models_info().unwrap()[&1];
    let discrete = info.symmetries_discrete.iter().any(|m| {
        let r = Rotation3::from_matrix_unchecked(nalgebra::Matrix3::from_fn(|i, j| m[4 * i + j]));
        r.angle_to(s) < 1e-6
    });
    let continuous = info.symmetries_continuous.iter().any(|c| {
        let axis = Vector3::from(c.axis).normalize();
        s.axis().is_some_and(|a| a.dot(&axis).abs() > 1.0 - 1e-9)
    });
    discrete || continuous
}

/// Which views must show a turn that is not a symmetry.
#[derive(Clone, Copy, PartialEq)]
enum Shown {
    /// At least one: the object is not symmetric under the turn, though a
    /// view may hide what tells the two apart (a mug's handle behind it).
    InSomeView,
    /// Every one: no view is ambiguous.
    InEveryView,
}

/// Every candidate turn that the object does not declare changes its
/// picture clearly (its silhouette or its colours) in the views `shown`
/// asks for.
fn assert_only_declared_turns_leave_it_unchanged(object: BuiltinObject, shown: Shown) {
    let g = generator(object);
    let references: Vec<_> = views()
        .into_iter()
        .map(|r| (r, render(&g, &r, &Rotation3::identity())))
        .collect();
    for s in candidates().iter().filter(|s| !declares(&g, s)) {
        let changes: Vec<(f64, f64)> = references
            .iter()
            .map(|(r, reference)| difference(reference, &render(&g, r, s)))
            .collect();
        // Either the silhouette or the colours change clearly.
        let clear = |&(colour, iou): &(f64, f64)| colour > 12.0 || iou < 0.9;
        let ok = match shown {
            Shown::InSomeView => changes.iter().any(clear),
            Shown::InEveryView => changes.iter().all(clear),
        };
        assert!(
            ok,
            "{}: a turn of {:.0}° about {:?} changes (colour, IoU) by {changes:.3?}",
            object.name(),
            s.angle().to_degrees(),
            s.axis().map(|a| a.into_inner())
        );
    }
}

#[test]
fn no_candidate_rotation_leaves_an_asymmetric_object_unchanged() {
    for object in BuiltinObject::ASYMMETRIC {
        let info = &generator(object).models_info().unwrap()[&1];
        assert!(
            info.symmetries_discrete.is_empty() && info.symmetries_continuous.is_empty(),
            "{}",
            object.name()
        );
        assert_only_declared_turns_leave_it_unchanged(object, Shown::InEveryView);
    }
}

#[test]
fn the_default_objects_declare_every_candidate_turn_that_leaves_them_unchanged() {
    for object in BuiltinObject::ALL {
        assert_only_declared_turns_leave_it_unchanged(object, Shown::InSomeView);
    }
}

#[test]
fn the_l_brackets_arm_swap_keeps_its_outline_but_not_its_marble() {
    // The bracket's arms are both 8 cm long, so the half turn about the
    // diagonal through its inner corner edge swaps them: the same solid.
    // The marble texture is what tells the arms apart.
    let g = generator(BuiltinObject::LBracket);
    let axis = Unit::new_normalize(Vector3::new(1.0, 0.0, 1.0));
    let turn = Rotation3::from_axis_angle(&axis, PI);
    let corner = Vector3::new(-0.04, 0.0, -0.01);
    let swap = Pose::new(turn, corner - turn * corner);
    for r in views() {
        let at = |s: &Pose| {
            let pose = Pose::new(r, Vector3::new(0.0, 0.0, 0.35)).compose(s);
            g.render_placed(0, 0, &[(0, pose)]).unwrap()
        };
        let (colour, iou) = difference(&at(&Pose::identity()), &at(&swap));
        assert!(iou > 0.97, "the swap changes the outline: IoU {iou:.3}");
        assert!(
            colour > 12.0,
            "the marble hides the swap: colour {colour:.1}"
        );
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
