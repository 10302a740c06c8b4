//! Image reading and writing with typed errors: 8-bit RGB, 16-bit depth,
//! 8-bit label maps and binary masks, as BOP and YCB-Video store them.

use std::path::Path;

use image::{DynamicImage, ImageBuffer, ImageFormat, Luma, Rgb};

use crate::error::{DatasetError, Result, read_bytes, write_atomic};

/// An 8-bit RGB image, row-major.
pub type RgbImage = ImageBuffer<Rgb<u8>, Vec<u8>>;

/// A 16-bit single-channel image (raw depth), row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DepthImage {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Raw values, row-major; 0 = missing.
    pub data: Vec<u16>,
}

/// A binary mask, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// `true` where the object is.
    pub data: Vec<bool>,
}

impl Mask {
    /// An empty mask.
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            data: vec![false; width * height],
        }
    }

    /// Number of set pixels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|v| **v).count()
    }

    /// The tight box `[x, y, w, h]` (BOP's convention, integer pixels), or
    /// `None` for an empty mask. Under posekit's pixel-centre convention the
    /// continuous box is `[x − ½, y − ½, x + w − ½, y + h − ½]`.
    pub fn bbox_xywh(&self) -> Option<[i64; 4]> {
        let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
        for (i, _) in self.data.iter().enumerate().filter(|(_, v)| **v) {
            let (x, y) = (i % self.width, i / self.width);
            x0 = x0.min(x);
            y0 = y0.min(y);
            x1 = x1.max(x);
            y1 = y1.max(y);
        }
        (x0 != usize::MAX).then(|| {
            [
                x0 as i64,
                y0 as i64,
                (x1 - x0 + 1) as i64,
                (y1 - y0 + 1) as i64,
            ]
        })
    }
}

/// Checks that the image read from `path` (`what`, of `size`) has the
/// frame's size, given by its colour image; names both sizes otherwise.
pub(crate) fn check_frame_size(
    path: &Path,
    what: &str,
    size: (usize, usize),
    colour: (usize, usize),
) -> Result<()> {
    if size == colour {
        return Ok(());
    }
    Err(DatasetError::format(
        path,
        format!(
            "{what} is {}×{}, the colour image is {}×{}",
            size.0, size.1, colour.0, colour.1
        ),
    ))
}

fn decode(path: &Path) -> Result<DynamicImage> {
    let bytes = read_bytes(path)?;
    let format = ImageFormat::from_path(path)
        .or_else(|_| image::guess_format(&bytes))
        .map_err(|e| DatasetError::format(path, format!("unknown image format: {e}")))?;
    image::load_from_memory_with_format(&bytes, format)
        .map_err(|e| DatasetError::format(path, format!("cannot decode image: {e}")))
}

/// The extensions of the image files datasets use (PNG, JPEG, TIFF), in
/// lower case.
pub const IMAGE_EXTENSIONS: [&str; 5] = ["png", "jpg", "jpeg", "tif", "tiff"];

/// Whether `path` names an image by its extension, in either case.
pub fn is_image_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_lowercase().as_str()))
}

/// The image `stem` in `dir` with one of [`IMAGE_EXTENSIONS`], in lower or
/// upper case, if there is one.
pub fn find_image(dir: &Path, stem: &str) -> Option<std::path::PathBuf> {
    IMAGE_EXTENSIONS
        .iter()
        .flat_map(|ext| [ext.to_string(), ext.to_uppercase()])
        .map(|ext| dir.join(format!("{stem}.{ext}")))
        .find(|p| p.is_file())
}

/// Reads an 8-bit colour image (grey or RGBA are converted to RGB).
pub fn read_rgb(path: &Path) -> Result<RgbImage> {
    let img = decode(path)?;
    match img.color() {
        image::ColorType::Rgb8
        | image::ColorType::Rgba8
        | image::ColorType::L8
        | image::ColorType::La8 => Ok(img.to_rgb8()),
        other => Err(DatasetError::format(
            path,
            format!("expected an 8-bit colour image, got {other:?}"),
        )),
    }
}

/// Reads a 16-bit depth image. An 8-bit image is an error: it cannot hold
/// millimetre or 0.1 mm depth and usually means a wrong file was given.
pub fn read_depth(path: &Path) -> Result<DepthImage> {
    let img = decode(path)?;
    match img {
        DynamicImage::ImageLuma16(buf) => {
            let (w, h) = buf.dimensions();
            Ok(DepthImage {
                width: w as usize,
                height: h as usize,
                data: buf.into_raw(),
            })
        }
        other => Err(DatasetError::format(
            path,
            format!(
                "expected a 16-bit single-channel depth image, got {:?}",
                other.color()
            ),
        )),
    }
}

/// Reads an 8-bit single-channel image (a label map); returns
/// `(width, height, values)`.
pub fn read_labels(path: &Path) -> Result<(usize, usize, Vec<u8>)> {
    match decode(path)? {
        DynamicImage::ImageLuma8(buf) => {
            let (w, h) = buf.dimensions();
            Ok((w as usize, h as usize, buf.into_raw()))
        }
        other => Err(DatasetError::format(
            path,
            format!(
                "expected an 8-bit single-channel label image, got {:?}",
                other.color()
            ),
        )),
    }
}

/// Reads a mask image (8-bit, non-zero = set).
pub fn read_mask(path: &Path) -> Result<Mask> {
    let (width, height, v) = read_labels(path)?;
    Ok(Mask {
        width,
        height,
        data: v.into_iter().map(|x| x > 0).collect(),
    })
}

fn encode_png<P: image::Pixel<Subpixel = S> + image::PixelWithColorType, S: image::Primitive>(
    buf: &ImageBuffer<P, Vec<S>>,
    path: &Path,
) -> Result<()>
where
    [S]: image::EncodableLayout,
{
    let mut bytes = std::io::Cursor::new(Vec::new());
    buf.write_to(&mut bytes, ImageFormat::Png)
        .map_err(|e| DatasetError::format(path, format!("cannot encode PNG: {e}")))?;
    write_atomic(path, bytes.get_ref())
}

/// Writes an RGB image as PNG.
pub fn write_rgb(img: &RgbImage, path: &Path) -> Result<()> {
    encode_png(img, path)
}

/// Writes a 16-bit depth PNG.
pub fn write_depth(depth: &DepthImage, path: &Path) -> Result<()> {
    let buf: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(depth.width as u32, depth.height as u32, depth.data.clone())
            .ok_or_else(|| {
                DatasetError::format(path, "depth buffer size does not match width × height")
            })?;
    encode_png(&buf, path)
}

/// Writes a label map (`width × height` values, row-major) as an 8-bit
/// single-channel PNG, the inverse of [`read_labels`].
pub fn write_labels(width: usize, height: usize, labels: &[u8], path: &Path) -> Result<()> {
    let buf: ImageBuffer<Luma<u8>, Vec<u8>> =
        ImageBuffer::from_raw(width as u32, height as u32, labels.to_vec()).ok_or_else(|| {
            DatasetError::format(path, "label buffer size does not match width × height")
        })?;
    encode_png(&buf, path)
}

/// Writes a mask as an 8-bit PNG (255 = set), BOP's convention.
pub fn write_mask(mask: &Mask, path: &Path) -> Result<()> {
    let buf: ImageBuffer<Luma<u8>, Vec<u8>> = ImageBuffer::from_raw(
        mask.width as u32,
        mask.height as u32,
        mask.data.iter().map(|&b| if b { 255 } else { 0 }).collect(),
    )
    .ok_or_else(|| DatasetError::format(path, "mask size does not match width × height"))?;
    encode_png(&buf, path)
}
