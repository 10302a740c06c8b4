//! The built-in synthetic data generator: scenes of several procedural (or
//! user-given PLY) objects with mutual occlusion, rendered by a software
//! rasteriser and written as a standard BOP dataset, so that every loader,
//! converter and the doctor apply to it. Deterministic by seed: frame
//! `(scene, frame)` depends only on the seed and its indices.
//!
//! Each frame has RGB, 16-bit depth with a stated depth scale, per-instance
//! full and visible masks, ground-truth poses, intrinsics and
//! `scene_gt_info` (bbox_obj, bbox_visib, px_count_all / valid / visib,
//! visib_fract). Optional Gaussian depth noise and depth holes.

pub mod meshes;
pub mod placement;
pub mod raster;
mod scene;
pub mod user;

use std::path::Path;

use nalgebra::{Point2, Vector3};
use posekit_geometry::points::{Aabb, diameter};
use posekit_geometry::rotation::random_rotation;
use posekit_geometry::{DepthScale, Intrinsics, Pose};
use rand::{RngExt, SeedableRng, rngs::StdRng};
use serde::{Deserialize, Serialize};

use crate::bop::{
    BopWriter, ContinuousSymmetry, Frame, GtInfo, Instance, LookAlike, ModelInfo, ModelsInfo,
    ObjectCatalog,
};
use crate::error::{DatasetError, Result};
use crate::image_io::{DepthImage, Mask, RgbImage};
use crate::ply::Mesh;
use meshes::{BuiltinObject, ProceduralObject, Symmetry};
use placement::{Backdrop, ObjectShape};
pub use placement::{LinemodPlacement, OcclusionPlacement, Placement, YcbvPlacement};
use raster::{Light, RenderBuffers, draw};
use scene::{background, background_plane, gaussian, random_light};

/// Settings of the generator. Defaults give LINEMOD-like 640×480 frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SynthConfig {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Camera intrinsics. Default: the LINEMOD camera (fx 572.4114,
    /// fy 573.57043, cx 325.2611, cy 242.04899).
    pub intrinsics: Intrinsics,
    /// Built-in objects to draw from (object id = position + 1).
    pub objects: Vec<BuiltinObject>,
    /// Tessellation of the built-in objects (segments around curved parts).
    pub detail: usize,
    /// Fewest objects in a frame.
    pub min_objects_per_frame: usize,
    /// Most objects in a frame (objects may repeat: several instances).
    pub max_objects_per_frame: usize,
    /// Scenes.
    pub scenes: usize,
    /// Frames per scene.
    pub frames_per_scene: usize,
    /// Range of object distances (camera z), metres.
    pub distance_m: (f64, f64),
    /// Depth unit written to `scene_camera.json`: mm per raw value.
    pub depth_scale_mm: f64,
    /// Standard deviation of Gaussian depth noise, mm (0 = off).
    pub depth_noise_mm: f64,
    /// Share of pixels whose depth is dropped (0 = off).
    pub depth_hole_fraction: f64,
    /// Seed.
    pub seed: u64,
    /// How each frame's objects are chosen and posed ([`Placement`]):
    /// `classic` (the default: `min..=max` instances with replacement, any
    /// rotation, depths in `distance_m`) or `linemod`.
    pub placement: Placement,
}

impl Default for SynthConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            intrinsics: Intrinsics {
                fx: 572.4114,
                fy: 573.57043,
                cx: 325.2611,
                cy: 242.04899,
                skew: 0.0,
            },
            objects: BuiltinObject::ALL.to_vec(),
            detail: 24,
            min_objects_per_frame: 2,
            max_objects_per_frame: 4,
            scenes: 2,
            frames_per_scene: 10,
            distance_m: (0.45, 0.9),
            depth_scale_mm: 0.1,
            depth_noise_mm: 0.0,
            depth_hole_fraction: 0.0,
            seed: 0,
            placement: Placement::Classic,
        }
    }
}

impl SynthConfig {
    /// The `linemod` preset: LINEMOD's regime ([`LinemodPlacement`]'s
    /// defaults) around `target` (an object's name), with the other
    /// built-in objects as distractors, at LINEMOD's 640×480 and camera.
    /// A built-in target outside the default seven (one of
    /// [`BuiltinObject::ASYMMETRIC`]) joins them as the last object.
    pub fn linemod(target: &str) -> Self {
        let mut objects = Self::default().objects;
        if let Some(extra) = BuiltinObject::EVERY
            .into_iter()
            .find(|o| o.name() == target && !objects.contains(o))
        {
            objects.push(extra);
        }
        Self {
            objects,
            placement: Placement::Linemod(LinemodPlacement {
                target: target.into(),
                ..LinemodPlacement::default()
            }),
            ..Self::default()
        }
    }

    /// The `occlusion` preset: Occlusion-LINEMOD's regime
    /// ([`OcclusionPlacement`]'s defaults) over every built-in object, at
    /// LINEMOD's 640×480 and camera.
    pub fn occlusion() -> Self {
        Self {
            placement: Placement::Occlusion(OcclusionPlacement::default()),
            ..Self::default()
        }
    }

    /// The `ycbv` preset: YCB-Video's regime ([`YcbvPlacement`]'s
    /// defaults) over every built-in object, at 640×480 with YCB-Video's
    /// camera (fx 1066.778, fy 1067.487, cx 312.9869, cy 241.3109).
    pub fn ycbv() -> Self {
        Self {
            intrinsics: Intrinsics {
                fx: 1066.778,
                fy: 1067.487,
                cx: 312.9869,
                cy: 241.3109,
                skew: 0.0,
            },
            placement: Placement::Ycbv(YcbvPlacement::default()),
            ..Self::default()
        }
    }

    /// Checks every field.
    pub fn validate(&self) -> Result<()> {
        if self.width == 0 || self.height == 0 || self.width > 8192 || self.height > 8192 {
            return Err(DatasetError::Config {
                field: "image size",
                reason: format!("{}×{} must be within 1..=8192", self.width, self.height),
            });
        }
        self.intrinsics
            .validate()
            .map_err(|e| DatasetError::Config {
                field: "intrinsics",
                reason: e.to_string(),
            })?;
        if self.min_objects_per_frame == 0
            || self.min_objects_per_frame > self.max_objects_per_frame
        {
            return Err(DatasetError::Config {
                field: "objects per frame",
                reason: format!(
                    "need 1 ≤ min ({}) ≤ max ({})",
                    self.min_objects_per_frame, self.max_objects_per_frame
                ),
            });
        }
        let (near, far) = self.distance_m;
        if !(near.is_finite()
            && far.is_finite()
            && raster::NEAR_PLANE_M * 4.0 <= near
            && near <= far)
        {
            return Err(DatasetError::Config {
                field: "distance_m",
                reason: format!("({near}, {far}) must satisfy 0.2 ≤ near ≤ far"),
            });
        }
        if !(self.depth_scale_mm.is_finite() && self.depth_scale_mm > 0.0)
            || far * 1000.0 / self.depth_scale_mm > 60000.0
        {
            return Err(DatasetError::Config {
                field: "depth_scale_mm",
                reason: format!(
                    "{} cannot store depths up to {far} m + background in 16 bits",
                    self.depth_scale_mm
                ),
            });
        }
        if !(self.depth_noise_mm.is_finite() && self.depth_noise_mm >= 0.0) {
            return Err(DatasetError::Config {
                field: "depth_noise_mm",
                reason: format!("{} must be ≥ 0", self.depth_noise_mm),
            });
        }
        if !(0.0..1.0).contains(&self.depth_hole_fraction) {
            return Err(DatasetError::Config {
                field: "depth_hole_fraction",
                reason: format!("{} must be in [0, 1)", self.depth_hole_fraction),
            });
        }
        self.placement.validate()
    }
}

/// The generator with its objects built.
#[derive(Debug, Clone)]
pub struct SyntheticGenerator {
    config: SynthConfig,
    objects: Vec<ProceduralObject>,
    look_alikes: Vec<LookAlike>,
    /// The `linemod` placement's target.
    target: Option<usize>,
    /// What placing needs of each object.
    shapes: Vec<ObjectShape>,
}

/// Checks that `split` names one folder inside a dataset (not empty, no
/// path separator, not `.` or `..`), so that writing it stays inside.
///
/// # Errors
/// Any other name, as a `split` error.
pub fn check_split_name(split: &str) -> Result<()> {
    let plain = !split.is_empty()
        && split != "."
        && split != ".."
        && !split.contains(['/', '\\'])
        && split.chars().all(|c| !c.is_control());
    if plain {
        Ok(())
    } else {
        Err(DatasetError::Config {
            field: "split",
            reason: format!(
                "{split:?} is not a folder name: a split is one folder inside the dataset"
            ),
        })
    }
}

/// splitmix64: decorrelates (seed, scene, frame) into a per-frame seed.
fn mix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl SyntheticGenerator {
    /// A generator over the configured built-in objects.
    pub fn new(config: SynthConfig) -> Result<Self> {
        let objects = config
            .objects
            .iter()
            .map(|o| o.build(config.detail))
            .collect();
        let mut generator = Self::with_objects(config, objects)?;
        let listed = &generator.config.objects;
        generator.look_alikes = listed
            .iter()
            .enumerate()
            .flat_map(|(i, o)| {
                let twin = o.without_part();
                listed
                    .iter()
                    .enumerate()
                    .filter(move |&(_, t)| Some(*t) == twin)
                    .map(move |(j, _)| LookAlike {
                        object: i as u32 + 1,
                        twin: j as u32 + 1,
                    })
            })
            .collect();
        Ok(generator)
    }

    /// A generator over the given objects (e.g. user PLY meshes through
    /// [`ProceduralObject::from_mesh`]); `config.objects` is ignored.
    pub fn with_objects(config: SynthConfig, objects: Vec<ProceduralObject>) -> Result<Self> {
        config.validate()?;
        if objects.is_empty() {
            return Err(DatasetError::Config {
                field: "objects",
                reason: "at least one object is needed".into(),
            });
        }
        for o in &objects {
            if o.mesh.faces.is_empty() {
                return Err(DatasetError::Config {
                    field: "objects",
                    reason: format!("object {} has no faces", o.name),
                });
            }
        }
        let target = match &config.placement {
            Placement::Linemod(p) => Some(
                objects
                    .iter()
                    .position(|o| o.name == p.target)
                    .ok_or_else(|| DatasetError::Config {
                        field: "placement.target",
                        reason: format!(
                            "`{}` is none of the objects ({})",
                            p.target,
                            objects
                                .iter()
                                .map(|o| o.name.as_str())
                                .collect::<Vec<_>>()
                                .join(", ")
                        ),
                    })?,
            ),
            _ => None,
        };
        let shapes = match config.placement {
            // `classic` needs no shapes (and big user meshes would pay for
            // their diameters).
            Placement::Classic => Vec::new(),
            _ => objects
                .iter()
                .map(|o| {
                    let bad = |e: posekit_geometry::GeometryError| DatasetError::Config {
                        field: "objects",
                        reason: format!("{}: {e}", o.name),
                    };
                    let bb = Aabb::from_points(&o.mesh.positions).map_err(bad)?;
                    Ok(ObjectShape {
                        diameter_m: diameter(&o.mesh.positions).map_err(bad)?,
                        min: bb.min.coords,
                        max: bb.max.coords,
                    })
                })
                .collect::<Result<_>>()?,
        };
        Ok(Self {
            config,
            objects,
            look_alikes: Vec::new(),
            target,
            shapes,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.config
    }

    /// The objects; object id `i + 1` is `objects()[i]`.
    pub fn objects(&self) -> &[ProceduralObject] {
        &self.objects
    }

    /// Pairs of objects where one is the other plus a part, with one
    /// texture (the built-in mug and cup when both are drawn; none for
    /// user objects).
    pub fn look_alikes(&self) -> &[LookAlike] {
        &self.look_alikes
    }

    /// The catalog written beside the dataset: object names and
    /// [`Self::look_alikes`].
    pub fn catalog(&self) -> ObjectCatalog {
        ObjectCatalog {
            names: self
                .objects
                .iter()
                .enumerate()
                .map(|(i, o)| (i as u32 + 1, o.name.clone()))
                .collect(),
            look_alikes: self.look_alikes.clone(),
        }
    }

    /// `models_info.json` for the objects (mm), with the declared symmetries.
    pub fn models_info(&self) -> Result<ModelsInfo> {
        let mut info = ModelsInfo::new();
        for (i, o) in self.objects.iter().enumerate() {
            let pts = &o.mesh.positions;
            let bb = Aabb::from_points(pts).map_err(|e| DatasetError::Config {
                field: "objects",
                reason: e.to_string(),
            })?;
            let d = diameter(pts).map_err(|e| DatasetError::Config {
                field: "objects",
                reason: e.to_string(),
            })?;
            let mm = |v: f64| v * 1000.0;
            let (symmetries_discrete, symmetries_continuous) = match &o.symmetry {
                Symmetry::None => (Vec::new(), Vec::new()),
                Symmetry::Discrete(poses) => (
                    poses
                        .iter()
                        .map(|p| {
                            let m = p.to_matrix4();
                            (0..16)
                                .map(|k| {
                                    if k % 4 == 3 && k < 12 {
                                        mm(m[(k / 4, 3)])
                                    } else {
                                        m[(k / 4, k % 4)]
                                    }
                                })
                                .collect()
                        })
                        .collect(),
                    Vec::new(),
                ),
                Symmetry::Bop {
                    discrete,
                    continuous,
                } => (discrete.clone(), continuous.clone()),
                Symmetry::Continuous { axis, offset_m } => (
                    Vec::new(),
                    vec![ContinuousSymmetry {
                        axis: [axis.x, axis.y, axis.z],
                        offset: [mm(offset_m.x), mm(offset_m.y), mm(offset_m.z)],
                    }],
                ),
            };
            let e = bb.extent();
            info.insert(
                i as u32 + 1,
                ModelInfo {
                    diameter: mm(d),
                    min_x: mm(bb.min.x),
                    min_y: mm(bb.min.y),
                    min_z: mm(bb.min.z),
                    size_x: mm(e.x),
                    size_y: mm(e.y),
                    size_z: mm(e.z),
                    symmetries_discrete,
                    symmetries_continuous,
                    symmetric: None,
                },
            );
        }
        Ok(info)
    }

    /// Renders frame `frame` of scene `scene`.
    pub fn render_frame(&self, scene: u32, frame: u32) -> Frame {
        let c = &self.config;
        let mut rng = StdRng::seed_from_u64(mix(mix(mix(c.seed) ^ scene as u64) ^ frame as u64));
        let k = c.intrinsics;
        let (w, h) = (c.width, c.height);
        // The presets place their objects first and then size the backdrop
        // behind them. `classic` draws its backdrop first (below), in the
        // order of the seed's draws that its existing datasets were made
        // with.
        if let Some((placed, backdrop)) =
            c.placement
                .place(self.target, &self.shapes, (w, h), &k, &mut rng)
        {
            let mut buffers = RenderBuffers::new(w, h);
            match backdrop {
                Backdrop::Behind(farthest) => background(&mut buffers, &k, farthest, &mut rng),
                Backdrop::Plane(plane) => background_plane(&mut buffers, &k, plane, &mut rng),
            }
            let light = random_light(&mut rng);
            return self.draw_frame(scene, frame, buffers, &light, &placed, &mut rng);
        }
        let mut buffers = RenderBuffers::new(w, h);
        background(&mut buffers, &k, c.distance_m.1, &mut rng);
        let light = random_light(&mut rng);
        let count = rng.random_range(c.min_objects_per_frame..=c.max_objects_per_frame);
        let mut placed: Vec<(usize, Pose)> = Vec::with_capacity(count);
        // Farthest first is not needed (z-buffer), but drawing order fixes ids.
        for _ in 0..count {
            let index = rng.random_range(0..self.objects.len());
            let z = rng.random_range(c.distance_m.0..=c.distance_m.1);
            let px = Point2::new(
                rng.random_range(0.2..0.8) * w as f64,
                rng.random_range(0.2..0.8) * h as f64,
            );
            let pose = Pose::new(random_rotation(&mut rng), k.back_project(&px, z).coords);
            placed.push((index, pose));
        }
        self.draw_frame(scene, frame, buffers, &light, &placed, &mut rng)
    }

    /// Renders the objects `placed` (index into [`Self::objects`], pose in
    /// the camera frame, metres) as frame `(scene, frame)`: the background,
    /// light and noise come from the seed as in [`Self::render_frame`], the
    /// objects do not. For scenes with set poses (tests, demonstrations).
    pub fn render_placed(&self, scene: u32, frame: u32, placed: &[(usize, Pose)]) -> Result<Frame> {
        self.check_placed(placed)?;
        let c = &self.config;
        let mut rng = StdRng::seed_from_u64(mix(mix(mix(c.seed) ^ scene as u64) ^ frame as u64));
        let mut buffers = RenderBuffers::new(c.width, c.height);
        background(&mut buffers, &c.intrinsics, c.distance_m.1, &mut rng);
        self.render_over(scene, frame, buffers, placed, &mut rng)
    }

    /// [`Self::render_placed`] in front of a backdrop plane `backdrop_m`
    /// metres (plus 0.3–0.8 m) along the optical axis, whose tilt and
    /// pattern come from the seed and `scene` alone: the frames of a scene
    /// share their backdrop, as a camera flying towards a wall sees it.
    /// Depth noise and holes still differ per frame. Backdrop pixels too far
    /// for the depth unit read as missing (0).
    pub fn render_placed_before(
        &self,
        scene: u32,
        frame: u32,
        placed: &[(usize, Pose)],
        backdrop_m: f64,
    ) -> Result<Frame> {
        self.check_placed(placed)?;
        if !(backdrop_m.is_finite() && backdrop_m >= raster::NEAR_PLANE_M * 4.0) {
            return Err(DatasetError::Config {
                field: "backdrop_m",
                reason: format!("{backdrop_m} must be finite and at least 0.2 m"),
            });
        }
        let c = &self.config;
        let mut buffers = RenderBuffers::new(c.width, c.height);
        let mut scene_rng = StdRng::seed_from_u64(mix(mix(c.seed) ^ scene as u64));
        background(&mut buffers, &c.intrinsics, backdrop_m, &mut scene_rng);
        let mut rng = StdRng::seed_from_u64(mix(mix(mix(c.seed) ^ scene as u64) ^ frame as u64));
        self.render_over(scene, frame, buffers, placed, &mut rng)
    }

    fn check_placed(&self, placed: &[(usize, Pose)]) -> Result<()> {
        match placed.iter().find(|(i, _)| *i >= self.objects.len()) {
            Some((index, _)) => Err(DatasetError::Config {
                field: "placed",
                reason: format!(
                    "object index {index} is out of range: {} objects",
                    self.objects.len()
                ),
            }),
            None => Ok(()),
        }
    }

    fn render_over(
        &self,
        scene: u32,
        frame: u32,
        buffers: RenderBuffers,
        placed: &[(usize, Pose)],
        rng: &mut StdRng,
    ) -> Result<Frame> {
        let light = Light {
            direction: Vector3::new(0.3, -0.3, -1.0).normalize(),
            ambient: 0.35,
        };
        Ok(self.draw_frame(scene, frame, buffers, &light, placed, rng))
    }

    fn draw_frame(
        &self,
        scene: u32,
        frame: u32,
        mut buffers: RenderBuffers,
        light: &Light,
        placed: &[(usize, Pose)],
        rng: &mut StdRng,
    ) -> Frame {
        let k = self.config.intrinsics;
        // Background pixels carry instance 0; objects draw over it.
        let background_depth = buffers.depth.clone();
        buffers.depth.iter_mut().for_each(|d| *d = f64::INFINITY);
        for (index, pose) in placed {
            draw(&mut buffers, &self.objects[*index], pose, &k, light);
        }
        for (i, d) in buffers.depth.iter_mut().enumerate() {
            if buffers.instance[i] == 0 {
                *d = background_depth[i];
            }
        }
        self.finish_frame(scene, frame, buffers, placed, rng)
    }

    fn finish_frame(
        &self,
        scene: u32,
        frame: u32,
        buffers: RenderBuffers,
        placed: &[(usize, Pose)],
        rng: &mut StdRng,
    ) -> Frame {
        let c = &self.config;
        let (w, h) = (c.width, c.height);
        let rgb = RgbImage::from_fn(w as u32, h as u32, |x, y| {
            let v = buffers.color[y as usize * w + x as usize];
            image::Rgb(v.map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8))
        });
        let units_per_m = 1000.0 / c.depth_scale_mm;
        let data: Vec<u16> = buffers
            .depth
            .iter()
            .map(|&z| {
                if c.depth_hole_fraction > 0.0 && rng.random::<f64>() < c.depth_hole_fraction {
                    return 0;
                }
                let noisy = if c.depth_noise_mm > 0.0 {
                    z + gaussian(rng) * c.depth_noise_mm * 1e-3
                } else {
                    z
                };
                let raw = (noisy * units_per_m).round();
                if raw.is_finite() && raw >= 1.0 && raw <= u16::MAX as f64 {
                    raw as u16
                } else {
                    0
                }
            })
            .collect();
        let mut instances = Vec::with_capacity(placed.len());
        for (g, (index, pose)) in placed.iter().enumerate() {
            let full = Mask {
                width: w,
                height: h,
                data: buffers.full[g].clone(),
            };
            let visib = Mask {
                width: w,
                height: h,
                data: buffers
                    .instance
                    .iter()
                    .map(|&v| v as usize == g + 1)
                    .collect(),
            };
            let info = GtInfo::from_masks(&full, &visib, &data);
            instances.push(Instance {
                obj_id: *index as u32 + 1,
                pose: *pose,
                mask: Some(full),
                mask_visib: Some(visib),
                info: Some(info),
            });
        }
        Frame {
            scene_id: scene,
            im_id: frame,
            rgb,
            depth: DepthImage {
                width: w,
                height: h,
                data,
            },
            // Validated in SynthConfig::validate.
            depth_scale: DepthScale {
                metres_per_unit: c.depth_scale_mm * 1e-3,
            },
            intrinsics: c.intrinsics,
            instances,
        }
    }

    /// Writes the whole dataset as BOP under `root`: models (mm) and
    /// `models_info.json`, then `split/SCENE/…` for every scene.
    pub fn write_bop(&self, root: &Path, split: &str) -> Result<SynthSummary> {
        check_split_name(split)?;
        if self.config.scenes == 0 || self.config.frames_per_scene == 0 {
            return Err(DatasetError::Config {
                field: "scenes",
                reason: format!(
                    "{} scenes of {} frames: at least one of each is needed",
                    self.config.scenes, self.config.frames_per_scene
                ),
            });
        }
        let writer = BopWriter::new(root);
        writer.write_models_info(&self.models_info()?)?;
        writer.write_catalog(&self.catalog())?;
        for (i, o) in self.objects.iter().enumerate() {
            let mm = Mesh {
                positions: o.mesh.positions.iter().map(|p| p * 1000.0).collect(),
                ..o.mesh.clone()
            };
            writer.write_model(i as u32 + 1, &mm)?;
        }
        // Scenes are independent (each frame depends only on the seed and
        // its indices), so they are rendered and written in parallel.
        let scenes: Vec<u32> = (0..self.config.scenes as u32).collect();
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .clamp(1, scenes.len().max(1));
        let writer = &writer;
        let parts: Vec<Result<SynthSummary>> = std::thread::scope(|scope| {
            let handles: Vec<_> = (0..threads)
                .map(|t| {
                    let mine: Vec<u32> = scenes.iter().copied().skip(t).step_by(threads).collect();
                    scope.spawn(move || -> Result<SynthSummary> {
                        let mut summary = SynthSummary::default();
                        for scene in mine {
                            let mut sw = writer.scene(split, scene);
                            for f in 0..self.config.frames_per_scene as u32 {
                                let frame = self.render_frame(scene, f);
                                summary.instances += frame.instances.len();
                                summary.frames += 1;
                                sw.add_frame(&frame)?;
                            }
                            sw.finish()?;
                            summary.scenes += 1;
                        }
                        Ok(summary)
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| h.join().unwrap_or_else(|p| std::panic::resume_unwind(p)))
                .collect()
        });
        let mut summary = SynthSummary::default();
        for p in parts {
            let p = p?;
            summary.scenes += p.scenes;
            summary.frames += p.frames;
            summary.instances += p.instances;
        }
        Ok(summary)
    }
}

/// What [`SyntheticGenerator::write_bop`] wrote.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SynthSummary {
    /// Scenes.
    pub scenes: usize,
    /// Frames.
    pub frames: usize,
    /// Object instances.
    pub instances: usize,
}

/// One split of a generated dataset: its name, scene count and seed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SplitSpec<'a> {
    /// Split name (`train`, `val`, `test`).
    pub name: &'a str,
    /// Scenes.
    pub scenes: usize,
    /// Seed: splits with different seeds share no scene.
    pub seed: u64,
}

/// Writes several splits of `base` (each with its own scene count and seed)
/// into one BOP dataset at `root`: the examples' train / validation / test
/// data. Returns each split's summary, in order.
pub fn write_splits(
    root: &Path,
    base: &SynthConfig,
    splits: &[SplitSpec<'_>],
) -> Result<Vec<SynthSummary>> {
    splits
        .iter()
        .map(|split| {
            let config = SynthConfig {
                scenes: split.scenes,
                seed: split.seed,
                ..base.clone()
            };
            SyntheticGenerator::new(config)?.write_bop(root, split.name)
        })
        .collect()
}
