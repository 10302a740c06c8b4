//! A trained SSD300 on 1280×960 frames: tiled detection finds at least
//! 90 % of the objects that the same detector finds in a crop of their
//! own, and reports none twice across tile seams.
//!
//! The network is the width/8 SSD300 that `cargo run --release --example
//! train_ssd` trains (its run directory's `config.json` and best
//! checkpoint, committed under `tests/fixtures/ssd-tiny/`; regenerate by
//! copying `target/posekit-examples/ssd/run/{config.json,best}` there). The
//! frames come from the generator with the example's settings for its
//! tiled check (its four frames; objects 0.5–1.2 m away, at least 2 % of a
//! tile).

use std::path::Path;

use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_geometry::Intrinsics;
use posekit_models::ssd::tiling::{TiledCheck, TilingConfig, check_tiled};
use posekit_train::tasks::ssd::TrainedSsd;

#[test]
fn tiled_detection_matches_detection_alone_without_seam_duplicates() {
    let run = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/ssd-tiny");
    let device = burn::tensor::Device::flex();
    let trained = TrainedSsd::load(&run, &device).unwrap();
    let generator = SyntheticGenerator::new(SynthConfig {
        width: 1280,
        height: 960,
        intrinsics: Intrinsics {
            fx: 572.4114,
            fy: 573.57043,
            cx: 640.0,
            cy: 480.0,
            skew: 0.0,
        },
        min_objects_per_frame: 8,
        max_objects_per_frame: 12,
        distance_m: (0.5, 1.2),
        seed: 4,
        ..SynthConfig::default()
    })
    .unwrap();
    let min_area = trained.data.difficult_below * 300.0 * 300.0;
    let mut check = TiledCheck::default();
    for im in 0..4 {
        let frame = generator.render_frame(0, im);
        let objects = trained.detector.classes.frame_objects(&frame, min_area);
        check.add(
            &check_tiled(
                &trained.detector,
                &frame.rgb,
                &objects,
                &TilingConfig::default(),
                0.3,
            )
            .unwrap(),
        );
    }
    eprintln!("{check:?}");
    assert_eq!(check.tiles, 20);
    // Not vacuous: the detector finds nearly every object alone (38 of 40).
    assert!(check.found_alone >= 35, "{check:?}");
    // The target: 90 %. This detector: 38 of 38. A merge rule that lets a
    // small box of a part of an object replace a cut piece, and leaves the
    // two pieces of an object much wider than the overlap apart, finds 36
    // of them, and three objects twice.
    assert!(check.recall() >= 0.9, "{check:?}");
    assert_eq!(check.duplicates, 0, "{check:?}");
    // The detector's own repeats (a whole box and one of a part, alone as
    // in the tiled pass): three objects, not counted as seam duplicates.
    assert!(check.repeated_alone <= 5, "{check:?}");
}
