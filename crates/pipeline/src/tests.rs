//! The pipeline's wiring with oracle stages: a synthetic approach whose
//! frames encode their pixel positions (so the detector knows which part
//! of the frame a tile or a tracking window shows), rectangular objects at
//! known distances, and stages that answer from that ground truth.

use std::cell::RefCell;
use std::rc::Rc;

use posekit_data::image_io::DepthImage;
use posekit_geometry::{DepthScale, Intrinsics, Pose};

use super::*;

/// A frame whose pixel (x, y) stores x and y, so a crop knows where it
/// came from.
fn coded_frame(w: u32, h: u32) -> RgbImage {
    RgbImage::from_fn(w, h, |x, y| {
        image::Rgb([
            (x % 256) as u8,
            (y % 256) as u8,
            ((x / 256) * 16 + y / 256) as u8,
        ])
    })
}

/// Where in the frame an image of [`coded_frame`] starts.
fn origin(im: &RgbImage) -> (f64, f64) {
    let p = im.get_pixel(0, 0).0;
    let x = (p[2] / 16) as u32 * 256 + p[0] as u32;
    let y = (p[2] % 16) as u32 * 256 + p[1] as u32;
    (x as f64, y as f64)
}

const W: usize = 640;
const H: usize = 480;
const MUG: u32 = 6;
const CUP: u32 = 7;
const BOX: u32 = 1;

/// An object of the test world.
#[derive(Debug, Clone, Copy)]
struct Thing {
    bbox: BBox,
    obj_id: u32,
    /// What the segmenter calls it (a look-alike's twin, say).
    segmented_as: u32,
    score: f64,
    distance_m: f64,
}

/// The current frame's objects, shared by the oracles and the test.
#[derive(Debug, Clone, Default)]
struct World(Rc<RefCell<Vec<Thing>>>);

impl World {
    fn set(&self, things: Vec<Thing>) {
        *self.0.borrow_mut() = things;
    }

    fn things(&self) -> Vec<Thing> {
        self.0.borrow().clone()
    }
}

/// Detector classes: the box 1, the mug and the cup one class (6).
fn class_of(obj: u32) -> Option<usize> {
    match obj {
        BOX => Some(1),
        MUG | CUP => Some(6),
        _ => None,
    }
}

impl Detector for World {
    /// Every object whose box shows at least half in the image.
    fn detect(
        &self,
        images: &[RgbImage],
    ) -> std::result::Result<Vec<Vec<Detection>>, posekit_models::RunError> {
        Ok(images
            .iter()
            .map(|im| {
                let (ox, oy) = origin(im);
                let view = BBox {
                    x1: ox,
                    y1: oy,
                    x2: ox + im.width() as f64,
                    y2: oy + im.height() as f64,
                };
                self.things()
                    .iter()
                    .filter(|t| t.bbox.intersection_area(&view) >= 0.5 * t.bbox.area())
                    .map(|t| Detection {
                        bbox: t
                            .bbox
                            .clip(view.x2, view.y2)
                            .translate(-ox, -oy)
                            .clip(im.width() as f64, im.height() as f64),
                        score: t.score,
                        class_id: class_of(t.obj_id).unwrap(),
                    })
                    .collect()
            })
            .collect())
    }
}

impl FrameDetector for World {
    fn class_of_object(&self, obj_id: u32) -> Option<usize> {
        class_of(obj_id)
    }
}

fn inside(b: &BBox, i: usize) -> bool {
    let (x, y) = ((i % W) as f64 + 0.5, (i / W) as f64 + 0.5);
    b.x1 <= x && x < b.x2 && b.y1 <= y && y < b.y2
}

impl Segmenter for World {
    fn segment(&self, _view: &RgbdView<'_>, _device: &Device) -> Result<Vec<u32>> {
        let things = self.things();
        Ok((0..W * H)
            .map(|i| {
                things
                    .iter()
                    .find(|t| inside(&t.bbox, i))
                    .map_or(0, |t| t.segmented_as)
            })
            .collect())
    }
}

/// Says which object is under each mask, from the world.
impl LookAlikeClassifier for World {
    fn objects(&self) -> &[u32] {
        &[MUG, CUP]
    }

    fn classify(
        &self,
        _view: &RgbdView<'_>,
        masks: &[&Mask],
        _device: &Device,
    ) -> Result<Vec<Option<(u32, f64)>>> {
        let things = self.things();
        Ok(masks
            .iter()
            .map(|m| {
                let i = m.data.iter().position(|&v| v)?;
                things
                    .iter()
                    .find(|t| inside(&t.bbox, i))
                    .map(|t| (t.obj_id, 0.9))
            })
            .collect())
    }
}

/// A pose at the object's distance on the optical axis.
impl PoseEstimator for World {
    fn objects(&self) -> &[u32] {
        &[BOX, MUG, CUP]
    }

    fn estimate(
        &self,
        view: &RgbdView<'_>,
        queries: &[(&Mask, u32)],
        _device: &Device,
    ) -> Result<Vec<std::result::Result<PoseEstimate, NoPose>>> {
        Ok(queries
            .iter()
            .map(|(m, _)| {
                let i = m.data.iter().position(|&v| v).ok_or(NoPose::EmptyMask)?;
                let z = f64::from(view.depth.data[i]) * view.depth_scale.metres_per_unit;
                let pose = Pose::new(
                    nalgebra::Rotation3::identity(),
                    nalgebra::Vector3::new(0.0, 0.0, z),
                );
                Ok(PoseEstimate {
                    pose,
                    estimator_pose: pose,
                    confidence: 0.8,
                })
            })
            .collect())
    }
}

fn models(world: &World) -> PipelineModels {
    PipelineModels {
        detector: Box::new(world.clone()),
        segmenter: Box::new(world.clone()),
        classifier: Some(Box::new(world.clone())),
        pose: Box::new(world.clone()),
    }
}

fn config(target: Option<u32>) -> PipelineConfig {
    PipelineConfig {
        target,
        look_alikes: vec![MUG, CUP],
        ..PipelineConfig::default()
    }
}

/// An object of 0.1 m seen through fx = 500 at `d` metres, centred at
/// `(cx, cy)`.
fn thing(obj_id: u32, segmented_as: u32, d: f64, (cx, cy): (f64, f64), score: f64) -> Thing {
    let side = 0.1 * 500.0 / d;
    Thing {
        bbox: BBox::from_center_size(cx, cy, side, side).unwrap(),
        obj_id,
        segmented_as,
        score,
        distance_m: d,
    }
}

/// The RGB-D frame of the world's objects: a coded colour image; depth
/// 1 mm per unit, the objects at their distances in front of a wall at
/// 8 m, the wall missing (0) in the top rows.
fn frame(world: &World) -> (RgbImage, DepthImage) {
    let things = world.things();
    let data = (0..W * H)
        .map(|i| {
            things
                .iter()
                .find(|t| inside(&t.bbox, i))
                .map_or(if i < 4 * W { 0 } else { 8000 }, |t| {
                    (t.distance_m * 1000.0).round() as u16
                })
        })
        .collect();
    (
        coded_frame(W as u32, H as u32),
        DepthImage {
            width: W,
            height: H,
            data,
        },
    )
}

fn run(pipeline: &mut Pipeline, world: &World) -> FrameResult {
    let (rgb, depth) = frame(world);
    let view = RgbdView {
        rgb: &rgb,
        depth: &depth,
        depth_scale: DepthScale {
            metres_per_unit: 1e-3,
        },
        intrinsics: Intrinsics::new(500.0, 500.0, W as f64 / 2.0, H as f64 / 2.0).unwrap(),
    };
    pipeline.process(&view).unwrap()
}

fn device() -> Device {
    posekit_nn::testing::test_device()
}

#[test]
fn an_approach_detects_tracks_then_segments_classifies_and_estimates() {
    use PipelineStage::{Detect, Segment, Track};
    let world = World::default();
    let mut p = Pipeline::new(models(&world), config(Some(MUG)), &device()).unwrap();
    let distances = [6.0, 4.0, 2.9, 2.0, 1.2, 0.95, 0.8, 0.6];
    let mut stages = Vec::new();
    for (k, &d) in distances.iter().enumerate() {
        // The mug drifts right; a box sits beside it, more confident. The
        // segmenter mistakes the mug for the cup, its look-alike.
        let cx = 300.0 + 8.0 * k as f64;
        world.set(vec![
            thing(MUG, CUP, d, (cx, 240.0), 0.7),
            thing(BOX, BOX, d + 0.05, (cx - 130.0 / d.max(1.0), 330.0), 0.95),
        ]);
        let r = run(&mut p, &world);
        stages.push(r.stage);
        // The range is the mug's depth (its box holds only the mug).
        let got = r.distance_m.unwrap();
        assert!((got - d).abs() < 1.5e-3, "frame {k}: {got} m for {d} m");
        // (A tracking window may cut the box a little as the mug moves.)
        let mug_box = world.things()[0].bbox;
        assert!(r.target_box.unwrap().iou(&mug_box) > 0.8, "frame {k}");
        match r.stage {
            Detect => {
                assert_eq!(r.detections.len(), 2);
                assert!(r.latency.detect_ms.is_some() && r.latency.track_ms.is_none());
            }
            Track => {
                assert_eq!(r.detections.len(), 1);
                assert_eq!(r.detections[0].class_id, 6);
                assert!(r.latency.track_ms.is_some() && r.latency.segment_ms.is_none());
            }
            Segment => {
                assert_eq!(r.objects.len(), 2);
                let t = r.target().unwrap();
                assert_eq!((t.obj_id, t.segmented_as), (MUG, CUP));
                assert_eq!(t.class_probability, Some(0.9));
                let z = t.pose.unwrap().unwrap().pose.translation.z;
                assert!((z - d).abs() < 1e-3);
                // The box is no look-alike: the classifier leaves it.
                let other = r.objects.iter().find(|o| o.obj_id == BOX).unwrap();
                assert_eq!(other.class_probability, None);
                // Only the target's pose is estimated by default.
                assert!(other.pose.is_none());
                assert!(r.latency.classify_ms.is_some() && r.latency.pose_ms.is_some());
            }
        }
        assert!(r.latency.total_ms > 0.0);
    }
    assert_eq!(
        stages,
        [
            Detect, Detect, Detect, Track, Track, Track, Segment, Segment
        ]
    );
}

#[test]
fn every_known_region_gets_a_pose_when_asked() {
    let world = World::default();
    let config = PipelineConfig {
        pose_all_objects: true,
        ..config(Some(MUG))
    };
    let mut p = Pipeline::new(models(&world), config, &device()).unwrap();
    for d in [2.0, 0.9, 0.9] {
        world.set(vec![
            thing(MUG, MUG, d, (300.0, 240.0), 0.8),
            thing(BOX, BOX, d, (150.0, 240.0), 0.8),
        ]);
        let r = run(&mut p, &world);
        if r.stage == PipelineStage::Segment {
            assert_eq!(r.objects.len(), 2);
            assert!(r.objects.iter().all(|o| matches!(o.pose, Some(Ok(_)))));
            return;
        }
    }
    panic!("never segmented");
}

#[test]
fn without_a_target_the_most_confident_detection_is_followed() {
    let world = World::default();
    let mut p = Pipeline::new(models(&world), config(None), &device()).unwrap();
    world.set(vec![
        thing(MUG, MUG, 2.5, (300.0, 240.0), 0.7),
        thing(BOX, BOX, 2.0, (150.0, 300.0), 0.95),
    ]);
    let r = run(&mut p, &world);
    assert!((r.distance_m.unwrap() - 2.0).abs() < 1e-3);
    let r = run(&mut p, &world);
    assert_eq!(r.stage, PipelineStage::Track);
    assert_eq!(r.detections[0].class_id, 1);
    // Detections below the score threshold are neither the target nor
    // reported.
    let mut p = Pipeline::new(models(&world), config(None), &device()).unwrap();
    world.set(vec![
        thing(BOX, BOX, 2.0, (150.0, 300.0), 0.3),
        thing(MUG, MUG, 4.0, (400.0, 200.0), 0.6),
    ]);
    let r = run(&mut p, &world);
    assert_eq!(r.switch, None);
    assert_eq!(r.detections.len(), 1);
    assert_eq!(r.detections[0].class_id, 6);
    assert!((r.distance_m.unwrap() - 4.0).abs() < 1e-3);
}

#[test]
fn a_lost_target_falls_back_and_the_track_restarts_from_the_last_region() {
    use PipelineStage::{Detect, Segment, Track};
    let world = World::default();
    let mut p = Pipeline::new(models(&world), config(Some(MUG)), &device()).unwrap();
    let mug = |d| vec![thing(MUG, MUG, d, (320.0, 240.0), 0.8)];
    let mut stages = Vec::new();
    let mut step = |things: Vec<Thing>| {
        world.set(things);
        let r = run(&mut p, &world);
        stages.push(r.stage);
        r
    };
    step(mug(2.0)); // Detect → Track
    step(mug(0.9)); // Track → Segment
    step(mug(0.9));
    // Two frames without the mug: back to tracking, from the last region.
    step(vec![]);
    let r = step(vec![]);
    assert_eq!(
        r.switch,
        Some(StageSwitch {
            from: Segment,
            to: Track,
            reason: SwitchReason::Lost
        })
    );
    // It shows again where it was, a little farther: the tracker's window
    // finds it.
    let r = step(mug(1.5));
    assert_eq!(r.stage, Track);
    assert!(r.target_box.is_some());
    // Gone from tracking twice: back to detection over the whole frame.
    step(vec![]);
    step(vec![]);
    let r = step(mug(2.0));
    assert_eq!(r.stage, Detect);
    assert_eq!(
        stages,
        [
            Detect, Track, Segment, Segment, Segment, Track, Track, Track, Detect
        ]
    );
}

#[test]
fn bad_input_and_settings_are_typed_errors() {
    let world = World::default();
    let e = Pipeline::new(models(&world), config(Some(99)), &device()).unwrap_err();
    assert!(e.to_string().contains("pipeline.target"), "{e}");
    let bad = PipelineConfig {
        range_quantile: 1.5,
        ..config(None)
    };
    let e = Pipeline::new(models(&world), bad, &device()).unwrap_err();
    assert!(e.to_string().contains("pipeline.range_quantile"), "{e}");
    let bad = PipelineConfig {
        tracker: TrackerConfig {
            expand: 0.5,
            ..TrackerConfig::default()
        },
        ..config(None)
    };
    let e = Pipeline::new(models(&world), bad, &device()).unwrap_err();
    assert!(e.to_string().contains("pipeline.tracker.expand"), "{e}");

    // A segmenter that labels the mug as the cup needs the classifier.
    struct Merged(World);
    impl Segmenter for Merged {
        fn segment(&self, view: &RgbdView<'_>, device: &Device) -> Result<Vec<u32>> {
            self.0.segment(view, device)
        }
        fn aliases(&self) -> BTreeMap<u32, u32> {
            BTreeMap::from([(MUG, CUP)])
        }
    }
    let merged = || PipelineModels {
        segmenter: Box::new(Merged(world.clone())),
        ..models(&world)
    };
    assert!(Pipeline::new(merged(), config(Some(MUG)), &device()).is_ok());
    let no_classifier = PipelineModels {
        classifier: None,
        ..merged()
    };
    let e = Pipeline::new(no_classifier, config(Some(MUG)), &device()).unwrap_err();
    assert!(e.to_string().contains("labels object 6 as object 7"), "{e}");
    let e = Pipeline::new(
        merged(),
        PipelineConfig {
            look_alikes: vec![],
            ..config(Some(MUG))
        },
        &device(),
    );
    assert!(e.is_err());

    let mut p = Pipeline::new(models(&world), config(None), &device()).unwrap();
    let (rgb, _) = frame(&world);
    let depth = DepthImage {
        width: 320,
        height: 240,
        data: vec![0; 320 * 240],
    };
    let view = RgbdView {
        rgb: &rgb,
        depth: &depth,
        depth_scale: DepthScale {
            metres_per_unit: 1e-3,
        },
        intrinsics: Intrinsics::new(500.0, 500.0, 320.0, 240.0).unwrap(),
    };
    let e = p.process(&view).unwrap_err().to_string();
    assert!(e.contains("depth") && e.contains("320×240"), "{e}");
    let (_, depth) = frame(&world);
    let view = RgbdView {
        depth: &depth,
        depth_scale: DepthScale {
            metres_per_unit: f64::NAN,
        },
        ..view
    };
    let e = p.process(&view).unwrap_err().to_string();
    assert!(e.contains("depth_scale"), "{e}");
}

#[test]
fn regions_split_classes_and_disjoint_blobs_and_drop_small_ones() {
    // 8×4: object 3 in two blobs (left 2×4, right 2×2), object 5 a
    // single pixel.
    let (w, h) = (8, 4);
    let mut labels = vec![0u32; w * h];
    for y in 0..4 {
        labels[y * w] = 3;
        labels[y * w + 1] = 3;
    }
    for y in 0..2 {
        labels[y * w + 6] = 3;
        labels[y * w + 7] = 3;
    }
    labels[3 * w + 4] = 5;
    let r = regions(&labels, w, h, 2);
    assert_eq!(r.len(), 2);
    assert_eq!((r[0].obj_id, r[0].mask.count()), (3, 8));
    assert_eq!(
        r[0].bbox,
        BBox {
            x1: 0.0,
            y1: 0.0,
            x2: 2.0,
            y2: 4.0
        }
    );
    assert_eq!((r[1].obj_id, r[1].mask.count()), (3, 4));
    assert_eq!(
        r[1].bbox,
        BBox {
            x1: 6.0,
            y1: 0.0,
            x2: 8.0,
            y2: 2.0
        }
    );
    assert_eq!(regions(&labels, w, h, 1).len(), 3);
}
