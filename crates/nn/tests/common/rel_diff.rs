//! The comparison the kernel tests share.

use burn::tensor::TensorData;

/// Largest |a − b| over the largest |b|.
pub fn rel_diff(a: TensorData, b: TensorData) -> f32 {
    let a = a.try_to_vec::<f32>().unwrap();
    let b = b.try_to_vec::<f32>().unwrap();
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    a.iter()
        .zip(&b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()))
        / scale
}
