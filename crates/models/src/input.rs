//! How frames become network inputs, where several networks share it.

use burn::tensor::{Device, Tensor, TensorData};
use posekit_data::DatasetError;
use posekit_data::bop::Frame;
use posekit_data::image_io::RgbImage;
use posekit_data::targets::resize_frame;
use posekit_geometry::Intrinsics;

/// ImageNet means of the colour input's normalisation (R, G, B).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// ImageNet standard deviations (R, G, B).
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Appends `image` to `out` as three ImageNet-normalised planes (R, G, B;
/// `[3, H, W]` row-major), the colour input of every RGB network here.
pub fn extend_imagenet_planes(out: &mut Vec<f32>, image: &RgbImage) {
    for c in 0..3 {
        out.extend(
            image
                .pixels()
                .map(|p| (p.0[c] as f32 / 255.0 - IMAGENET_MEAN[c]) / IMAGENET_STD[c]),
        );
    }
}

/// The whole of `frame` resampled to `width × height` as the RGB networks
/// train on it (colour bilinear, [`resize_frame`]) as a `[1, 3, H, W]`
/// ImageNet-normalised tensor, with the intrinsics of the resampled image
/// (poses estimated with them are in the frame's camera).
///
/// # Errors
/// When the frame cannot be resampled (a zero size).
pub fn frame_input(
    frame: &Frame,
    width: usize,
    height: usize,
    device: &Device,
) -> Result<(Tensor<4>, Intrinsics), DatasetError> {
    let crop = resize_frame(frame, width, height)?;
    let mut planes = Vec::with_capacity(3 * width * height);
    extend_imagenet_planes(&mut planes, &crop.rgb);
    let rgb = Tensor::<4>::from_data(TensorData::new(planes, [1, 3, height, width]), device);
    Ok((rgb, crop.intrinsics))
}
