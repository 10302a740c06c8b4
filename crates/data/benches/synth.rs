//! Criterion benchmarks of the synthetic generator: one 640×480 frame with
//! three objects of about 10k triangles each (mug at detail 40: 9092
//! triangles; cylinder at 58: 10092; torus at 100: 10000), rendered only,
//! and rendered + written as BOP (PNG encoding of RGB, depth and 6 masks);
//! and one frame of each placement preset with the built-in objects at
//! their default detail (`classic`: 2–4 instances; `linemod` around the
//! L-bracket: the target and 0–3 distractors; `occlusion` and `ycbv`: 3–6
//! objects).
//!
//! Run with `cargo bench -p posekit-data --bench synth`; figures in
//! docs/benchmarks.md.

use criterion::{Criterion, criterion_group, criterion_main};
use posekit_data::synth::meshes::BuiltinObject;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use std::hint::black_box;

fn generator() -> SyntheticGenerator {
    let objects = vec![
        BuiltinObject::Mug.build(40),
        BuiltinObject::Cylinder.build(58),
        BuiltinObject::Torus.build(100),
    ];
    for o in &objects {
        assert!(
            (9_000..=10_500).contains(&o.mesh.faces.len()),
            "{}: {}",
            o.name,
            o.mesh.faces.len()
        );
    }
    let config = SynthConfig {
        min_objects_per_frame: 3,
        max_objects_per_frame: 3,
        scenes: 1,
        frames_per_scene: 1,
        ..SynthConfig::default()
    };
    SyntheticGenerator::with_objects(config, objects).expect("generator")
}

fn bench_synth(c: &mut Criterion) {
    let g = generator();
    let mut group = c.benchmark_group("synth_640x480_3x10k");
    group.sample_size(20);
    let mut frame = 0u32;
    group.bench_function("render_frame", |b| {
        b.iter(|| {
            frame = frame.wrapping_add(1);
            black_box(g.render_frame(0, frame))
        })
    });
    let dir = tempfile::tempdir().expect("tempdir");
    group.bench_function("render_and_write_bop", |b| {
        b.iter(|| g.write_bop(dir.path(), "train").expect("write"))
    });
    group.finish();
}

fn bench_presets(c: &mut Criterion) {
    let mut group = c.benchmark_group("synth_640x480_presets");
    group.sample_size(20);
    for (name, config) in [
        ("classic", SynthConfig::default()),
        ("linemod", SynthConfig::linemod("l_bracket")),
        ("occlusion", SynthConfig::occlusion()),
        ("ycbv", SynthConfig::ycbv()),
    ] {
        let g = SyntheticGenerator::new(config).expect("generator");
        let mut frame = 0u32;
        group.bench_function(name, |b| {
            b.iter(|| {
                frame = frame.wrapping_add(1);
                black_box(g.render_frame(0, frame))
            })
        });
    }
    group.finish();
}

criterion_group!(benches, bench_synth, bench_presets);
criterion_main!(benches);
