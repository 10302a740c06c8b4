//! Training targets and augmentation on generated frames: every geometric
//! transform keeps the ground-truth pose projecting onto the moved mask.

use nalgebra::{Point2, Point3};
use posekit_data::augment::{
    GeometricConfig, PhotometricConfig, augment, paste_occluder, photometric, random_occluder,
    rotate_in_plane, zoom,
};
use posekit_data::bop::Frame;
use posekit_data::synth::{SynthConfig, SyntheticGenerator};
use posekit_data::targets::{
    centre_targets, crop_frame, densefusion_sample, keypoint_vector_field, label_map,
};
use rand::{SeedableRng, rngs::StdRng};

fn generator() -> SyntheticGenerator {
    SyntheticGenerator::new(SynthConfig {
        min_objects_per_frame: 2,
        max_objects_per_frame: 2,
        seed: 17,
        ..SynthConfig::default()
    })
    .unwrap()
}

/// Share of the distinct model vertices of instance `i` whose projection
/// (rounded to a pixel inside the image) lies on the instance's full mask.
/// (Lathe poles repeat one vertex many times; a cone tip thinner than a
/// pixel is not rasterised, so repeated vertices would dominate.)
fn projection_on_mask(g: &SyntheticGenerator, f: &Frame, i: usize) -> f64 {
    let inst = &f.instances[i];
    let mask = inst.mask.as_ref().unwrap();
    let mut pts = g.objects()[inst.obj_id as usize - 1].mesh.positions.clone();
    pts.sort_by(|a, b| {
        a.iter()
            .zip(b.iter())
            .map(|(x, y)| x.total_cmp(y))
            .find(|o| o.is_ne())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    pts.dedup();
    let (w, h) = (f.width() as f64, f.height() as f64);
    let (mut inside, mut total) = (0, 0);
    for p in &pts {
        let Ok(uv) = f.intrinsics.project(&inst.pose.transform_point(p)) else {
            continue;
        };
        let (x, y) = (uv.x.round(), uv.y.round());
        if x < 0.0 || y < 0.0 || x >= w || y >= h {
            continue;
        }
        total += 1;
        // Vertices on the silhouette edge may round one pixel off it.
        let hit = (-1..=1).any(|dy: i64| {
            (-1..=1).any(|dx: i64| {
                let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                xx >= 0
                    && yy >= 0
                    && (xx as f64) < w
                    && (yy as f64) < h
                    && mask.data[yy as usize * f.width() + xx as usize]
            })
        });
        inside += hit as usize;
    }
    assert!(total > 50, "too few vertices in view ({total})");
    inside as f64 / total as f64
}

#[test]
fn rotation_zoom_and_augment_keep_the_pose_on_the_mask() {
    let g = generator();
    let f = g.render_frame(0, 3);
    for i in 0..f.instances.len() {
        assert!(projection_on_mask(&g, &f, i) > 0.999, "original frame");
    }
    let rotated = rotate_in_plane(&f, 25f64.to_radians());
    let zoomed = zoom(&f, 1.3, Point2::new(300.0, 200.0)).unwrap();
    let mut rng = StdRng::seed_from_u64(2);
    let augmented = augment(
        &f,
        &GeometricConfig {
            occluder_probability: 1.0,
            ..Default::default()
        },
        &PhotometricConfig::default(),
        &mut rng,
    )
    .unwrap();
    for (name, moved) in [
        ("rotated", &rotated),
        ("zoomed", &zoomed),
        ("augmented", &augmented),
    ] {
        for i in 0..moved.instances.len() {
            let share = projection_on_mask(&g, moved, i);
            assert!(share > 0.99, "{name}, instance {i}: {share}");
        }
    }
    // Negative control: the rotated image with the old pose does not match.
    let mut stale = rotated.clone();
    for (s, o) in stale.instances.iter_mut().zip(&f.instances) {
        s.pose = o.pose;
    }
    assert!((0..stale.instances.len()).any(|i| projection_on_mask(&g, &stale, i) < 0.9));
    // Rotation keeps depth values; zoom keeps poses and changes K.
    assert_eq!(zoomed.instances[0].pose, f.instances[0].pose);
    assert!((zoomed.intrinsics.fx - 1.3 * f.intrinsics.fx).abs() < 1e-9);
    let centre = 242 * 640 + 325;
    assert_eq!(rotated.depth.data[centre], f.depth.data[centre]);
}

#[test]
fn crops_update_the_intrinsics() {
    let g = generator();
    let f = g.render_frame(0, 1);
    let b = f.instances[0].info.as_ref().unwrap().bbox_visib;
    let window = [
        b[0] as f64 - 8.0,
        b[1] as f64 - 8.0,
        b[2] as f64 + 16.0,
        b[3] as f64 + 16.0,
    ];
    let crop = crop_frame(&f, window, 128, 128).unwrap();
    // The object centre projects to the same relative position in the crop.
    let c = Point3::from(f.instances[0].pose.translation);
    let full = f.intrinsics.project(&c).unwrap();
    let inside = crop.intrinsics.project(&c).unwrap();
    let expected_x = (full.x - window[0] + 0.5) * 128.0 / window[2] - 0.5;
    assert!((inside.x - expected_x).abs() < 1e-9);
    // The crop's mask is the object's, resampled: most of it is set.
    assert!(crop.masks[0].count() > 128 * 128 / 10);
}

#[test]
fn densefusion_samples_pad_by_wrapping_and_match_the_pose() {
    let g = generator();
    let f = g.render_frame(1, 0);
    let model = &g.objects()[f.instances[0].obj_id as usize - 1]
        .mesh
        .positions;
    let mut rng = StdRng::seed_from_u64(3);
    let visible = f.instances[0].info.as_ref().unwrap().px_count_visib as usize;
    let big = visible + 37;
    let s = densefusion_sample(&f, 0, model, big, 300, &mut rng).unwrap();
    assert_eq!(s.choose.len(), big);
    // Wrap-around: entry k repeats entry k − visible.
    assert_eq!(s.choose[visible + 5], s.choose[5]);
    assert_eq!(
        s.target_points,
        f.instances[0].pose.transform_points(&s.model_points)
    );
    // Each back-projected point lies on the posed model surface (the depth
    // is the rendered surface): within a vertex spacing of some vertex.
    let posed = f.instances[0].pose.transform_points(model);
    let index = posekit_geometry::points::PointIndex::new(&posed).unwrap();
    let mut d: Vec<f64> = s.cloud.iter().map(|p| index.nearest(p).1).collect();
    d.sort_by(f64::total_cmp);
    assert!(d[d.len() / 2] < 0.01, "median {} m", d[d.len() / 2]);
    let small = densefusion_sample(&f, 0, model, 50, 300, &mut rng).unwrap();
    assert_eq!(small.choose.len(), 50);
    assert!(
        small
            .choose
            .iter()
            .all(|&i| f.instances[0].mask_visib.as_ref().unwrap().data[i] && f.depth.data[i] > 0)
    );
    assert!(densefusion_sample(&f, 9, model, 50, 300, &mut rng).is_err());
}

#[test]
fn dense_targets_point_at_their_keypoints() {
    let g = generator();
    let f = g.render_frame(0, 0);
    let (w, plane) = (f.width(), f.width() * f.height());
    let mask = f.instances[0].mask_visib.as_ref().unwrap();
    let kp = [Point2::new(100.5, 50.25), Point2::new(600.0, 400.0)];
    let field = keypoint_vector_field(mask, &kp);
    assert_eq!(field.len(), 4 * plane);
    let i = mask.data.iter().position(|&m| m).unwrap();
    let (x, y) = ((i % w) as f64, (i / w) as f64);
    let n = ((100.5 - x).powi(2) + (50.25 - y).powi(2)).sqrt();
    assert!(
        (field[i] as f64 - (100.5 - x) / n).abs() < 1e-6
            && (field[plane + i] as f64 - (50.25 - y) / n).abs() < 1e-6
    );
    let off = mask.data.iter().position(|&m| !m).unwrap();
    assert_eq!(field[off], 0.0);
    let t = centre_targets(&f);
    let inst = &f.instances[0];
    assert_eq!(t.depth[i], inst.pose.translation.z as f32);
    let q = inst.pose.quat();
    assert_eq!(t.quaternion[3 * plane + i], q[3] as f32);
    let c = f
        .intrinsics
        .project(&Point3::from(inst.pose.translation))
        .unwrap();
    let dot = t.direction[i] as f64 * (c.x - x) + t.direction[plane + i] as f64 * (c.y - y);
    assert!((dot - ((c.x - x).powi(2) + (c.y - y).powi(2)).sqrt()).abs() < 1e-3);
    let labels = label_map(&f, |id| id as u8 * 10);
    assert_eq!(labels[i], inst.obj_id as u8 * 10);
    assert_eq!(
        labels.iter().filter(|&&l| l > 0).count(),
        f.instances
            .iter()
            .map(|i| i.mask_visib.as_ref().unwrap().count())
            .sum::<usize>()
    );
}

#[test]
fn photometric_jitter_is_seeded_and_zero_config_is_identity() {
    let f = generator().render_frame(0, 2);
    let zero = PhotometricConfig {
        brightness: 0.0,
        contrast: 0.0,
        saturation: 0.0,
        hue: 0.0,
        noise_std: 0.0,
        blur_probability: 0.0,
        max_blur_sigma: 0.0,
    };
    let mut a = f.rgb.clone();
    photometric(&mut a, &zero, &mut StdRng::seed_from_u64(1));
    assert_eq!(a, f.rgb);
    let (mut b, mut c) = (f.rgb.clone(), f.rgb.clone());
    photometric(
        &mut b,
        &PhotometricConfig::default(),
        &mut StdRng::seed_from_u64(9),
    );
    photometric(
        &mut c,
        &PhotometricConfig::default(),
        &mut StdRng::seed_from_u64(9),
    );
    assert_eq!(b, c);
    assert_ne!(b, f.rgb);
    // Brightness alone scales every channel by one factor.
    let mut d = f.rgb.clone();
    photometric(
        &mut d,
        &PhotometricConfig {
            brightness: 0.5,
            ..zero
        },
        &mut StdRng::seed_from_u64(4),
    );
    let ratio = |img: &posekit_data::image_io::RgbImage| {
        img.pixels()
            .map(|p| p.0.iter().map(|&v| v as f64).sum::<f64>())
            .sum::<f64>()
    };
    let r = ratio(&d) / ratio(&f.rgb);
    assert!((0.5..=1.5).contains(&r) && (r - 1.0).abs() > 1e-3, "{r}");
}

#[test]
fn occluders_hide_visible_pixels_only() {
    let mut f = generator().render_frame(1, 1);
    let before_visib = f.instances[0].mask_visib.as_ref().unwrap().count();
    let before_full = f.instances[0].mask.as_ref().unwrap().count();
    let b = f.instances[0].info.as_ref().unwrap().bbox_visib;
    let occ = random_occluder(30, 40, &mut StdRng::seed_from_u64(5));
    paste_occluder(&mut f, &occ, b[0], b[1], 0.3);
    let inst = &f.instances[0];
    assert!(inst.mask_visib.as_ref().unwrap().count() < before_visib);
    assert_eq!(inst.mask.as_ref().unwrap().count(), before_full);
    assert_eq!(
        inst.info.as_ref().unwrap().px_count_visib as usize,
        inst.mask_visib.as_ref().unwrap().count()
    );
    // The occluder's depth (0.3 m at 0.1 mm per unit) replaced the scene's.
    let ci = (b[1] as usize + occ.mask.height / 2) * f.width() + b[0] as usize + occ.mask.width / 2;
    assert_eq!(f.depth.data[ci], 3000);
}
