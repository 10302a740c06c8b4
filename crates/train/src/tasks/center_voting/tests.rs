use burn::tensor::Device;
use burn::tensor::{Int, TensorData};
use nalgebra::{Point2, Vector2};
use nalgebra::{Point3, Vector3};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::units::LengthUnit;
use posekit_geometry::{Intrinsics, Pose};
use posekit_metrics::model::ObjectModel;
use posekit_models::CenterVotingOutput;
use rand::{RngExt, SeedableRng};

use super::*;

const W: usize = 96;
const H: usize = 64;

fn intrinsics() -> Intrinsics {
    Intrinsics::new(120.0, 118.0, 47.5, 31.5).unwrap()
}

/// A square instance: class, top-left corner, side, pose.
struct Inst {
    class: usize,
    x0: usize,
    y0: usize,
    side: usize,
    pose: Pose,
}

fn scene(rng: &mut StdRng) -> Vec<Inst> {
    let pose = |x: f64, y: f64, z: f64, rng: &mut StdRng| {
        Pose::new(random_rotation(rng), Vector3::new(x, y, z))
    };
    vec![
        // Two instances of class 1, one of class 2.
        Inst {
            class: 1,
            x0: 5,
            y0: 10,
            side: 20,
            pose: pose(-0.12, -0.02, 0.6, rng),
        },
        Inst {
            class: 1,
            x0: 60,
            y0: 30,
            side: 18,
            pose: pose(0.1, 0.05, 0.8, rng),
        },
        Inst {
            class: 2,
            x0: 35,
            y0: 5,
            side: 14,
            pose: pose(0.0, -0.1, 0.7, rng),
        },
    ]
}

/// Exact outputs for `insts` (class-specific, 2 classes), with
/// `outlier_share` of the foreground pixels given a random direction and
/// quaternion, and quaternion signs flipped at every other pixel.
fn outputs(insts: &[Inst], outlier_share: f64, rng: &mut StdRng) -> CenterHostOutput {
    let plane = W * H;
    let k = intrinsics();
    let mut seg = vec![0f32; 3 * plane];
    let mut directions = vec![0f32; 4 * plane];
    let mut depth = vec![0f32; 2 * plane];
    let mut quaternions = vec![0f32; 8 * plane];
    seg[..plane].fill(5.0);
    for inst in insts {
        let c = inst.class - 1;
        let centre = k.project(&Point3::from(inst.pose.translation)).unwrap();
        let quat = inst.pose.quat();
        for y in inst.y0..inst.y0 + inst.side {
            for x in inst.x0..inst.x0 + inst.side {
                let q = y * W + x;
                seg[q] = 0.0;
                seg[inst.class * plane + q] = 5.0;
                let outlier = rng.random::<f64>() < outlier_share;
                let d = if outlier {
                    let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
                    Vector2::new(a.cos(), a.sin())
                } else {
                    (centre - Point2::new(x as f64, y as f64)).normalize()
                };
                directions[(2 * c) * plane + q] = d.x as f32;
                directions[(2 * c + 1) * plane + q] = d.y as f32;
                depth[c * plane + q] = inst.pose.translation.z as f32;
                let qq = if outlier {
                    posekit_geometry::Pose::new(random_rotation(rng), Vector3::zeros()).quat()
                } else {
                    quat
                };
                let s = if q.is_multiple_of(2) { 1.0 } else { -1.0 };
                for j in 0..4 {
                    quaternions[(4 * c + j) * plane + q] = (s * qq[j]) as f32;
                }
            }
        }
    }
    CenterHostOutput {
        size: [W, H],
        seg,
        directions,
        depth,
        quaternions,
        layout: CenterHeadLayout::ClassSpecific,
    }
}

#[test]
fn one_voting_layer_finds_and_separates_every_instance_with_its_pose() {
    let mut rng = StdRng::seed_from_u64(1);
    let insts = scene(&mut rng);
    let out = outputs(&insts, 0.3, &mut rng);
    let found =
        estimate_instances(&out, &intrinsics(), &CenterInference::default(), &mut rng).unwrap();
    assert_eq!(found.len(), 3, "{found:?}");
    let k = intrinsics();
    for inst in &insts {
        let centre = k.project(&Point3::from(inst.pose.translation)).unwrap();
        let hit = found
            .iter()
            .filter(|f| f.class == inst.class)
            .min_by(|a, b| {
                (a.centre - centre)
                    .norm()
                    .total_cmp(&(b.centre - centre).norm())
            })
            .unwrap();
        assert!(
            (hit.centre - centre).norm() < 0.5,
            "{} vs {centre}",
            hit.centre
        );
        // Every pixel predicts the true depth, but a few outliers of the
        // other instance of class 1 vote for this centre and bring theirs
        // (20 cm off); x and y move with the centre by z / f per pixel.
        let (t, z) = (hit.pose.translation, inst.pose.translation.z);
        assert!((t.z - z).abs() < 5e-3, "{} vs {z}", t.z);
        let off_axis = (centre - Point2::new(47.5, 31.5)).norm() / 118.0;
        let slack = (hit.centre - centre).norm() * z / 118.0 + (t.z - z).abs() * (1.0 + off_axis);
        assert!(hit.pose.translation_error_m(&inst.pose) <= slack + 1e-9);
        assert!(hit.pose.rotation_error_deg(&inst.pose) < 0.5);
        // An outlier pixel has a random direction and a random
        // quaternion, so few reach the instance's pixels (those voting for
        // its centre); each pixel's class probability is 0.987.
        assert!(hit.score > 0.9 && hit.score <= 0.987, "{}", hit.score);
    }
}

#[test]
fn small_classes_and_broken_outputs_give_no_instance_or_an_error() {
    let mut rng = StdRng::seed_from_u64(2);
    let mut insts = scene(&mut rng);
    insts.truncate(1);
    insts[0].side = 5; // 25 pixels < 30
    let out = outputs(&insts, 0.0, &mut rng);
    let cfg = CenterInference::default();
    let none = |out: &CenterHostOutput, rng: &mut StdRng| {
        estimate_instances(out, &intrinsics(), &cfg, rng)
            .unwrap()
            .is_empty()
    };
    assert!(none(&out, &mut rng));
    // NaN directions cannot vote; a negative depth is no pose.
    let insts = scene(&mut rng);
    let mut out = outputs(&insts, 0.0, &mut rng);
    out.directions.iter_mut().for_each(|v| *v = f32::NAN);
    assert!(none(&out, &mut rng));
    let mut out = outputs(&insts, 0.0, &mut rng);
    out.depth.iter_mut().for_each(|v| *v = -*v);
    assert!(none(&out, &mut rng));
    // NaN class scores and quaternions drop the instances, not the image.
    let mut out = outputs(&insts, 0.0, &mut rng);
    out.quaternions.iter_mut().for_each(|v| *v = f32::NAN);
    assert!(none(&out, &mut rng));
    // Planes that do not fit are an error naming them.
    let mut out = outputs(&insts, 0.0, &mut rng);
    out.depth.pop();
    let e = estimate_instances(&out, &intrinsics(), &cfg, &mut rng).unwrap_err();
    assert!(e.to_string().contains("depth"), "{e}");
    let empty = CenterHostOutput {
        size: [0, 0],
        seg: vec![],
        directions: vec![],
        depth: vec![],
        quaternions: vec![],
        layout: CenterHeadLayout::ClassSpecific,
    };
    assert!(estimate_instances(&empty, &intrinsics(), &cfg, &mut rng).is_err());
}

/// The network output (`[1, …]` tensors) and targets of `insts`; the
/// output equals the targets but for `depth_offset` metres on every depth.
fn tensors(
    insts: &[Inst],
    depth_offset: f32,
    device: &Device,
) -> (CenterVotingOutput, CenterTargets) {
    let mut rng = StdRng::seed_from_u64(9);
    let host = outputs(insts, 0.0, &mut rng);
    let plane = W * H;
    let t4 =
        |v: Vec<f32>, c: usize| Tensor::<4>::from_data(TensorData::new(v, [1, c, H, W]), device);
    let mut labels = vec![0i64; plane];
    let mut pixel_instance = vec![-1i64; plane];
    let (mut dch, mut zch, mut qch) = (
        vec![0i64; 2 * plane],
        vec![0i64; plane],
        vec![0i64; 4 * plane],
    );
    let (mut tdir, mut tz, mut tq) = (
        vec![0f32; 2 * plane],
        vec![0f32; plane],
        vec![0f32; 4 * plane],
    );
    for (i, inst) in insts.iter().enumerate() {
        let c = inst.class - 1;
        for y in inst.y0..inst.y0 + inst.side {
            for x in inst.x0..inst.x0 + inst.side {
                let q = y * W + x;
                labels[q] = inst.class as i64;
                pixel_instance[q] = i as i64;
                zch[q] = c as i64;
                tz[q] = host.depth[c * plane + q];
                for j in 0..2 {
                    dch[j * plane + q] = (2 * c + j) as i64;
                    tdir[j * plane + q] = host.directions[(2 * c + j) * plane + q];
                }
                let quat = inst.pose.quat();
                for j in 0..4 {
                    qch[j * plane + q] = (4 * c + j) as i64;
                    tq[j * plane + q] = quat[j] as f32;
                }
            }
        }
    }
    let k = intrinsics();
    let n = insts.len();
    let mut rays = Vec::new();
    let (mut gq, mut gt) = (Vec::new(), Vec::new());
    for inst in insts {
        let t = inst.pose.translation;
        let c = k.project(&Point3::from(t)).unwrap();
        rays.extend([
            ((c.x - 47.5) / 120.0) as f32,
            ((c.y - 31.5) / 118.0) as f32,
            1.0,
        ]);
        gq.extend(inst.pose.quat().map(|v| v as f32));
        gt.extend([t.x as f32, t.y as f32, t.z as f32]);
    }
    // A 4 cm box's corners and centre as the model points.
    let mut pts = Vec::new();
    for _ in 0..n {
        for corner in 0..8 {
            let s = |bit: usize| {
                if corner >> bit & 1 == 1 {
                    0.02f32
                } else {
                    -0.02
                }
            };
            pts.extend([s(0), s(1), s(2) * 1.5]);
        }
    }
    let t2 = |v: Vec<f32>, c: usize| Tensor::<2>::from_data(TensorData::new(v, [n, c]), device);
    let ti = |v: Vec<i64>, c: usize| {
        Tensor::<4, Int>::from_data(TensorData::new(v, [1, c, H, W]), device)
    };
    let depth = t4(
        host.depth
            .iter()
            .map(|z| if *z > 0.0 { z + depth_offset } else { 0.0 })
            .collect(),
        2,
    );
    let out = CenterVotingOutput {
        seg: t4(host.seg.iter().map(|v| v * 4.0).collect(), 3),
        directions: t4(host.directions, 4),
        depth: depth.clone(),
        depth_raw: depth,
        depth_encoding: CenterDepth::Metres,
        quaternions: t4(host.quaternions, 8),
        layout: CenterHeadLayout::ClassSpecific,
    };
    let targets = CenterTargets {
        labels: Tensor::from_data(TensorData::new(labels.clone(), [1, H, W]), device),
        mask: t4(labels.iter().map(|&l| f32::from(l > 0)).collect(), 1),
        direction_channels: ti(dch, 2),
        depth_channel: ti(zch, 1),
        quaternion_channels: ti(qch, 4),
        directions: t4(tdir, 2),
        depth: t4(tz, 1),
        quaternions: t4(tq, 4),
        instances: InstanceTargets {
            pixel_instance,
            quaternions: t2(gq, 4),
            translations: t2(gt, 3),
            rays: t2(rays, 3),
            points: Tensor::from_data(TensorData::new(pts, [n, 8, 3]), device),
            symmetric: vec![false, true, false],
        },
    };
    (out, targets)
}

#[test]
fn the_loss_vanishes_at_the_truth_and_the_aggregate_reaches_the_depth() {
    let d = posekit_nn::testing::test_device();
    let mut rng = StdRng::seed_from_u64(3);
    let insts = scene(&mut rng);
    let v = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
    let cfg = CenterLossConfig::default();
    // Exact outputs (quaternion signs flipped at every other pixel): the
    // aggregated pose is the truth, L_T and L_R vanish.
    let (out, targets) = tensors(&insts, 0.0, &d);
    let l = center_loss(out, targets, &cfg, &[]).unwrap();
    let lt = v(l.translation);
    assert!(lt < 1e-10, "{lt}");
    let lr = v(l.rotation);
    assert!(lr < 1e-9, "{lr}");
    assert!(v(l.seg) < 1e-3);
    // Depth 5 cm off: L_T = ½·0.05² per pixel; the shape-match loss sees
    // the translation error only with translation.
    let (out, targets) = tensors(&insts, 0.05, &d);
    let off = center_loss(out.clone(), targets.clone(), &cfg, &[]).unwrap();
    let lt = v(off.translation.clone());
    assert!((lt - 0.5 * 0.05 * 0.05).abs() < 1e-6, "{lt}");
    let rot = v(off.rotation.clone());
    assert!(rot > 1e-4, "{rot}");
    let without = CenterLossConfig {
        with_translation: false,
        ..cfg
    };
    let l = center_loss(out.clone(), targets.clone(), &without, &[]).unwrap();
    assert!(v(l.rotation) < 1e-9);
    // Total = α·CE + β·L_T + 100·L_R.
    let total = v(off.total);
    let parts = v(off.seg) + v(off.translation.clone()) + 100.0 * rot;
    assert!((total - parts).abs() < 1e-5 * total.max(1.0));
    // Gradient reaches the depth head through the shape-match term.
    let q = CenterLossConfig {
        rotation: RotationLoss::QLoss,
        ..cfg
    };
    assert_eq!(q.gamma(), 1.0);
    let l = center_loss(out, targets, &q, &[]).unwrap();
    // QLoss at the truth is log ε everywhere.
    assert!((v(l.rotation) - 1e-4f64.ln()).abs() < 1e-3);
}

#[test]
fn a_standardised_depth_head_is_trained_in_spreads_not_metres() {
    let d = posekit_nn::testing::test_device();
    let mut rng = StdRng::seed_from_u64(3);
    let insts = scene(&mut rng);
    let v = |t: Tensor<1>| f64::from(t.into_scalar::<f32>());
    let enc = CenterDepth::Standardised {
        mean_m: 0.7,
        spread_m: 0.1,
    };
    // Each depth of the head's targets decodes to itself; a raw 0 is the mean.
    for z in [0.45, 0.7, 1.1] {
        let raw = Tensor::<4>::from_floats([[[[enc.encode(z) as f32]]]], &d);
        let back = f64::from(enc.decode(raw).into_scalar::<f32>());
        assert!((back - z).abs() < 1e-6, "{back} vs {z}");
    }
    assert_eq!(enc.encode(0.7), 0.0);
    let log = CenterDepth::Log { mean_m: 0.7 };
    let raw = Tensor::<4>::from_floats([[[[log.encode(0.9) as f32]]]], &d);
    assert!((f64::from(log.decode(raw).into_scalar::<f32>()) - 0.9).abs() < 1e-6);
    // The depth 5 cm off everywhere: the head is half a spread off, so the
    // depth term is ½·0.5² where metres would give ½·0.05².
    let (out, targets) = tensors(&insts, 0.05, &d);
    let raw = enc.encode_tensor(out.depth.clone());
    let out = CenterVotingOutput {
        depth_raw: raw,
        depth_encoding: enc,
        ..out
    };
    let l = center_loss(out, targets, &CenterLossConfig::default(), &[]).unwrap();
    let depth = v(l.depth);
    assert!((depth - 0.5 * 0.5 * 0.5).abs() < 1e-5, "{depth}");
    assert!(v(l.direction) < 1e-10);
    assert!((v(l.translation) - depth).abs() < 1e-6);
}

#[test]
fn the_stage_budget_credits_the_stage_made_exact() {
    // A 10 × 6 × 4 cm box's corners: diameter 12.3 cm, ADD under 1.23 cm.
    let pts: Vec<Point3<f64>> = (0..8)
        .map(|c| {
            let s = |bit: usize, h: f64| if c >> bit & 1 == 1 { h } else { -h };
            Point3::new(s(0, 0.05), s(1, 0.03), s(2, 0.02))
        })
        .collect();
    let model = ObjectModel::new("box", &pts, LengthUnit::Metre, false).unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let truth = Pose::new(random_rotation(&mut rng), Vector3::new(0.1, -0.05, 0.8));
    let turned = truth.rotation
        * nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians());
    // Depth 5 cm too far along the true ray: only the true depth and the
    // true translation repair it.
    let far = Pose::new(truth.rotation, truth.translation * (0.85 / 0.8));
    assert_eq!(
        stage_hits(&far, &truth, &model),
        [false, false, true, false, true]
    );
    // Turned by 30°, the translation exact: only the true rotation.
    let rot = Pose::new(turned, truth.translation);
    assert_eq!(
        stage_hits(&rot, &truth, &model),
        [false, true, false, false, false]
    );
    // The centre 3 cm off sideways at the right depth: the true centre
    // (and the true translation) repair it, the depth does not.
    let side = Pose::new(
        truth.rotation,
        truth.translation + Vector3::new(0.03, 0.0, 0.0),
    );
    assert_eq!(
        stage_hits(&side, &truth, &model),
        [false, false, false, true, true]
    );
    assert_eq!(stage_hits(&truth, &truth, &model), [true; 5]);
}

#[test]
fn gamma_ramps_in_over_its_warm_up_epochs() {
    let cfg = CenterLossConfig {
        gamma_warmup_epochs: 4,
        ..CenterLossConfig::default()
    };
    let at: Vec<f64> = [0, 1, 2, 4, 9]
        .iter()
        .map(|&e| cfg.at_epoch(e).gamma())
        .collect();
    assert_eq!(at, [0.0, 25.0, 50.0, 100.0, 100.0]);
    // No warm-up: the paper's γ from the first step, QLoss's 1.
    assert_eq!(CenterLossConfig::default().at_epoch(0).gamma(), 100.0);
    let q = CenterLossConfig {
        rotation: RotationLoss::QLoss,
        gamma_warmup_epochs: 2,
        ..CenterLossConfig::default()
    };
    assert_eq!(q.at_epoch(1).gamma(), 0.5);
}

#[test]
fn a_training_split_sets_the_depth_encoding() {
    let z = [0.6, 0.8, 1.0];
    match DepthTarget::Standardised.encoding(&z) {
        CenterDepth::Standardised { mean_m, spread_m } => {
            assert!((mean_m - 0.8).abs() < 1e-12);
            assert!((spread_m - (0.08f64 / 3.0).sqrt()).abs() < 1e-12);
        }
        other => panic!("{other:?}"),
    }
    let CenterDepth::Log { mean_m } = DepthTarget::Log.encoding(&z) else {
        panic!("not log");
    };
    assert!((mean_m - 0.8).abs() < 1e-12);
    assert_eq!(DepthTarget::Metres.encoding(&z), CenterDepth::Metres);
    // One depth has no spread: a centimetre stands in.
    assert_eq!(
        DepthTarget::Standardised.encoding(&[0.5, 0.5]),
        CenterDepth::Standardised {
            mean_m: 0.5,
            spread_m: 0.01
        }
    );
}

#[test]
fn the_shape_match_loss_trains_the_depth_head() {
    let d = Device::flex().autodiff();
    let mut rng = StdRng::seed_from_u64(4);
    let insts = scene(&mut rng);
    let (out, targets) = tensors(&insts, 0.05, &d);
    let depth = out.depth.clone().require_grad();
    let out = CenterVotingOutput {
        depth: depth.clone(),
        depth_raw: depth.clone(),
        ..out
    };
    let cfg = CenterLossConfig {
        beta: 0.0,
        ..CenterLossConfig::default()
    };
    let l = center_loss(out, targets, &cfg, &[]).unwrap();
    let grads = l.total.backward();
    let g: Vec<f32> = depth
        .grad(&grads)
        .unwrap()
        .into_data()
        .try_to_vec()
        .unwrap();
    // Depth too large everywhere: the gradient pushes it down on the
    // instances' pixels only.
    let plane = W * H;
    let inst = &insts[0];
    let q = (inst.y0 + 1) * W + inst.x0 + 1;
    assert!(g[q] > 0.0, "{}", g[q]);
    assert_eq!(g[plane], 0.0);
}

fn write_dataset(dir: &std::path::Path, split: &str, seed: u64) {
    posekit_data::synth::SyntheticGenerator::new(posekit_data::synth::SynthConfig {
        width: 128,
        height: 96,
        intrinsics: Intrinsics::new(114.0, 114.0, 64.0, 48.0).unwrap(),
        scenes: 1,
        frames_per_scene: 3,
        seed,
        ..posekit_data::synth::SynthConfig::default()
    })
    .unwrap()
    .write_bop(dir, split)
    .unwrap();
}

fn input() -> CenterInputConfig {
    CenterInputConfig {
        width: 64,
        height: 48,
    }
}

#[test]
fn batch_targets_point_at_each_instance_centre_with_its_depth_and_rotation() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), "train", 21);
    let data =
        CenterDataset::from_bop(dir.path(), "train", &[1, 2, 3, 4, 5, 6, 7], &input(), 50).unwrap();
    assert_eq!(data.samples.len(), 3);
    assert!(data.loss_points.iter().all(|p| p.len() == 50));
    let s = &data.samples[0];
    // Centres are the projected origins at the input scale (half the
    // frame's 128 px width).
    for inst in &s.instances {
        let c = s
            .intrinsics
            .project(&Point3::from(inst.pose.translation))
            .unwrap();
        assert!((c - inst.centre).norm() < 1e-9);
        assert!((s.intrinsics.fx - 57.0).abs() < 1e-9);
    }
    let d = posekit_nn::testing::test_device();
    let mut rng = StdRng::seed_from_u64(1);
    let b = make_batch(
        &data,
        &[0, 1],
        CenterHeadLayout::ClassSpecific,
        None,
        &mut rng,
        &d,
    );
    let t = &b.targets;
    let (w, plane) = (64usize, 64 * 48);
    let dirs: Vec<f32> = t.directions.clone().into_data().try_to_vec().unwrap();
    let depth: Vec<f32> = t.depth.clone().into_data().try_to_vec().unwrap();
    let quats: Vec<f32> = t.quaternions.clone().into_data().try_to_vec().unwrap();
    let dch: Vec<i64> = t
        .direction_channels
        .clone()
        .into_data()
        .convert::<i64>()
        .try_to_vec()
        .unwrap();
    let qch: Vec<i64> = t
        .quaternion_channels
        .clone()
        .into_data()
        .convert::<i64>()
        .try_to_vec()
        .unwrap();
    let n0 = s.instances.len();
    let mut checked = 0;
    for q in 0..plane {
        let slot = usize::from(s.instance_map[q]);
        if slot == 0 {
            assert_eq!(t.instances.pixel_instance[q], -1);
            continue;
        }
        let inst = &s.instances[slot - 1];
        let class = usize::from(inst.class) - 1;
        assert_eq!(t.instances.pixel_instance[q], (slot - 1) as i64);
        let e = inst.centre - Point2::new((q % w) as f64, (q / w) as f64);
        assert!((f64::from(dirs[q]) - e.x / e.norm()).abs() < 1e-5);
        assert!((f64::from(dirs[plane + q]) - e.y / e.norm()).abs() < 1e-5);
        assert_eq!(dch[plane + q], (2 * class + 1) as i64);
        assert_eq!(qch[3 * plane + q], (4 * class + 3) as i64);
        assert!((f64::from(depth[q]) - inst.pose.translation.z).abs() < 1e-6);
        let quat = inst.pose.quat();
        assert!((f64::from(quats[2 * plane + q]) - quat[2]).abs() < 1e-6);
        checked += 1;
    }
    assert!(checked > 50);
    // The second sample's instances follow the first's; each ray times the
    // true depth is the true translation.
    let second = &data.samples[1];
    assert_eq!(t.instances.symmetric.len(), n0 + second.instances.len());
    let rays: Vec<f32> = t.instances.rays.clone().into_data().try_to_vec().unwrap();
    let ts: Vec<f32> = t
        .instances
        .translations
        .clone()
        .into_data()
        .try_to_vec()
        .unwrap();
    for i in 0..t.instances.symmetric.len() {
        for c in 0..3 {
            assert!((rays[3 * i + c] * ts[3 * i + 2] - ts[3 * i + c]).abs() < 1e-6);
        }
    }
    assert_eq!(
        t.instances.points.dims(),
        [t.instances.symmetric.len(), 50, 3]
    );
}

#[test]
fn a_short_run_trains_saves_and_predicts_bop_rows() {
    let dir = tempfile::tempdir().unwrap();
    write_dataset(dir.path(), "train", 21);
    write_dataset(dir.path(), "val", 22);
    let mut run = CenterVotingRun::cpu_tiny();
    run.input = input();
    run.loss_points = 30;
    run.model = run
        .model
        .with_bifpn_width(Some(16))
        .with_bifpn_repeats(Some(1))
        .with_decoder_widths([16, 8])
        .with_stochastic_depth(0.0);
    run.train.epochs = 2;
    run.train.batch_size = 2;
    run.train.device = crate::DeviceChoice::Flex;
    run.depth = DepthTarget::Standardised;
    run.loss_terms = true;
    let out = dir.path().join("run");
    let result = run
        .train(dir.path(), &out, false, crate::progress::Output::Quiet)
        .unwrap();
    assert_eq!(result.state.epochs_done, 2);
    assert_eq!(result.class_ids.len(), 7);
    // The loss terms of the initial network and of each epoch: finite,
    // and every term but a switched-off one moves the shared map.
    let terms: Vec<&str> = result.initial_loss_terms.iter().map(|t| t.term).collect();
    assert_eq!(terms, ["seg", "direction", "depth", "rotation"]);
    for t in &result.initial_loss_terms {
        assert!(t.value.is_finite() && t.feature_grad_norm > 0.0, "{t:?}");
    }
    for e in &result.state.epochs {
        for t in terms.iter() {
            let g = e.valid[&format!("grad_{t}")];
            assert!(g.is_finite() && g > 0.0, "epoch {}: {t} {g}", e.epoch);
        }
        let acc = e.valid["pixel_accuracy"];
        assert!((0.0..=1.0).contains(&acc), "{acc}");
        assert!(e.valid["always_mean_depth_error_m"] > 0.0);
    }
    let d = posekit_nn::testing::test_device();
    let trained = TrainedCenterVoting::load(&out, &d).unwrap();
    // The split's depth statistics travel with the run.
    let CenterDepth::Standardised { mean_m, spread_m } = trained.model.depth_encoding() else {
        panic!("{:?}", trained.model.depth_encoding());
    };
    assert!(
        (0.45..0.9).contains(&mean_m) && spread_m > 0.01,
        "{mean_m} {spread_m}"
    );
    // Each term's gradient scales with its weight; γ = 0 leaves the
    // rotation term nothing.
    let ad = Device::flex().autodiff();
    let samples = trained.samples(dir.path(), "val").unwrap();
    let net = trained.model.clone().fork(&ad);
    let terms = |cfg: &CenterLossConfig| {
        let mut rng = StdRng::seed_from_u64(2);
        let b = make_batch(
            &samples,
            &[0, 1],
            trained.model.layout(),
            None,
            &mut rng,
            &ad,
        );
        loss_term_gradients(&net, b, cfg, &[]).unwrap()
    };
    let base = terms(&CenterLossConfig::default());
    let heavier = terms(&CenterLossConfig {
        alpha: 2.0,
        gamma: Some(0.0),
        ..CenterLossConfig::default()
    });
    // (No stochastic depth in this run: each call sees the same features.)
    let ratio = heavier[0].feature_grad_norm / base[0].feature_grad_norm;
    assert!((ratio - 2.0).abs() < 1e-4, "{ratio}");
    let same = heavier[1].feature_grad_norm / base[1].feature_grad_norm;
    assert!((same - 1.0).abs() < 1e-5, "{same}");
    assert_eq!((heavier[3].value, heavier[3].feature_grad_norm), (0.0, 0.0));
    let report = trained.evaluate_split(dir.path(), "val", &d).unwrap();
    assert!(report.instances > 0);
    assert!(report.add_10 >= 0.0 && report.add_10 <= 1.0);
    let (again, rows) = trained.test_split(dir.path(), "val", &d).unwrap();
    assert_eq!(again, report);
    assert_eq!(
        rows.len(),
        trained.predict_split(dir.path(), "val", &d).unwrap().len()
    );
    assert_eq!(
        report.found,
        (report.instances - report.not_found) as f64 / report.instances as f64
    );
    assert_eq!(
        report.instances,
        report.not_found + found_count(&trained, dir.path())
    );
    // A run directory of another network is refused by name.
    let other = dir.path().join("other");
    std::fs::create_dir_all(&other).unwrap();
    assert!(TrainedCenterVoting::load(&other, &d).is_err());
}

/// Instances with an estimate near their centre, counted again through
/// `predict_split`'s rows.
fn found_count(trained: &TrainedCenterVoting, data: &std::path::Path) -> usize {
    let d = posekit_nn::testing::test_device();
    let rows = trained.predict_split(data, "val", &d).unwrap();
    let samples = trained.samples(data, "val").unwrap();
    let mut n = 0;
    for s in &samples.samples {
        let found: Vec<CenterInstance> = rows
            .iter()
            .filter(|r| (r.scene_id, r.im_id) == s.source)
            .map(|r| {
                let class = trained
                    .class_ids
                    .iter()
                    .position(|&o| o == r.obj_id)
                    .unwrap()
                    + 1;
                CenterInstance {
                    class,
                    centre: s
                        .intrinsics
                        .project_unchecked(&Point3::from(r.pose.translation)),
                    pose: r.pose,
                    inliers: 0,
                    score: r.score,
                }
            })
            .collect();
        n += match_instances(&s.instances, &found, trained.match_radius_px)
            .iter()
            .filter(|m| m.is_some())
            .count();
    }
    n
}
