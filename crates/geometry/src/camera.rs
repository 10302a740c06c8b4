//! Pinhole camera intrinsics: projection, back-projection, depth images to
//! point clouds, and how `K` changes when an image is cropped, resized or
//! padded.
//!
//! Pixel convention (docs/conventions.md): `x` is the column, `y` the row,
//! and integer coordinates are pixel *centres* (pixel `(u, v)` covers
//! `[u − ½, u + ½) × [v − ½, v + ½)`), the convention of OpenCV and of the
//! YCB-Video, LINEMOD and BOP intrinsics.

use nalgebra::{Matrix3, Point2, Point3};
use serde::{Deserialize, Serialize};

use crate::error::{GeometryError, Result, check_positive};

/// Smallest camera-frame depth, in metres, that [`Intrinsics::project`] accepts.
pub const MIN_PROJECTION_DEPTH_M: f64 = 1e-9;

/// Pinhole intrinsics `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`, pixels.
///
/// Deserialisation validates like [`Intrinsics::with_skew`]; code that
/// fills the public fields directly should call [`Intrinsics::validate`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "RawIntrinsics")]
pub struct Intrinsics {
    /// Focal length along x (columns), pixels.
    pub fx: f64,
    /// Focal length along y (rows), pixels.
    pub fy: f64,
    /// Principal point, column, pixels.
    pub cx: f64,
    /// Principal point, row, pixels.
    pub cy: f64,
    /// Axis skew (`K[0][1]`); zero for every common dataset.
    pub skew: f64,
}

/// The unvalidated serde form of [`Intrinsics`].
#[derive(Deserialize)]
struct RawIntrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    #[serde(default)]
    skew: f64,
}

impl TryFrom<RawIntrinsics> for Intrinsics {
    type Error = GeometryError;

    fn try_from(r: RawIntrinsics) -> Result<Self> {
        Intrinsics::with_skew(r.fx, r.fy, r.cx, r.cy, r.skew)
    }
}

impl Intrinsics {
    /// Checks the invariants of [`Intrinsics::with_skew`].
    pub fn validate(&self) -> Result<()> {
        Self::with_skew(self.fx, self.fy, self.cx, self.cy, self.skew).map(|_| ())
    }

    /// Intrinsics without skew. Focal lengths must be finite and positive,
    /// the principal point finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64) -> Result<Self> {
        Self::with_skew(fx, fy, cx, cy, 0.0)
    }

    /// Intrinsics with an explicit skew term.
    pub fn with_skew(fx: f64, fy: f64, cx: f64, cy: f64, skew: f64) -> Result<Self> {
        check_positive("fx", fx)?;
        check_positive("fy", fy)?;
        for (name, v) in [("cx", cx), ("cy", cy), ("skew", skew)] {
            if !v.is_finite() {
                return Err(GeometryError::InvalidParameter {
                    name,
                    reason: format!("must be finite, got {v}"),
                });
            }
        }
        Ok(Self {
            fx,
            fy,
            cx,
            cy,
            skew,
        })
    }

    /// Reads a 3×3 camera matrix; its last row must be `[0, 0, 1]` and
    /// `K[1][0]` must be zero.
    pub fn from_matrix(k: &Matrix3<f64>) -> Result<Self> {
        let tail = [k[(1, 0)], k[(2, 0)], k[(2, 1)], k[(2, 2)] - 1.0];
        if tail.iter().any(|v| !v.is_finite() || v.abs() > 1e-9) {
            return Err(GeometryError::InvalidParameter {
                name: "camera matrix",
                reason: format!("expected [[fx, s, cx], [0, fy, cy], [0, 0, 1]], got {k}"),
            });
        }
        Self::with_skew(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], k[(0, 1)])
    }

    /// The 3×3 camera matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0,
        )
    }

    /// Projects a camera-frame point (metres) to pixels, with the
    /// perspective division. Points with depth ≤ [`MIN_PROJECTION_DEPTH_M`]
    /// are an error.
    pub fn project(&self, point: &Point3<f64>) -> Result<Point2<f64>> {
        if point.z.is_nan() || point.z <= MIN_PROJECTION_DEPTH_M {
            return Err(GeometryError::BehindCamera {
                what: "project",
                index: 0,
                depth: point.z,
            });
        }
        Ok(self.project_unchecked(point))
    }

    /// Projection without the depth check; the caller guarantees `z > 0`.
    #[inline]
    pub fn project_unchecked(&self, point: &Point3<f64>) -> Point2<f64> {
        let x = point.x / point.z;
        let y = point.y / point.z;
        Point2::new(self.fx * x + self.skew * y + self.cx, self.fy * y + self.cy)
    }

    /// Projects many points; fails on the first one not in front of the camera.
    pub fn project_points(&self, points: &[Point3<f64>]) -> Result<Vec<Point2<f64>>> {
        points
            .iter()
            .enumerate()
            .map(|(index, p)| {
                self.project(p).map_err(|_| GeometryError::BehindCamera {
                    what: "project_points",
                    index,
                    depth: p.z,
                })
            })
            .collect()
    }

    /// Normalised image coordinates `(X/Z, Y/Z)` of a pixel (`K⁻¹·[u, v, 1]`).
    #[inline]
    pub fn normalize(&self, pixel: &Point2<f64>) -> Point2<f64> {
        let y = (pixel.y - self.cy) / self.fy;
        let x = (pixel.x - self.cx - self.skew * y) / self.fx;
        Point2::new(x, y)
    }

    /// The camera-frame point at `depth_m` (its z coordinate) along the ray
    /// through `pixel`.
    #[inline]
    pub fn back_project(&self, pixel: &Point2<f64>, depth_m: f64) -> Point3<f64> {
        let n = self.normalize(pixel);
        Point3::new(n.x * depth_m, n.y * depth_m, depth_m)
    }

    /// Intrinsics of the sub-image whose top-left pixel is `(x0, y0)` of this one.
    pub fn cropped(&self, x0: f64, y0: f64) -> Self {
        Self {
            cx: self.cx - x0,
            cy: self.cy - y0,
            ..*self
        }
    }

    /// Intrinsics after zero-padding `left` columns and `top` rows.
    pub fn padded(&self, left: f64, top: f64) -> Self {
        self.cropped(-left, -top)
    }

    /// Intrinsics after resizing the image by `scale_x` (new width / old
    /// width) and `scale_y`. With pixel centres at integer coordinates a
    /// continuous position `u` maps to `(u + ½)·s − ½`, hence
    /// `cx' = (cx + ½)·sx − ½` and `fx' = fx·sx`.
    pub fn resized(&self, scale_x: f64, scale_y: f64) -> Result<Self> {
        check_positive("scale_x", scale_x)?;
        check_positive("scale_y", scale_y)?;
        Ok(Self {
            fx: self.fx * scale_x,
            fy: self.fy * scale_y,
            cx: (self.cx + 0.5) * scale_x - 0.5,
            cy: (self.cy + 0.5) * scale_y - 0.5,
            skew: self.skew * scale_x,
        })
    }

    /// Intrinsics of the crop `[x0, y0, x0 + width, y0 + height)` resized to
    /// `out_width × out_height`, the usual crop-and-resize of a detector box.
    pub fn crop_and_resize(
        &self,
        x0: f64,
        y0: f64,
        width: f64,
        height: f64,
        out_width: f64,
        out_height: f64,
    ) -> Result<Self> {
        check_positive("crop width", width)?;
        check_positive("crop height", height)?;
        self.cropped(x0, y0)
            .resized(out_width / width, out_height / height)
    }

    /// Whether the principal point lies inside a `width × height` image.
    pub fn principal_point_inside(&self, width: usize, height: usize) -> bool {
        (-0.5..width as f64 - 0.5).contains(&self.cx)
            && (-0.5..height as f64 - 0.5).contains(&self.cy)
    }
}

/// How raw depth values convert to metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct DepthScale {
    /// Metres per raw unit.
    pub metres_per_unit: f64,
}

impl DepthScale {
    /// From metres per raw unit.
    pub fn new(metres_per_unit: f64) -> Result<Self> {
        check_positive("depth scale", metres_per_unit)?;
        Ok(Self { metres_per_unit })
    }

    /// YCB-Video / PoseCNN `factor_depth`: `depth_m = raw / factor_depth`
    /// (10000 for YCB-Video).
    pub fn from_factor_depth(factor_depth: f64) -> Result<Self> {
        check_positive("factor_depth", factor_depth)?;
        Self::new(1.0 / factor_depth)
    }

    /// BOP `depth_scale`: `depth_mm = raw · depth_scale`.
    pub fn from_bop_depth_scale(depth_scale_mm: f64) -> Result<Self> {
        check_positive("depth_scale", depth_scale_mm)?;
        Self::new(depth_scale_mm * 1e-3)
    }
}

/// A point cloud back-projected from a depth image, with the pixel each
/// point came from.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct DepthCloud {
    /// Camera-frame points, metres.
    pub points: Vec<Point3<f64>>,
    /// `(column, row)` of each point's pixel.
    pub pixels: Vec<(usize, usize)>,
}

/// Back-projects a row-major depth image.
///
/// Pixels with zero, negative or non-finite depth are dropped, and so are
/// pixels where `mask` is false. `depth` and `mask` must hold
/// `width · height` values.
pub fn depth_to_cloud<T: Copy + Into<f64>>(
    depth: &[T],
    width: usize,
    height: usize,
    scale: DepthScale,
    intrinsics: &Intrinsics,
    mask: Option<&[bool]>,
) -> Result<DepthCloud> {
    let expected = width
        .checked_mul(height)
        .ok_or(GeometryError::InvalidParameter {
            name: "depth image size",
            reason: format!("{width} × {height} overflows"),
        })?;
    if depth.len() != expected {
        return Err(GeometryError::LengthMismatch {
            what: "depth image (values vs width·height)",
            left: depth.len(),
            right: expected,
        });
    }
    if let Some(mask) = mask
        && mask.len() != expected
    {
        return Err(GeometryError::LengthMismatch {
            what: "mask vs depth image",
            left: mask.len(),
            right: expected,
        });
    }
    let mut cloud = DepthCloud::default();
    for row in 0..height {
        for col in 0..width {
            let i = row * width + col;
            if mask.is_some_and(|m| !m[i]) {
                continue;
            }
            let z = depth[i].into() * scale.metres_per_unit;
            if !z.is_finite() || z <= 0.0 {
                continue;
            }
            cloud
                .points
                .push(intrinsics.back_project(&Point2::new(col as f64, row as f64), z));
            cloud.pixels.push((col, row));
        }
    }
    Ok(cloud)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ycb_k() -> Intrinsics {
        // YCB-Video camera 1 (intrinsic_matrix of the meta files).
        Intrinsics::new(1066.778, 1067.487, 312.9869, 241.3109).unwrap()
    }

    #[test]
    fn project_back_project_round_trip() {
        let k = Intrinsics::with_skew(600.0, 610.0, 320.0, 240.0, 1.5).unwrap();
        let p = Point3::new(0.05, -0.1, 0.8);
        let px = k.project(&p).unwrap();
        // u = 600·0.0625 + 1.5·(−0.125) + 320 = 357.3125; v = 610·(−0.125) + 240 = 163.75
        assert!((px.x - 357.3125).abs() < 1e-12 && (px.y - 163.75).abs() < 1e-12);
        assert!((k.back_project(&px, 0.8) - p).norm() < 1e-15);
    }

    #[test]
    fn projection_behind_the_camera_is_an_error() {
        let k = ycb_k();
        assert!(matches!(
            k.project(&Point3::new(0.0, 0.0, -1.0)),
            Err(GeometryError::BehindCamera { .. })
        ));
        assert!(k.project(&Point3::new(0.0, 0.0, f64::NAN)).is_err());
    }

    #[test]
    fn invalid_intrinsics_are_rejected() {
        assert!(Intrinsics::new(0.0, 1.0, 0.0, 0.0).is_err());
        assert!(Intrinsics::new(1.0, f64::NAN, 0.0, 0.0).is_err());
        let bad = Matrix3::new(500.0, 0.0, 320.0, 0.0, 500.0, 240.0, 0.0, 0.0, 2.0);
        assert!(Intrinsics::from_matrix(&bad).is_err());
        let k = ycb_k();
        assert_eq!(Intrinsics::from_matrix(&k.matrix()).unwrap(), k);
    }

    #[test]
    fn crop_resize_pad_keep_projections_consistent() {
        let k = ycb_k();
        let p = Point3::new(0.03, 0.02, 0.9);
        let px = k.project(&p).unwrap();
        // Crop at (100, 50): the same point lands 100 columns, 50 rows earlier.
        let c = k.cropped(100.0, 50.0).project(&p).unwrap();
        assert!((c.x - (px.x - 100.0)).abs() < 1e-12 && (c.y - (px.y - 50.0)).abs() < 1e-12);
        // Resize ×0.5: pixel centre u maps to (u + 0.5)·0.5 − 0.5.
        let r = k.resized(0.5, 0.5).unwrap().project(&p).unwrap();
        assert!((r.x - ((px.x + 0.5) * 0.5 - 0.5)).abs() < 1e-12);
        // Pad 10 left, 20 top.
        let q = k.padded(10.0, 20.0).project(&p).unwrap();
        assert!((q.x - (px.x + 10.0)).abs() < 1e-12 && (q.y - (px.y + 20.0)).abs() < 1e-12);
        // Crop 200×100 at (250, 180), resize to 128×64.
        let cr = k
            .crop_and_resize(250.0, 180.0, 200.0, 100.0, 128.0, 64.0)
            .unwrap()
            .project(&p)
            .unwrap();
        assert!((cr.x - ((px.x - 250.0 + 0.5) * 0.64 - 0.5)).abs() < 1e-12);
        assert!((cr.y - ((px.y - 180.0 + 0.5) * 0.64 - 0.5)).abs() < 1e-12);
    }

    #[test]
    fn depth_to_cloud_drops_zero_nan_and_masked_pixels() {
        let k = Intrinsics::new(2.0, 2.0, 1.0, 0.5).unwrap();
        // 3 × 2 image, YCB factor 10000 → 5000 raw = 0.5 m.
        let depth: [u16; 6] = [5000, 0, 10000, 5000, 5000, 5000];
        let mask = [true, true, true, true, false, true];
        let scale = DepthScale::from_factor_depth(10000.0).unwrap();
        let cloud = depth_to_cloud(&depth, 3, 2, scale, &k, Some(&mask)).unwrap();
        assert_eq!(cloud.pixels, vec![(0, 0), (2, 0), (0, 1), (2, 1)]);
        // pixel (2, 0) at 1.0 m: x = (2 − 1)/2 · 1 = 0.5, y = (0 − 0.5)/2 · 1 = −0.25
        assert!((cloud.points[1] - Point3::new(0.5, -0.25, 1.0)).norm() < 1e-15);
        let float_depth = [f32::NAN, 0.5, -1.0, 0.25];
        let c =
            depth_to_cloud(&float_depth, 2, 2, DepthScale::new(1.0).unwrap(), &k, None).unwrap();
        assert_eq!(c.pixels, vec![(1, 0), (1, 1)]);
        assert!(depth_to_cloud(&depth, 4, 2, scale, &k, None).is_err());
        assert!(depth_to_cloud(&depth, 3, 2, scale, &k, Some(&mask[..5])).is_err());
    }

    #[test]
    fn deserialisation_validates() {
        let k: Intrinsics =
            serde_json::from_str(r#"{"fx": 500, "fy": 501, "cx": 320, "cy": 240}"#).unwrap();
        assert_eq!(k, Intrinsics::new(500.0, 501.0, 320.0, 240.0).unwrap());
        let bad =
            serde_json::from_str::<Intrinsics>(r#"{"fx": -500, "fy": 501, "cx": 320, "cy": 240}"#);
        assert!(bad.unwrap_err().to_string().contains("fx"));
        let round: Intrinsics = serde_json::from_str(&serde_json::to_string(&k).unwrap()).unwrap();
        assert_eq!(round, k);
    }

    #[test]
    fn depth_scales_of_ycb_and_bop_agree() {
        // YCB factor_depth 10000 ↔ BOP depth_scale 0.1 mm per unit.
        let a = DepthScale::from_factor_depth(10000.0).unwrap();
        let b = DepthScale::from_bop_depth_scale(0.1).unwrap();
        assert!((a.metres_per_unit - b.metres_per_unit).abs() < 1e-18);
    }
}
