//! The training tasks of posekit's networks.
//!
//! | network | loop | why |
//! |---|---|---|
//! | RGB-D classifier ([`rgbd_classifier`]) | [`crate::Trainer`] | one supervised loss per batch |
//! | SSD300 detector ([`ssd`]) | [`crate::Trainer`] | one supervised loss per batch (multibox with hard negatives) |
//! | DenseFusion pose network ([`densefusion`]) | [`crate::Trainer`] with a [`crate::Stage`] | the learning-rate decay and the refiner phase start when the validation distance crosses DenseFusion's margins |
//! | multi-task VGG16 pose network ([`multitask_vgg`]) | [`crate::Trainer`] | one supervised loss per batch (weighted MSE + dice) |
//! | RGB-D segmentation U-Net ([`rgbd_unet`]) | [`crate::Trainer`] | one supervised loss per batch (pixel cross-entropy) |
//! | keypoint-voting network ([`keypoint_voting`]) | [`crate::Trainer`] reading [`crate::Stage::epochs_done`] | one supervised loss per batch whose voting weight λ₂ grows per epoch |
//! | centre-voting network ([`center_voting`]) | [`crate::Trainer`] | one supervised loss per batch (the shape-match term on the batch's instances) |
//! | three-stream segmentation ([`three_stream`], on [`rgbd_unet`]'s segmentation task) | [`crate::Trainer`] | one supervised loss per batch (pixel cross-entropy) |
//! | three-stream CBAM pose network ([`three_stream`], on [`densefusion`]'s task) | [`crate::Trainer`] with a [`crate::Stage`] | DenseFusion's schedule: margin decay and refiner phase |
pub mod center_voting;
pub mod densefusion;
pub mod keypoint_voting;
pub mod multitask_vgg;
pub mod rgbd_classifier;
pub mod rgbd_unet;
pub mod ssd;
pub mod three_stream;

/// A whole frame resampled to the network's input size with its visible
/// instances of the run's objects: the keypoint- and centre-voting tasks'
/// samples.
pub(crate) struct ResampledFrame<T> {
    /// Colour, depth, masks and intrinsics at the input size.
    pub crop: posekit_data::targets::Crop,
    /// Instance of every pixel (0 = none, `i + 1` = `kept[i]`).
    pub instance_map: Vec<u8>,
    /// The kept instances: class (1-based), visible pixels, and what
    /// `payload` made of them.
    pub kept: Vec<(u8, usize, T)>,
}

/// Resamples `frame` to `width × height` and keeps each instance of an
/// object of `class_ids` with a visible mask of at least `min_pixels`
/// pixels for which `payload(class index, instance, crop intrinsics)`
/// gives a value (at most 254, the instance map's range).
pub(crate) fn resample_frame<T>(
    frame: &posekit_data::bop::Frame,
    class_ids: &[u32],
    [width, height]: [usize; 2],
    min_pixels: usize,
    mut payload: impl FnMut(
        usize,
        &posekit_data::bop::Instance,
        &posekit_geometry::Intrinsics,
    ) -> Option<T>,
) -> crate::Result<ResampledFrame<T>> {
    let crop = posekit_data::targets::crop_frame(
        frame,
        [0.0, 0.0, frame.width() as f64, frame.height() as f64],
        width,
        height,
    )?;
    let mut instance_map = vec![0u8; width * height];
    let mut kept = Vec::new();
    for (inst, mask) in frame.instances.iter().zip(&crop.masks) {
        let Some(class) = class_ids.iter().position(|&o| o == inst.obj_id) else {
            continue;
        };
        let pixels = mask.count();
        if inst.mask_visib.is_none() || pixels < min_pixels {
            continue;
        }
        if kept.len() == 254 {
            break;
        }
        let Some(value) = payload(class, inst, &crop.intrinsics) else {
            continue;
        };
        let slot = kept.len() as u8 + 1;
        for (v, _) in instance_map.iter_mut().zip(&mask.data).filter(|p| *p.1) {
            *v = slot;
        }
        kept.push((class as u8 + 1, pixels, value));
    }
    Ok(ResampledFrame {
        crop,
        instance_map,
        kept,
    })
}

/// The class of every pixel of an instance map (0 = none, `i + 1` =
/// instance `i`, whose class is `classes[i]`).
pub(crate) fn instance_classes(instance_map: &[u8], classes: &[u8]) -> Vec<u8> {
    instance_map
        .iter()
        .map(|&v| match usize::from(v) {
            0 => 0,
            t => classes[t - 1],
        })
        .collect()
}
