use burn::tensor::{Device, Int, Tensor, TensorData};

use super::*;
use crate::testing::{check_gradient, test_device};

fn t1(v: &[f32], d: &Device) -> Tensor<1> {
    Tensor::from_data(TensorData::new(v.to_vec(), [v.len()]), d)
}

fn t2<const N: usize>(v: &[[f32; N]], d: &Device) -> Tensor<2> {
    let flat: Vec<f32> = v.iter().flatten().copied().collect();
    Tensor::from_data(TensorData::new(flat, [v.len(), N]), d)
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar()
}

fn vec_of<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().convert::<f32>().try_into_vec().unwrap()
}

/// Eight points symmetric under a 180° turn about z (±x, ±y at two heights).
fn symmetric_points(d: &Device) -> Tensor<3> {
    let p = [
        [0.1f32, 0.0, 0.02],
        [-0.1, 0.0, 0.02],
        [0.0, 0.05, 0.02],
        [0.0, -0.05, 0.02],
        [0.1, 0.0, -0.03],
        [-0.1, 0.0, -0.03],
        [0.0, 0.05, -0.03],
        [0.0, -0.05, -0.03],
    ];
    t2(&p, d).reshape([1, 8, 3])
}

fn identity(n: usize, d: &Device) -> Tensor<3> {
    quaternion_to_rotation(t2(&vec![[1.0, 0.0, 0.0, 0.0]; n], d))
}

// -------------------------------------------------------------------------
// Geometry helpers
// -------------------------------------------------------------------------

#[test]
fn quaternions_give_the_expected_matrices() {
    let d = test_device();
    let h = std::f32::consts::FRAC_1_SQRT_2;
    // [w, x, y, z] = [cos 45°, 0, 0, sin 45°]: 90° about z; the second is the
    // same quaternion scaled by 3 (normalised inside).
    let r = quaternion_to_rotation(t2(&[[h, 0.0, 0.0, h], [3.0 * h, 0.0, 0.0, 3.0 * h]], &d));
    let want = [0.0f32, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    for (a, b) in vec_of(r).iter().zip(want.iter().chain(want.iter())) {
        assert!((a - b).abs() < 1e-6, "{a} vs {b}");
    }
    // Round trip through the inverse transform.
    let p = symmetric_points(&d);
    let r = quaternion_to_rotation(t2(&[[0.9, 0.1, -0.3, 0.2]], &d));
    let t = t2(&[[0.1, -0.2, 0.7]], &d);
    let back = inverse_transform_points(r.clone(), t.clone(), transform_points(r, t, p.clone()));
    for (a, b) in vec_of(back).iter().zip(vec_of(p)) {
        assert!((a - b).abs() < 1e-6);
    }
}

#[test]
fn nearest_distance_does_not_depend_on_the_chunk() {
    let d = test_device();
    let a = Tensor::<3>::random([3, 37, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let b = Tensor::<3>::random([3, 29, 3], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let full = vec_of(nearest_distance(a.clone(), b.clone(), 1000));
    for chunk in [1, 5, 36] {
        assert_eq!(vec_of(nearest_distance(a.clone(), b.clone(), chunk)), full);
    }
    // Brute force on the host.
    let (av, bv) = (vec_of(a), vec_of(b));
    for n in 0..3 {
        for i in 0..37 {
            let p = &av[(n * 37 + i) * 3..][..3];
            let best = (0..29)
                .map(|j| {
                    let q = &bv[(n * 29 + j) * 3..][..3];
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f32::INFINITY, f32::min);
            assert!((full[n * 37 + i] - best).abs() < 1e-5);
        }
    }
}

// -------------------------------------------------------------------------
// ADD / ADD-S
// -------------------------------------------------------------------------

#[test]
fn add_is_zero_at_the_truth_and_the_offset_length_for_a_shift() {
    let d = test_device();
    let p = symmetric_points(&d);
    let r = identity(1, &d);
    let t = t2(&[[0.0, 0.0, 0.5]], &d);
    let zero = scalar(add_distance(r.clone(), t.clone(), r.clone(), t.clone(), p.clone()).unwrap());
    assert!(zero < 2e-6, "{zero}");
    let shifted = t2(&[[0.0, 0.03, 0.54]], &d);
    let add = scalar(add_distance(r.clone(), shifted, r, t, p).unwrap());
    assert!((add - 0.05).abs() < 1e-6, "{add}");
}

#[test]
fn add_s_is_invariant_under_a_model_symmetry_and_below_add() {
    let d = test_device();
    let p = symmetric_points(&d);
    let gt_r = identity(1, &d);
    let t = t2(&[[0.0, 0.0, 0.5]], &d);
    // 180° about z maps the point set onto itself.
    let flip = quaternion_to_rotation(t2(&[[0.0, 0.0, 0.0, 1.0]], &d));
    let adds = scalar(
        add_s_distance(flip.clone(), t.clone(), gt_r.clone(), t.clone(), p.clone()).unwrap(),
    );
    let add = scalar(add_distance(flip, t.clone(), gt_r.clone(), t.clone(), p.clone()).unwrap());
    assert!(adds < 2e-6, "ADD-S {adds}");
    assert!(add > 0.1, "ADD {add}");
    // A generic error: ADD-S ≤ ADD.
    let r = quaternion_to_rotation(t2(&[[0.95, 0.1, 0.2, -0.2]], &d));
    let t2_ = t2(&[[0.01, 0.0, 0.49]], &d);
    let adds =
        scalar(add_s_distance(r.clone(), t2_.clone(), gt_r.clone(), t.clone(), p.clone()).unwrap());
    let add = scalar(add_distance(r, t2_, gt_r, t, p).unwrap());
    assert!(adds <= add + 1e-7 && adds > 0.0, "{adds} vs {add}");
}

#[test]
fn point_matching_picks_add_or_add_s_per_sample() {
    let d = test_device();
    let p = symmetric_points(&d).repeat_dim(0, 2);
    let flip = quaternion_to_rotation(t2(&[[0.0, 0.0, 0.0, 1.0]], &d)).repeat_dim(0, 2);
    let pred = transform_points(flip, Tensor::zeros([2, 3], &d), p.clone());
    let dist = vec_of(point_matching_distance(pred, p, &[false, true]).unwrap());
    assert!(dist[0] > 0.1 && dist[1] < 2e-6, "{dist:?}");
}

#[test]
fn add_s_gradient_matches_finite_differences() {
    let d = test_device();
    let target = vec_of(symmetric_points(&d));
    let pred: Vec<f32> = target
        .iter()
        .enumerate()
        .map(|(i, v)| v + 0.013 * ((i * 7 % 5) as f32 - 2.0))
        .collect();
    check_gradient(
        |x: Tensor<3>, dev| {
            let tgt = Tensor::<3>::from_data(TensorData::new(target.clone(), [1, 8, 3]), dev);
            point_matching_distance(x, tgt, &[true]).unwrap().sum()
        },
        TensorData::new(pred, [1, 8, 3]),
        1e-4,
        2e-2,
    );
}

#[test]
fn errors_for_mismatched_inputs() {
    let d = test_device();
    let p = symmetric_points(&d);
    let err = point_matching_distance(p.clone(), p.clone(), &[true, false]).unwrap_err();
    assert!(
        err.to_string().contains("2 symmetry flags for 1 samples"),
        "{err}"
    );
    let other = Tensor::<3>::zeros([1, 5, 3], &d);
    assert!(point_matching_distance(p.clone(), other.clone(), &[false]).is_err());
    // ADD-S accepts different point counts.
    assert!(point_matching_distance(p, other, &[true]).is_ok());
}

// -------------------------------------------------------------------------
// DenseFusion
// -------------------------------------------------------------------------

#[test]
fn densefusion_loss_is_the_confidence_weighted_mean() {
    // Two hypotheses: the truth (distance 0, c = 0.5) and a 2 cm shift along
    // x (distance 0.02, c = 1). loss = mean(0·0.5 − w ln 0.5, 0.02·1 − w ln 1)
    // = (0.015·ln 2 + 0.02)/2.
    let d = test_device();
    let p = symmetric_points(&d);
    let q = t2(&[[1.0, 0.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0]], &d).reshape([1, 2, 4]);
    let t = t2(&[[0.0, 0.0, 0.5], [0.02, 0.0, 0.5]], &d).reshape([1, 2, 3]);
    let c = t2(&[[0.5, 1.0]], &d);
    let target = transform_points(identity(1, &d), t2(&[[0.0, 0.0, 0.5]], &d), p.clone());
    let out = DenseFusionLossConfig::new()
        .init()
        .forward(q, t, c, p, target, &[false])
        .unwrap();
    let want = (0.015 * 2f32.ln() + 0.02) / 2.0;
    assert!((scalar(out.loss) - want).abs() < 1e-6);
    assert_eq!(out.best, vec![1]);
    assert!((scalar(out.best_distance) - 0.02).abs() < 1e-6);
    let bt = vec_of(out.best_translation);
    assert!((bt[0] - 0.02).abs() < 1e-7);
}

#[test]
fn densefusion_loss_gradients_match_finite_differences() {
    let d = test_device();
    let p = vec_of(symmetric_points(&d));
    let run = |q: Tensor<3>, dev: &Device, sym: bool| {
        let pts = Tensor::<3>::from_data(TensorData::new(p.clone(), [1, 8, 3]), dev);
        let t = Tensor::<3>::from_data(
            TensorData::new(vec![0.0f32, 0.01, 0.5, 0.02, 0.0, 0.45], [1, 2, 3]),
            dev,
        );
        let c = Tensor::<2>::from_data(TensorData::new(vec![0.3f32, 0.8], [1, 2]), dev);
        let r = quaternion_to_rotation(Tensor::<2>::from_data(
            TensorData::new(vec![0.9f32, 0.2, -0.1, 0.3], [1, 4]),
            dev,
        ));
        let target = transform_points(
            r,
            Tensor::from_data(TensorData::new(vec![0.0f32, 0.0, 0.5], [1, 3]), dev),
            pts.clone(),
        );
        DenseFusionLossConfig::new()
            .init()
            .forward(q, t, c, pts, target, &[sym])
            .unwrap()
            .loss
    };
    let q = TensorData::new(vec![0.8f32, 0.1, 0.1, 0.2, 1.0, -0.2, 0.3, 0.1], [1, 2, 4]);
    check_gradient(
        |x: Tensor<3>, dev| run(x, dev, false),
        q.clone(),
        1e-3,
        2e-2,
    );
    check_gradient(|x: Tensor<3>, dev| run(x, dev, true), q, 1e-3, 2e-2);
}

#[test]
fn densefusion_at_full_scale_fits_in_memory() {
    // 500 per-pixel hypotheses × 500 model points × 500 target points, a
    // symmetric object (ADD-S): 125 M distances, searched in 64 MiB chunks.
    let d = test_device().autodiff();
    let n = 500;
    let pts = Tensor::<3>::random(
        [1, n, 3],
        burn::tensor::Distribution::Uniform(-0.05, 0.05),
        &d,
    );
    let q = Tensor::<3>::random([1, n, 4], burn::tensor::Distribution::Normal(0.0, 1.0), &d)
        .require_grad();
    let t = Tensor::<3>::random(
        [1, n, 3],
        burn::tensor::Distribution::Uniform(-0.01, 0.01),
        &d,
    )
    .require_grad();
    let c = Tensor::<2>::full([1, n], 0.5, &d);
    let out = DenseFusionLossConfig::new()
        .init()
        .forward(q.clone(), t, c, pts.clone(), pts, &[true])
        .unwrap();
    assert_eq!(out.distance.dims(), [1, n]);
    let grads = out.loss.backward();
    let g = q.grad(&grads).unwrap();
    let g: f32 = g.abs().sum().into_scalar();
    assert!(g.is_finite() && g > 0.0);
}

#[test]
fn refiner_loss_and_reframing() {
    let d = test_device();
    let p = symmetric_points(&d);
    let t = t2(&[[0.01, 0.0, 0.0]], &d);
    let target = transform_points(identity(1, &d), t.clone(), p.clone());
    let out = refiner_loss(
        t2(&[[1.0, 0.0, 0.0, 0.0]], &d),
        t,
        p.clone(),
        target.clone(),
        &[false],
    )
    .unwrap();
    assert!(scalar(out.loss) < 2e-6);
    let pts = vec_of(p.clone());
    check_gradient(
        |x: Tensor<2>, dev| {
            let p = Tensor::<3>::from_data(TensorData::new(pts.clone(), [1, 8, 3]), dev);
            let target = transform_points(
                quaternion_to_rotation(Tensor::from_data(
                    TensorData::new(vec![0.95f32, 0.1, -0.2, 0.1], [1, 4]),
                    dev,
                )),
                Tensor::from_data(TensorData::new(vec![0.01f32, 0.0, 0.02], [1, 3]), dev),
                p.clone(),
            );
            let t = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.01, 0.0], [1, 3]), dev);
            refiner_loss(x, t, p, target, &[false]).unwrap().loss
        },
        TensorData::new(vec![1.0f32, 0.0, 0.1, 0.0], [1, 4]),
        1e-3,
        2e-2,
    );
    // Re-framing the target by the refined pose gives the model points back.
    let back = inverse_transform_points(out.rotation, out.translation, target);
    for (a, b) in vec_of(back).iter().zip(vec_of(p)) {
        assert!((a - b).abs() < 1e-6);
    }
}

// -------------------------------------------------------------------------
// Shape match and QLoss
// -------------------------------------------------------------------------

#[test]
fn shape_match_loss_values_and_symmetry() {
    let d = test_device();
    let p = symmetric_points(&d);
    let id = t2(&[[1.0, 0.0, 0.0, 0.0]], &d);
    let flip = t2(&[[0.0, 0.0, 0.0, 1.0]], &d);
    let t = t2(&[[0.0, 0.0, 0.5]], &d);
    let sm = |q: Tensor<2>, pt: Tensor<2>, sym: bool, with_t: bool| {
        scalar(shape_match_loss(q, pt, id.clone(), t.clone(), p.clone(), &[sym], with_t).unwrap())
    };
    assert!(sm(id.clone(), t.clone(), false, true) < 1e-10);
    // 3 cm shift: (1/2m)·Σ 0.03² = 0.00045 with translation, 0 without.
    let shifted = t2(&[[0.03, 0.0, 0.5]], &d);
    assert!((sm(id.clone(), shifted.clone(), false, true) - 0.00045).abs() < 1e-8);
    assert!(sm(id.clone(), shifted, false, false) < 1e-10);
    // SLoss ignores the symmetry, PLoss does not.
    assert!(sm(flip.clone(), t.clone(), true, true) < 1e-10);
    assert!(sm(flip, t.clone(), false, true) > 1e-3);
    let pts = vec_of(p.clone());
    for sym in [false, true] {
        check_gradient(
            |x: Tensor<2>, dev| {
                let p = Tensor::<3>::from_data(TensorData::new(pts.clone(), [1, 8, 3]), dev);
                let gq = Tensor::<2>::from_data(
                    TensorData::new(vec![1.0f32, 0.0, 0.0, 0.0], [1, 4]),
                    dev,
                );
                let gt =
                    Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 0.0, 0.5], [1, 3]), dev);
                let pt = Tensor::<2>::from_data(
                    TensorData::new(vec![0.01f32, -0.02, 0.52], [1, 3]),
                    dev,
                );
                shape_match_loss(x, pt, gq, gt, p, &[sym], true).unwrap()
            },
            TensorData::new(vec![0.9f32, 0.15, -0.2, 0.1], [1, 4]),
            1e-3,
            2e-2,
        );
    }
}

#[test]
fn q_loss_is_log_eps_at_the_truth_either_sign() {
    let d = test_device();
    let q = t2(&[[0.5, 0.5, 0.5, 0.5]], &d);
    let eps = 1e-4;
    let at = scalar(q_loss(q.clone().mul_scalar(2.0), q.clone(), eps).unwrap());
    assert!((at - (eps as f32).ln()).abs() < 1e-2, "{at}");
    let neg = scalar(q_loss(q.clone().neg(), q.clone(), eps).unwrap());
    assert!((neg - at).abs() < 1e-2);
    // Orthogonal quaternions: log(1 + ε).
    let ortho = scalar(q_loss(t2(&[[0.5, -0.5, 0.5, -0.5]], &d), q, eps).unwrap());
    assert!((ortho - (1.0 + eps as f32).ln()).abs() < 1e-6, "{ortho}");
    check_gradient(
        |x: Tensor<2>, dev| {
            let g =
                Tensor::<2>::from_data(TensorData::new(vec![0.5f32, 0.5, 0.5, 0.5], [1, 4]), dev);
            q_loss(x, g, 1e-4).unwrap()
        },
        TensorData::new(vec![0.3f32, 0.6, 0.2, 0.5], [1, 4]),
        1e-3,
        2e-2,
    );
}

// -------------------------------------------------------------------------
// Dense losses
// -------------------------------------------------------------------------

#[test]
fn smooth_l1_matches_its_definition() {
    let d = test_device();
    let y = vec_of(smooth_l1(t1(&[-3.0, -0.5, 0.0, 0.4, 2.0], &d), 1.0));
    for (a, b) in y.iter().zip([2.5, 0.125, 0.0, 0.08, 1.5]) {
        assert!((a - b).abs() < 1e-7, "{y:?}");
    }
}

#[test]
fn voting_loss_is_the_point_to_line_distance_and_scale_invariant() {
    // One 1×1 image: pixel (0, 0), keypoint (3, 4). v = (1, 0): the line is
    // the x axis, distance 4, smooth-L1(4) = 3.5. v along (3, 4): 0.
    let d = test_device();
    let kp = Tensor::<3>::from_data(TensorData::new(vec![3.0f32, 4.0], [1, 1, 2]), &d);
    let mask = Tensor::<4>::ones([1, 1, 1, 1], &d);
    let loss = |v: [f32; 2]| {
        let pred = Tensor::<4>::from_data(TensorData::new(v.to_vec(), [1, 2, 1, 1]), &d);
        scalar(voting_loss(pred, kp.clone(), mask.clone(), 1e-12, 1.0).unwrap())
    };
    assert!((loss([1.0, 0.0]) - 3.5).abs() < 1e-5);
    assert!(loss([0.6, 0.8]) < 1e-6);
    for s in [0.1f32, 3.0, -2.0] {
        assert!((loss([s, 0.0]) - 3.5).abs() < 1e-4, "scale {s}");
        assert!((loss([0.3 * s, 0.7 * s]) - loss([0.3, 0.7])).abs() < 1e-4);
    }
    // Gradient on a 3×4 image with a partial mask and two keypoints.
    let mask_v: Vec<f32> = (0..12)
        .map(|i| if i % 3 == 0 { 0.0 } else { 1.0 })
        .collect();
    let pred: Vec<f32> = (0..48).map(|i| ((i as f32) * 0.7).sin()).collect();
    check_gradient(
        |x: Tensor<4>, dev| {
            let kp = Tensor::<3>::from_data(
                TensorData::new(vec![1.3f32, 0.4, 2.6, 2.9], [1, 2, 2]),
                dev,
            );
            let m = Tensor::<4>::from_data(TensorData::new(mask_v.clone(), [1, 1, 3, 4]), dev);
            voting_loss(x, kp, m, 1e-6, 1.0).unwrap()
        },
        TensorData::new(pred, [1, 4, 3, 4]),
        1e-3,
        2e-2,
    );
}

#[test]
fn dense_voting_loss_equals_the_broadcast_one_and_keeps_instances_apart() {
    // A 3×4 image, two keypoints: the same keypoints at every pixel give
    // voting_loss's value.
    let d = test_device();
    let pred = Tensor::<4>::from_data(
        TensorData::new(
            (0..48)
                .map(|i| ((i as f32) * 0.7).sin())
                .collect::<Vec<_>>(),
            [1, 4, 3, 4],
        ),
        &d,
    );
    let mask = Tensor::<4>::from_data(
        TensorData::new(
            (0..12)
                .map(|i| if i % 3 == 0 { 0.0f32 } else { 1.0 })
                .collect::<Vec<_>>(),
            [1, 1, 3, 4],
        ),
        &d,
    );
    let kp = [1.3f32, 0.4, 2.6, 2.9];
    let broadcast = Tensor::<3>::from_data(TensorData::new(kp.to_vec(), [1, 2, 2]), &d);
    let map: Vec<f32> = kp.iter().flat_map(|&v| [v; 12]).collect();
    let map = Tensor::<4>::from_data(TensorData::new(map, [1, 4, 3, 4]), &d);
    let a = scalar(voting_loss(pred.clone(), broadcast, mask.clone(), 1e-6, 1.0).unwrap());
    let b = scalar(voting_loss_dense(pred, map, mask, 1e-6, 1.0).unwrap());
    assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    // Two pixels of a 1×2 image, each pointing at its own instance's
    // keypoint: (0, 0) → (0, 5) along y, (1, 0) → (1, −5) along −y: zero;
    // swapping the keypoints makes both 1 px off their lines (smooth-L1
    // 0.5), and the broadcast loss cannot express either.
    let pred = Tensor::<4>::from_data(
        TensorData::new(vec![0.0f32, 0.0, 1.0, -1.0], [1, 2, 1, 2]),
        &d,
    );
    let mask = Tensor::<4>::ones([1, 1, 1, 2], &d);
    let kps = |x0: f32, x1: f32, y0: f32, y1: f32| {
        Tensor::<4>::from_data(TensorData::new(vec![x0, x1, y0, y1], [1, 2, 1, 2]), &d)
    };
    let own = scalar(
        voting_loss_dense(
            pred.clone(),
            kps(0.0, 1.0, 5.0, -5.0),
            mask.clone(),
            1e-12,
            1.0,
        )
        .unwrap(),
    );
    assert!(own < 1e-6, "{own}");
    let swapped = scalar(
        voting_loss_dense(
            pred.clone(),
            kps(1.0, 0.0, -5.0, 5.0),
            mask.clone(),
            1e-12,
            1.0,
        )
        .unwrap(),
    );
    assert!((swapped - 0.5).abs() < 1e-5, "{swapped}");
    let wrong = Tensor::<4>::zeros([1, 4, 1, 2], &d);
    assert!(voting_loss_dense(pred, wrong, mask, 1e-6, 1.0).is_err());
}

#[test]
fn vector_field_loss_normalises_by_mask_and_channels() {
    // Mask of 2 pixels, 2 channels; differences 0.5 (→ 0.125) and 2 (→ 1.5)
    // at the masked pixels, and a large one outside the mask (ignored):
    // (0.125 + 1.5) / (2 pixels · 2 channels).
    let d = test_device();
    let pred = Tensor::<4>::from_data(
        TensorData::new(vec![0.5f32, 0.0, 9.0, 0.0, 2.0, 9.0], [1, 2, 1, 3]),
        &d,
    );
    let mask = Tensor::<4>::from_data(TensorData::new(vec![1.0f32, 1.0, 0.0], [1, 1, 1, 3]), &d);
    let l = vector_field_loss(
        pred.clone(),
        pred.zeros_like(),
        mask.clone(),
        VectorFieldNorm::PerComponent,
        1.0,
    )
    .unwrap();
    assert!((scalar(l) - 1.625 / 4.0).abs() < 1e-6);
    // L2 form: per pixel |(0.5, 0)| = 0.5 and |(0, 2)| = 2, over 2 pixels · 1 keypoint.
    let l2 = vector_field_loss(
        pred.clone(),
        pred.zeros_like(),
        mask.clone(),
        VectorFieldNorm::L2,
        1.0,
    )
    .unwrap();
    assert!((scalar(l2) - 1.625 / 2.0).abs() < 1e-5);
    // Zero at the truth.
    let at_truth = vector_field_loss(
        pred.clone(),
        pred.clone(),
        mask.clone(),
        VectorFieldNorm::L2,
        1.0,
    )
    .unwrap();
    assert!(scalar(at_truth) < 1e-6);
    // Empty mask: 0, not NaN.
    let empty = vector_field_loss(
        pred.clone(),
        pred.zeros_like(),
        mask.zeros_like(),
        VectorFieldNorm::PerComponent,
        1.0,
    )
    .unwrap();
    assert_eq!(scalar(empty), 0.0);
    let target: Vec<f32> = (0..24).map(|i| ((i as f32) * 1.3).cos()).collect();
    check_gradient(
        |x: Tensor<4>, dev| {
            let t = Tensor::<4>::from_data(TensorData::new(target.clone(), [1, 4, 2, 3]), dev);
            let m = Tensor::<4>::from_data(
                TensorData::new(vec![1.0f32, 0.0, 1.0, 1.0, 1.0, 0.0], [1, 1, 2, 3]),
                dev,
            );
            vector_field_loss(x, t, m, VectorFieldNorm::L2, 1.0).unwrap()
        },
        TensorData::new(
            (0..24)
                .map(|i| ((i as f32) * 0.9).sin())
                .collect::<Vec<f32>>(),
            [1, 4, 2, 3],
        ),
        1e-3,
        2e-2,
    );
}

#[test]
fn dice_is_zero_for_identical_and_near_one_for_disjoint_masks() {
    let d = test_device();
    let a = Tensor::<4>::from_data(
        TensorData::new(vec![1.0f32, 1.0, 0.0, 0.0], [1, 1, 2, 2]),
        &d,
    );
    let b = Tensor::<4>::from_data(
        TensorData::new(vec![0.0f32, 0.0, 1.0, 1.0], [1, 1, 2, 2]),
        &d,
    );
    assert_eq!(
        scalar(soft_dice_loss(a.clone(), a.clone(), 1.0).unwrap()),
        0.0
    );
    // 1 − s/(2 + 2 + s) with s = 1e-3.
    let disjoint = scalar(soft_dice_loss(a.clone(), b, 1e-3).unwrap());
    assert!((disjoint - (1.0 - 1e-3 / 4.001)).abs() < 1e-6);
    check_gradient(
        |x: Tensor<4>, dev| {
            let g = Tensor::<4>::from_data(
                TensorData::new(vec![1.0f32, 1.0, 0.0, 0.0], [1, 1, 2, 2]),
                dev,
            );
            soft_dice_loss(x, g, 1.0).unwrap()
        },
        TensorData::new(vec![0.7f32, 0.2, 0.4, 0.9], [1, 1, 2, 2]),
        1e-3,
        2e-2,
    );
}

#[test]
fn cross_entropy_matches_torch_semantics() {
    let d = test_device();
    // Uniform logits over 4 classes: ln 4 everywhere.
    let logits = Tensor::<4>::zeros([1, 4, 2, 2], &d);
    let labels = Tensor::<3, Int>::from_data(TensorData::new(vec![0i64, 1, 2, 3], [1, 2, 2]), &d);
    let ce = scalar(
        cross_entropy_2d(logits.clone(), labels.clone(), &CrossEntropy2dConfig::new()).unwrap(),
    );
    assert!((ce - 4f32.ln()).abs() < 1e-6);
    // Logits favouring class 0 at every pixel, class weights and an ignored pixel:
    // nll(0) = ln(1 + 3e^-2), nll(other) = 2 + nll(0).
    let mut v = vec![0.0f32; 16];
    v[..4].fill(2.0);
    let logits = Tensor::<4>::from_data(TensorData::new(v.clone(), [1, 4, 2, 2]), &d);
    let labels = Tensor::<3, Int>::from_data(TensorData::new(vec![0i64, 1, 255, 1], [1, 2, 2]), &d);
    let cfg = CrossEntropy2dConfig::new()
        .with_class_weights(Some(vec![1.0, 3.0, 1.0, 1.0]))
        .with_ignore_index(Some(255));
    let ce = scalar(cross_entropy_2d(logits, labels, &cfg).unwrap());
    let n0 = (1.0f32 + 3.0 * (-2f32).exp()).ln();
    let want = (n0 + 3.0 * (2.0 + n0) * 2.0) / 7.0;
    assert!((ce - want).abs() < 1e-5, "{ce} vs {want}");
    let bad = Tensor::<3, Int>::from_data(TensorData::new(vec![0i64, 1, 7, 1], [1, 2, 2]), &d);
    let err = cross_entropy_2d(logits_zero(&d), bad, &CrossEntropy2dConfig::new()).unwrap_err();
    assert_eq!(
        err,
        LossError::Label {
            loss: "cross_entropy_2d",
            label: 7,
            classes: 4
        }
    );
    check_gradient(
        |x: Tensor<4>, dev| {
            let l =
                Tensor::<3, Int>::from_data(TensorData::new(vec![0i64, 1, 2, 3], [1, 2, 2]), dev);
            cross_entropy_2d(x, l, &CrossEntropy2dConfig::new()).unwrap()
        },
        TensorData::new(
            (0..16)
                .map(|i| ((i as f32) * 0.4).sin())
                .collect::<Vec<f32>>(),
            [1, 4, 2, 2],
        ),
        1e-3,
        2e-2,
    );
}

fn logits_zero(d: &Device) -> Tensor<4> {
    Tensor::zeros([1, 4, 2, 2], d)
}

// -------------------------------------------------------------------------
// Weighted MSE
// -------------------------------------------------------------------------

#[test]
fn axis_weights_match_a_hand_computation() {
    // Mean |x| per component: 0.1, 0.2, 1.0 → ω = 10, 5, 1 → ω̃ = 10/16, 5/16, 1/16.
    let w = AxisWeights::from_labels(&[[0.1, -0.3, 1.5], [-0.1, 0.1, 0.5]]).unwrap();
    let want = [10.0 / 16.0, 5.0 / 16.0, 1.0 / 16.0];
    for (a, b) in w.weights.iter().zip(want) {
        assert!((a - b).abs() < 1e-12);
    }
    assert!((w.weights.iter().sum::<f64>() - 1.0).abs() < 1e-12);
    // Loss: errors (0.16, 0, 0) and (0, 0.32, 1.6) over M = 2:
    // ((10/16·0.16)² + (5/16·0.32)² + (1/16·1.6)²)/2 = 3·0.01/2 = 0.015.
    let d = test_device();
    let pred = t2(&[[0.16, 0.0, 0.0], [0.0, 0.32, 1.6]], &d);
    let l = scalar(weighted_mse_loss(pred.clone(), pred.zeros_like(), &w).unwrap());
    assert!((l - 0.015).abs() < 1e-7, "{l}");
    assert_eq!(
        scalar(weighted_mse_loss(pred.clone(), pred.clone(), &w).unwrap()),
        0.0
    );
    // The per-sample terms: 0.01 and 0.02, before the mean over M.
    let rows = vec_of(weighted_squared_errors(pred.clone(), pred.zeros_like(), &w).unwrap());
    assert_eq!(rows.len(), 2);
    assert!(
        (rows[0] - 0.01).abs() < 1e-7 && (rows[1] - 0.02).abs() < 1e-7,
        "{rows:?}"
    );
    let one_row = t2(&[[0.16, 0.0, 0.0]], &d);
    assert!(weighted_squared_errors(pred.clone(), one_row, &w).is_err());
    let target: Vec<f32> = vec![0.1, -0.2, 0.4, 0.3, 0.0, -0.5];
    let wf = w.clone();
    check_gradient(
        |x: Tensor<2>, dev| {
            let t = Tensor::<2>::from_data(TensorData::new(target.clone(), [2, 3]), dev);
            weighted_mse_loss(x, t, &wf).unwrap()
        },
        TensorData::new(vec![0.3f32, 0.1, -0.2, 0.5, 0.25, 0.1], [2, 3]),
        1e-3,
        1e-2,
    );
    let err = AxisWeights::from_labels(&[[0.1, 0.0], [0.2, 0.0]]).unwrap_err();
    assert!(
        err.to_string()
            .contains("component 1 is zero in every label"),
        "{err}"
    );
    assert!(AxisWeights::from_labels::<[f64; 2]>(&[]).is_err());
    assert!(AxisWeights::from_labels(&[[f64::NAN, 1.0]]).is_err());
}

// -------------------------------------------------------------------------
// Multibox
// -------------------------------------------------------------------------

#[test]
fn multibox_mines_three_negatives_per_positive() {
    // 6 anchors, 2 classes, anchor 0 positive (class 1). Negative losses are
    // softplus(logit₁ − logit₀); anchors 1…5 get margins 0.5, 3, −1, 2, 1, so
    // the three hardest negatives are anchors 2, 4, 5.
    let d = test_device();
    let margins = [0.0f32, 0.5, 3.0, -1.0, 2.0, 1.0];
    let conf: Vec<f32> = margins.iter().flat_map(|m| [0.0, *m]).collect();
    let conf = Tensor::<3>::from_data(TensorData::new(conf, [1, 6, 2]), &d);
    let labels =
        Tensor::<2, Int>::from_data(TensorData::new(vec![1i64, 0, 0, 0, 0, 0], [1, 6]), &d);
    let mut loc_v = vec![0.0f32; 24];
    loc_v[0] = 0.5; // positive anchor, smooth-L1 0.125
    loc_v[4] = 9.0; // a negative anchor's box is ignored
    let loc = Tensor::<3>::from_data(TensorData::new(loc_v, [1, 6, 4]), &d);
    let out = MultiboxLossConfig::new()
        .init()
        .forward(loc.clone(), conf, loc.zeros_like(), labels)
        .unwrap();
    assert_eq!((out.positives, out.negatives), (1, 3));
    let softplus = |x: f32| (1.0 + x.exp()).ln();
    let want_conf = softplus(0.0) + softplus(3.0) + softplus(2.0) + softplus(1.0);
    assert!((scalar(out.confidence) - want_conf).abs() < 1e-5);
    assert!((scalar(out.localization) - 0.125).abs() < 1e-6);
    assert!((scalar(out.loss) - want_conf - 0.125).abs() < 1e-5);
    check_gradient(
        |x: Tensor<3>, dev| {
            let labels = Tensor::<2, Int>::from_data(
                TensorData::new(vec![1i64, 0, 2, 0, 0, 0], [1, 6]),
                dev,
            );
            let loc = Tensor::<3>::from_data(
                TensorData::new(
                    (0..24)
                        .map(|i| (i as f32 * 0.3).sin())
                        .collect::<Vec<f32>>(),
                    [1, 6, 4],
                ),
                dev,
            );
            MultiboxLossConfig::new()
                .init()
                .forward(loc.clone(), x, loc.zeros_like(), labels)
                .unwrap()
                .loss
        },
        TensorData::new(
            (0..18)
                .map(|i| (i as f32 * 0.77).cos())
                .collect::<Vec<f32>>(),
            [1, 6, 3],
        ),
        1e-3,
        2e-2,
    );
}

#[test]
fn multibox_without_positives_is_zero() {
    let d = test_device();
    let conf = Tensor::<3>::ones([2, 4, 3], &d);
    let labels = Tensor::<2, Int>::zeros([2, 4], &d);
    let loc = Tensor::<3>::ones([2, 4, 4], &d);
    let out = MultiboxLossConfig::new()
        .init()
        .forward(loc.clone(), conf, loc.zeros_like(), labels)
        .unwrap();
    assert_eq!(scalar(out.loss), 0.0);
    assert_eq!(out.positives, 0);
}
