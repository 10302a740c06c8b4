//! Tiled detection of large frames and the crop tracker of the UAV system
//! (the UAV-system paper), over any [`Detector`].
//!
//! **Tiles.** A frame of any size is covered by 300×300 tiles that overlap
//! by at least `min_overlap` ([`TileGrid`]; a 960×1280 frame gives 4 × 5
//! tiles with 48 px: overlaps of 55 px across and 80 px down), every tile is detected in one batch, and the boxes
//! are mapped back and merged. An object that crosses a seam shows whole in
//! one tile and cut in its neighbour; the cut box touches the neighbour's
//! inner edge and overlaps the whole one by little IoU, so a plain NMS
//! keeps both. The merge ([`merge_tile_detections`]) therefore treats two
//! boxes of a class as one object when either is cut and the smaller lies
//! mostly (`min_cover`) inside the other, or when, from different tiles,
//! they agree inside the part of the frame both tiles see (`min_band_iou`;
//! the pieces of an object much wider than the overlap, cut in every tile,
//! share only that band). A kept piece becomes its union with what joins
//! it: the whole view replaces it and pieces join. \[GAP\] in the paper
//! (the UAV-system paper, erratum 9): overlap and merge rule.
//!
//! **Tracking.** [`CropTracker`] centres a window on the previous box,
//! `expand` times its width and height (\[VAGUE\] "expands it twice": posekit's
//!  reading, 2× the side), clamps it to the frame, resizes it to the
//! detector's input (not keeping the aspect ratio, as the paper's "adjusted
//! to 300 × 300"), detects, and maps the boxes back. It follows the
//! best-scoring box of the tracked class in the window; after
//! `max_misses` frames without one the track is lost.

use image::RgbImage;
use image::imageops::crop_imm;
use posekit_geometry::boxes::{BBox, Detection, Tile, TileGrid, TileMerge, merge_tile_detections};
use serde::{Deserialize, Serialize};

use posekit_nn::ConfigError;

use crate::run::RunError;

type Result<T> = std::result::Result<T, RunError>;

/// Anything that detects boxes in images (an SSD, or a test's oracle).
pub trait Detector {
    /// Detections of each image, in that image's pixels.
    fn detect(&self, images: &[RgbImage]) -> Result<Vec<Vec<Detection>>>;
}

/// Least overlap of neighbouring tiles by default, pixels. \[GAP\]: 48, so
/// an object up to 48 px across lies whole in some tile (2 % of a tile is
/// a 42 px square).
pub const DEFAULT_MIN_OVERLAP: usize = 48;

/// Settings of [`detect_tiled`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TilingConfig {
    /// Tile side, pixels. \[PAPER\] 300.
    pub tile: usize,
    /// Least overlap of neighbouring tiles, pixels ([`DEFAULT_MIN_OVERLAP`]).
    pub min_overlap: usize,
    /// How boxes merge across seams.
    pub merge: TileMerge,
}

impl Default for TilingConfig {
    fn default() -> Self {
        Self {
            tile: 300,
            min_overlap: DEFAULT_MIN_OVERLAP,
            merge: TileMerge::default(),
        }
    }
}

/// What [`detect_tiled`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct TiledDetections {
    /// Merged detections in frame pixels, best first.
    pub detections: Vec<Detection>,
    /// The tiles the frame was cut into.
    pub tiles: Vec<Tile>,
}

fn config_err(field: &str, reason: String) -> RunError {
    RunError::Config(ConfigError::new(field, reason))
}

/// Detects `frame` tile by tile (one batch) and merges the boxes.
///
/// # Errors
/// A tile size of zero or an overlap not below it; the detector's errors.
pub fn detect_tiled<D: Detector + ?Sized>(
    detector: &D,
    frame: &RgbImage,
    config: &TilingConfig,
) -> Result<TiledDetections> {
    let (w, h) = (frame.width() as usize, frame.height() as usize);
    let grid = TileGrid::new(w, h, config.tile, config.tile, config.min_overlap)
        .map_err(|e| config_err("tiling", e.to_string()))?;
    let tiles = grid.tiles();
    let images: Vec<RgbImage> = tiles
        .iter()
        .map(|t| {
            crop_imm(
                frame,
                t.x0 as u32,
                t.y0 as u32,
                t.width as u32,
                t.height as u32,
            )
            .to_image()
        })
        .collect();
    let per_tile = detector.detect(&images)?;
    if per_tile.len() != tiles.len() {
        return Err(config_err(
            "detector",
            format!("{} results for {} tiles", per_tile.len(), tiles.len()),
        ));
    }
    let per_tile: Vec<(Tile, Vec<Detection>)> = tiles.iter().copied().zip(per_tile).collect();
    Ok(TiledDetections {
        detections: merge_tile_detections(&per_tile, (w, h), &config.merge),
        tiles,
    })
}

/// Tiled detection of a frame against detecting each object alone (a
/// tile-sized crop centred on it): the check of the issue's "finds at
/// least 90 % of the objects the detector finds when the object is cropped
/// alone, with no duplicates across seams".
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct TiledCheck {
    /// Objects checked.
    pub objects: usize,
    /// Found in a crop of their own.
    pub found_alone: usize,
    /// Of those, found by the tiled pass too.
    pub found_tiled: usize,
    /// Seam duplicates: objects the tiled pass reports more than once and
    /// more often than the detector does in a crop of their own.
    pub duplicates: usize,
    /// Objects the detector reports more than once in a crop of their own
    /// (a box of the whole object and one of a part of it, say): its own
    /// repeats, which tiling does not add.
    pub repeated_alone: usize,
    /// Tiles of the frame.
    pub tiles: usize,
}

impl TiledCheck {
    /// Adds another frame's counts.
    pub fn add(&mut self, other: &TiledCheck) {
        self.objects += other.objects;
        self.found_alone += other.found_alone;
        self.found_tiled += other.found_tiled;
        self.duplicates += other.duplicates;
        self.repeated_alone += other.repeated_alone;
        self.tiles = other.tiles;
    }

    /// `found_tiled / found_alone` (1 when nothing was found alone).
    pub fn recall(&self) -> f64 {
        if self.found_alone == 0 {
            1.0
        } else {
            self.found_tiled as f64 / self.found_alone as f64
        }
    }
}

/// Runs [`detect_tiled`] on `frame` and detects each of `objects` (box in
/// frame pixels, class) alone in a `config.tile`-sized crop centred on it
/// (shifted to stay inside the frame). An object is found when a detection
/// of its class with at least `min_score` overlaps it by IoU > 0.5. A
/// detection is on the object when it has its class, at least `min_score`,
/// and IoU > 0.5 with it or more than half of its box inside it (a piece
/// cut at a seam); the object is a seam duplicate when the tiled pass has
/// more than one detection on it and more than the crop alone has.
pub fn check_tiled<D: Detector + ?Sized>(
    detector: &D,
    frame: &RgbImage,
    objects: &[(BBox, usize)],
    config: &TilingConfig,
    min_score: f64,
) -> Result<TiledCheck> {
    let tiled = detect_tiled(detector, frame, config)?;
    let (w, h) = (frame.width() as f64, frame.height() as f64);
    let side = config.tile as f64;
    let mut crops = Vec::with_capacity(objects.len());
    let mut origins = Vec::with_capacity(objects.len());
    for (b, _) in objects {
        let (cx, cy) = b.center();
        let x0 = (cx - side / 2.0).clamp(0.0, (w - side).max(0.0)).round();
        let y0 = (cy - side / 2.0).clamp(0.0, (h - side).max(0.0)).round();
        let (cw, ch) = (side.min(w) as u32, side.min(h) as u32);
        crops.push(crop_imm(frame, x0 as u32, y0 as u32, cw, ch).to_image());
        origins.push((x0, y0));
    }
    let alone = detector.detect(&crops)?;
    let found = |dets: &[Detection], b: &BBox, class: usize| {
        dets.iter()
            .filter(|d| d.class_id == class && d.score >= min_score && d.bbox.iou(b) > 0.5)
            .count()
    };
    let on_object = |dets: &[Detection], b: &BBox, class: usize| {
        dets.iter()
            .filter(|d| {
                d.class_id == class
                    && d.score >= min_score
                    && (d.bbox.iou(b) > 0.5 || d.bbox.intersection_area(b) > 0.5 * d.bbox.area())
            })
            .count()
    };
    let mut out = TiledCheck {
        objects: objects.len(),
        tiles: tiled.tiles.len(),
        ..TiledCheck::default()
    };
    for (((b, class), (x0, y0)), dets) in objects.iter().zip(&origins).zip(&alone) {
        let local = b.translate(-x0, -y0);
        let (tiled_on, alone_on) = (
            on_object(&tiled.detections, b, *class),
            on_object(dets, &local, *class),
        );
        if tiled_on > 1 && tiled_on > alone_on {
            out.duplicates += 1;
        }
        if alone_on > 1 {
            out.repeated_alone += 1;
        }
        if found(dets, &local, *class) > 0 {
            out.found_alone += 1;
            if found(&tiled.detections, b, *class) > 0 {
                out.found_tiled += 1;
            }
        }
    }
    Ok(out)
}

/// Settings of [`CropTracker`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrackerConfig {
    /// The window is the previous box's width and height times this.
    /// \[VAGUE\] "expands it twice": 2.
    pub expand: f64,
    /// Least window side, pixels, so a tiny box still gets context.
    /// \[EXT\] 32.
    pub min_window: f64,
    /// Least score of a detection that continues the track. \[EXT\] 0.3.
    pub min_score: f64,
    /// Frames without a detection before the track is lost. \[GAP\] 1.
    pub max_misses: usize,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        Self {
            expand: 2.0,
            min_window: 32.0,
            min_score: 0.3,
            max_misses: 1,
        }
    }
}

/// The state of a track after a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TrackState {
    /// Found in this frame: the box in frame pixels.
    Tracked(Detection),
    /// Not found in this frame, fewer than `max_misses` times in a row:
    /// still searched around the last box.
    Missed {
        /// The last box found.
        last: Detection,
        /// Frames in a row without it.
        misses: usize,
    },
    /// Not found `max_misses` times in a row: the track has ended (the
    /// system falls back to tiled detection).
    Lost {
        /// The last box found.
        last: Detection,
    },
}

/// Follows one target by re-detecting in a window around its last box.
#[derive(Debug, Clone, PartialEq)]
pub struct CropTracker {
    config: TrackerConfig,
    last: Detection,
    misses: usize,
}

impl CropTracker {
    /// A track starting at `initial` (frame pixels; e.g. from
    /// [`detect_tiled`]).
    ///
    /// # Errors
    /// A non-finite or empty box, or an expansion below 1.
    pub fn new(initial: Detection, config: TrackerConfig) -> Result<Self> {
        if !initial.bbox.is_valid() || initial.bbox.area() <= 0.0 {
            return Err(config_err(
                "tracker",
                format!("initial box {:?} is empty or not finite", initial.bbox),
            ));
        }
        if !(config.expand.is_finite() && config.expand >= 1.0) {
            return Err(config_err(
                "tracker.expand",
                format!("{} must be at least 1", config.expand),
            ));
        }
        Ok(Self {
            config,
            last: initial,
            misses: 0,
        })
    }

    /// The last box found.
    pub fn last(&self) -> Detection {
        self.last
    }

    /// The search window for the next frame (`width × height`): the last
    /// box's centre, `expand` times its size (at least `min_window`),
    /// clamped to the frame. `None` when it misses the frame entirely.
    pub fn window(&self, width: usize, height: usize) -> Option<BBox> {
        let b = self.last.bbox;
        let (cx, cy) = b.center();
        let ww = (b.width() * self.config.expand).max(self.config.min_window);
        let wh = (b.height() * self.config.expand).max(self.config.min_window);
        let win = BBox {
            x1: (cx - ww / 2.0).floor().max(0.0),
            y1: (cy - wh / 2.0).floor().max(0.0),
            x2: (cx + ww / 2.0).ceil().min(width as f64),
            y2: (cy + wh / 2.0).ceil().min(height as f64),
        };
        (win.x2 - win.x1 >= 1.0 && win.y2 - win.y1 >= 1.0).then_some(win)
    }

    /// Detects in the window of `frame` and updates the track.
    pub fn update<D: Detector + ?Sized>(
        &mut self,
        detector: &D,
        frame: &RgbImage,
    ) -> Result<TrackState> {
        if self.misses >= self.config.max_misses.max(1) {
            return Ok(TrackState::Lost { last: self.last });
        }
        let found = match self.window(frame.width() as usize, frame.height() as usize) {
            None => None,
            Some(win) => {
                let crop = crop_imm(
                    frame,
                    win.x1 as u32,
                    win.y1 as u32,
                    (win.x2 - win.x1) as u32,
                    (win.y2 - win.y1) as u32,
                )
                .to_image();
                let dets = detector.detect(std::slice::from_ref(&crop))?;
                dets.into_iter()
                    .flatten()
                    .filter(|d| {
                        d.class_id == self.last.class_id && d.score >= self.config.min_score
                    })
                    .max_by(|a, b| a.score.total_cmp(&b.score))
                    .map(|d| Detection {
                        bbox: d.bbox.translate(win.x1, win.y1),
                        ..d
                    })
            }
        };
        Ok(match found {
            Some(d) => {
                self.last = d;
                self.misses = 0;
                TrackState::Tracked(d)
            }
            None => {
                self.misses += 1;
                if self.misses >= self.config.max_misses.max(1) {
                    TrackState::Lost { last: self.last }
                } else {
                    TrackState::Missed {
                        last: self.last,
                        misses: self.misses,
                    }
                }
            }
        })
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// Detects the known objects of a frame: each object's box clipped to
    /// the image it is asked about, if at least 30 % of it shows, scored by
    /// that share. Images are found in the frame by their pixels (each
    /// image's top-left corner encodes its origin).
    struct Oracle {
        objects: Vec<(BBox, usize)>,
    }

    /// A frame whose pixel (x, y) stores x and y, so a crop knows where it
    /// came from.
    pub(crate) fn coded_frame(w: u32, h: u32) -> RgbImage {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([
                (x % 256) as u8,
                (y % 256) as u8,
                ((x / 256) * 16 + y / 256) as u8,
            ])
        })
    }

    pub(crate) fn origin(im: &RgbImage) -> (f64, f64) {
        let p = im.get_pixel(0, 0).0;
        let x = (p[2] / 16) as u32 * 256 + p[0] as u32;
        let y = (p[2] % 16) as u32 * 256 + p[1] as u32;
        (x as f64, y as f64)
    }

    impl Detector for Oracle {
        fn detect(&self, images: &[RgbImage]) -> Result<Vec<Vec<Detection>>> {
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
                    self.objects
                        .iter()
                        .filter_map(|(b, class)| {
                            let shown = b.intersection_area(&view) / b.area();
                            (shown >= 0.3).then(|| Detection {
                                bbox: BBox {
                                    x1: b.x1.max(view.x1) - ox,
                                    y1: b.y1.max(view.y1) - oy,
                                    x2: b.x2.min(view.x2) - ox,
                                    y2: b.y2.min(view.y2) - oy,
                                },
                                // Cut views score higher, the hard case.
                                score: 1.0 - 0.5 * shown,
                                class_id: *class,
                            })
                        })
                        .collect()
                })
                .collect())
        }
    }

    fn bx(x1: f64, y1: f64, x2: f64, y2: f64) -> BBox {
        BBox::new(x1, y1, x2, y2).unwrap()
    }

    #[test]
    fn objects_on_seams_are_found_once() {
        // 1280×960 in 300 px tiles, at least 48 px overlap: x at 0, 245,
        // 490, 735, 980; y at 0, 220, 440, 660. Objects straddling seams (x
        // 245–300 and y 220–300 are shared; the first shows a third of
        // itself in tile 0, so its cut box has IoU 0.33 with the whole
        // one), one at a four-tile corner, one inside a tile, one at the
        // frame edge, two of one class side by side on the edge of a tile.
        let objects = vec![
            (bx(280.0, 100.0, 340.0, 150.0), 1),
            (bx(100.0, 250.0, 140.0, 310.0), 2),
            (bx(480.0, 420.0, 530.0, 470.0), 1),
            (bx(600.0, 600.0, 640.0, 640.0), 3),
            (bx(1240.0, 900.0, 1280.0, 960.0), 2),
            (bx(750.0, 50.0, 790.0, 90.0), 1),
            (bx(792.0, 50.0, 832.0, 90.0), 1),
        ];
        let oracle = Oracle {
            objects: objects.clone(),
        };
        let frame = coded_frame(1280, 960);
        let out = detect_tiled(&oracle, &frame, &TilingConfig::default()).unwrap();
        assert_eq!(out.tiles.len(), 20);
        assert_eq!(out.detections.len(), objects.len(), "{:#?}", out.detections);
        for (b, class) in &objects {
            let hits: Vec<&Detection> = out
                .detections
                .iter()
                .filter(|d| d.class_id == *class && d.bbox.iou(b) > 0.5)
                .collect();
            assert_eq!(hits.len(), 1, "{b:?}: {hits:?}");
            // The whole box, not a cut piece.
            assert!(hits[0].bbox.iou(b) > 0.99, "{b:?}: {hits:?}");
        }
    }

    #[test]
    fn check_against_crops_counts_found_and_duplicated_objects() {
        let objects = vec![
            (bx(280.0, 100.0, 340.0, 150.0), 1),
            (bx(600.0, 600.0, 640.0, 640.0), 3),
            (bx(1000.0, 500.0, 1040.0, 540.0), 2),
        ];
        let oracle = Oracle {
            objects: objects.clone(),
        };
        let frame = coded_frame(1280, 960);
        let c = check_tiled(&oracle, &frame, &objects, &TilingConfig::default(), 0.3).unwrap();
        assert_eq!(
            c,
            TiledCheck {
                objects: 3,
                found_alone: 3,
                found_tiled: 3,
                duplicates: 0,
                repeated_alone: 0,
                tiles: 20,
            }
        );
        // Without the cover rule the seam object is reported twice.
        let plain = TilingConfig {
            merge: TileMerge {
                min_cover: 1.0,
                min_band_iou: 1.0,
                ..TileMerge::default()
            },
            ..TilingConfig::default()
        };
        let c = check_tiled(&oracle, &frame, &objects, &plain, 0.3).unwrap();
        // The first object's cut copy (IoU 0.33), and the third's copy cut
        // at a tile corner (x 1035 and y 520: 0.875 · 0.5 of it, IoU 0.44).
        assert_eq!(c.duplicates, 2);
        assert_eq!(c.found_tiled, 3);
        // A detector that misses every whole object finds nothing alone.
        let blind = Oracle { objects: vec![] };
        let c = check_tiled(&blind, &frame, &objects, &TilingConfig::default(), 0.3).unwrap();
        assert_eq!((c.found_alone, c.found_tiled, c.recall()), (0, 0, 1.0));
        // A detector that also boxes a part of the third object, alone as
        // in the tiled pass: its own repeat, not a seam duplicate.
        let mut seen = objects.clone();
        seen.push((bx(1005.0, 505.0, 1020.0, 520.0), 2));
        let parts = Oracle { objects: seen };
        let c = check_tiled(&parts, &frame, &objects, &TilingConfig::default(), 0.3).unwrap();
        assert_eq!((c.duplicates, c.repeated_alone, c.found_tiled), (0, 1, 3));
    }

    #[test]
    fn a_plain_nms_would_keep_the_cut_duplicates() {
        // The reason for the cover rule: the same objects merged by IoU alone.
        let oracle = Oracle {
            objects: vec![(bx(280.0, 100.0, 340.0, 150.0), 1)],
        };
        let frame = coded_frame(1280, 960);
        let plain = TilingConfig {
            merge: TileMerge {
                min_cover: 1.0,
                min_band_iou: 1.0,
                ..TileMerge::default()
            },
            ..TilingConfig::default()
        };
        let out = detect_tiled(&oracle, &frame, &plain).unwrap();
        assert_eq!(out.detections.len(), 2);
        let out = detect_tiled(&oracle, &frame, &TilingConfig::default()).unwrap();
        assert_eq!(out.detections.len(), 1);
    }

    #[test]
    fn tracker_follows_a_moving_object_and_reports_it_lost() {
        let frame = coded_frame(1280, 960);
        let start = Detection {
            bbox: bx(400.0, 300.0, 440.0, 340.0),
            score: 0.9,
            class_id: 1,
        };
        let mut t = CropTracker::new(start, TrackerConfig::default()).unwrap();
        // Window: centre (420, 320), 80 × 80.
        assert_eq!(t.window(1280, 960), Some(bx(380.0, 280.0, 460.0, 360.0)));
        // The object moves 15 px right per frame: still inside the window.
        for step in 1..=4 {
            let x = 400.0 + 15.0 * step as f64;
            let oracle = Oracle {
                objects: vec![(bx(x, 300.0, x + 40.0, 340.0), 1)],
            };
            match t.update(&oracle, &frame).unwrap() {
                TrackState::Tracked(d) => {
                    assert!((d.bbox.x1 - x).abs() < 1e-9, "{d:?}");
                    assert_eq!(d.class_id, 1);
                }
                s => panic!("step {step}: {s:?}"),
            }
        }
        // Another class in the window does not continue the track; the
        // object jumped away: lost.
        let oracle = Oracle {
            objects: vec![
                (bx(470.0, 300.0, 510.0, 340.0), 2),
                (bx(900.0, 300.0, 940.0, 340.0), 1),
            ],
        };
        assert!(matches!(
            t.update(&oracle, &frame).unwrap(),
            TrackState::Lost { last } if (last.bbox.x1 - 460.0).abs() < 1e-9
        ));
        // Once lost, it stays lost.
        assert!(matches!(
            t.update(&oracle, &frame).unwrap(),
            TrackState::Lost { .. }
        ));
    }

    #[test]
    fn tracker_window_is_clamped_and_tolerates_misses() {
        let start = Detection {
            bbox: bx(0.0, 10.0, 10.0, 14.0),
            score: 0.9,
            class_id: 1,
        };
        let config = TrackerConfig {
            max_misses: 2,
            ..TrackerConfig::default()
        };
        let mut t = CropTracker::new(start, config).unwrap();
        // 20 × 8 grows to the 32 px minimum, clamped at the left and top.
        assert_eq!(t.window(100, 100), Some(bx(0.0, 0.0, 21.0, 28.0)));
        let none = Oracle { objects: vec![] };
        let frame = coded_frame(100, 100);
        assert!(matches!(
            t.update(&none, &frame).unwrap(),
            TrackState::Missed { misses: 1, .. }
        ));
        assert!(matches!(
            t.update(&none, &frame).unwrap(),
            TrackState::Lost { .. }
        ));
        assert!(
            CropTracker::new(
                Detection {
                    bbox: bx(1.0, 1.0, 1.0, 5.0),
                    ..start
                },
                TrackerConfig::default()
            )
            .is_err()
        );
    }
}
