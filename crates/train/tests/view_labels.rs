//! Views of the mug that hide its handle look exactly like the cup (same
//! texture, same body) and are labelled as the cup; views that show the
//! handle stay mugs.

use std::collections::BTreeMap;
use std::f64::consts::FRAC_PI_2;

use nalgebra::{Rotation3, Vector3};
use posekit_data::bop::LookAlike;
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::{Intrinsics, Pose};
use posekit_train::tasks::rgbd_classifier::{ClassifierDataset, CropConfig, ViewLabels};

const MUG: usize = 0;
const CUP: usize = 1;

fn generator() -> SyntheticGenerator {
    SyntheticGenerator::new(SynthConfig {
        width: 320,
        height: 240,
        intrinsics: Intrinsics::new(400.0, 400.0, 160.0, 120.0).unwrap(),
        objects: vec![BuiltinObject::Mug, BuiltinObject::Cup],
        seed: 5,
        ..SynthConfig::default()
    })
    .unwrap()
}

fn labels(g: &SyntheticGenerator) -> ViewLabels {
    let cup = g.objects()[CUP].mesh.clone();
    ViewLabels::new(vec![(g.look_alikes()[0], cup)], &CropConfig::default()).unwrap()
}

/// The mug at 0.5 m with its +x (the handle's side) turned towards camera
/// direction `handle`.
fn mug_facing(handle: Rotation3<f64>) -> (usize, Pose) {
    (MUG, Pose::new(handle, Vector3::new(0.0, 0.0, 0.5)))
}

#[test]
fn hidden_handles_are_labelled_as_the_twin() {
    let g = generator();
    assert_eq!(g.look_alikes(), &[LookAlike { object: 1, twin: 2 }]);
    let views = labels(&g);
    // Handle straight behind the body (object x → camera +z, away from the
    // camera; the mug lies on its side): nothing of it is visible.
    let behind = Rotation3::from_axis_angle(&Vector3::y_axis(), -FRAC_PI_2);
    // Handle to the side (object x → camera x), seen from below the mug.
    let side = Rotation3::identity();
    // Handle towards the camera: it covers part of the body.
    let front = Rotation3::from_axis_angle(&Vector3::y_axis(), FRAC_PI_2);
    let frame = |r| g.render_placed(0, 0, &[mug_facing(r)]).unwrap();
    let share = |r| views.part_share(&frame(r), 0).unwrap();
    assert!(share(behind) < 0.001, "{}", share(behind));
    assert_eq!(
        views.shown_object(&frame(behind), 0),
        2,
        "a view of the cup"
    );
    // Seen from below, edge-on, the handle (3.6 × 1.2 cm beyond the wall)
    // is 5.0% of the visible pixels; in front of the body, 9.4%: both well
    // above the 2% threshold.
    assert!(share(side) > 0.04, "{}", share(side));
    assert!(share(front) > 0.08, "{}", share(front));
    assert_eq!(views.shown_object(&frame(side), 0), 1);
    assert_eq!(views.shown_object(&frame(front), 0), 1);

    // The cup itself and objects outside a pair keep their id.
    let frame = g
        .render_placed(0, 0, &[(CUP, Pose::new(side, Vector3::new(0.0, 0.0, 0.5)))])
        .unwrap();
    assert_eq!(views.shown_object(&frame, 0), 2);
    assert_eq!(ViewLabels::none().shown_object(&frame, 0), 2);
}

#[test]
fn datasets_count_relabelled_views_only_when_the_twin_is_a_class() {
    let g = generator();
    let views = labels(&g);
    let behind = Rotation3::from_axis_angle(&Vector3::y_axis(), -FRAC_PI_2);
    let frames = [
        g.render_placed(0, 0, &[mug_facing(behind)]).unwrap(),
        g.render_placed(0, 1, &[mug_facing(Rotation3::identity())])
            .unwrap(),
    ];
    let crop = CropConfig::default();
    let both: BTreeMap<u32, usize> = [(1, 0), (2, 1)].into();
    let set = ClassifierDataset::from_frames(&frames, &both, &views, &crop).unwrap();
    assert_eq!(set.samples.len(), 2);
    assert_eq!(set.samples[0].label, CUP);
    assert_eq!(set.samples[1].label, MUG);
    assert_eq!(set.relabelled, 1);
    // Without the cup among the classes a hidden-handle mug stays a mug.
    let mug_only: BTreeMap<u32, usize> = [(1, 0)].into();
    let set = ClassifierDataset::from_frames(&frames, &mug_only, &views, &crop).unwrap();
    assert_eq!(
        set.samples.iter().map(|s| s.label).collect::<Vec<_>>(),
        [0, 0]
    );
    assert_eq!(set.relabelled, 0);
}

#[test]
fn bad_view_settings_are_config_errors() {
    for (crop, field) in [
        (
            CropConfig {
                part_distance_m: f64::NAN,
                ..CropConfig::default()
            },
            "part_distance_m",
        ),
        (
            CropConfig {
                part_min_share: 1.5,
                ..CropConfig::default()
            },
            "part_min_share",
        ),
        (
            CropConfig {
                crop_size: 8,
                ..CropConfig::default()
            },
            "crop_size",
        ),
    ] {
        let e = crop.validate().unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}
