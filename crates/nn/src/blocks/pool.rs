//! Max pooling that remembers where each maximum came from, and the
//! matching max-unpooling of SegNet decoders (Badrinarayanan et al., TPAMI
//! 2017, <https://arxiv.org/abs/1511.00561>; PyTorch `MaxPool2d(…,
//! return_indices=True)` / `MaxUnpool2d`).
//!
//! Indices are positions in the flattened `H × W` plane of each channel of
//! the pooled input, as in PyTorch.

use burn::tensor::module::max_pool2d_with_indices;
use burn::tensor::ops::MaxPoolOptions;
use burn::tensor::{IndexingUpdateOp, Int, Tensor};

/// The output of [`max_pool2d_indexed`].
#[derive(Debug, Clone)]
pub struct PooledWithIndices {
    /// Pooled values `[B, C, H', W']`.
    pub output: Tensor<4>,
    /// Flat `H × W` position of each maximum `[B, C, H', W']`.
    pub indices: Tensor<4, Int>,
    /// Spatial size of the pooled input, for unpooling.
    pub input_size: [usize; 2],
}

/// `kernel × kernel` max pooling with stride `stride` (SegNet: 2, 2), no
/// padding, keeping the argmax positions.
///
/// # Shapes
/// - input `[B, C, H, W]`
/// - output `[B, C, ⌊(H − k)/s⌋ + 1, ⌊(W − k)/s⌋ + 1]`
pub fn max_pool2d_indexed(x: Tensor<4>, kernel: usize, stride: usize) -> PooledWithIndices {
    let [_, _, h, w] = x.dims();
    let (output, indices) = max_pool2d_with_indices(
        x,
        MaxPoolOptions::new([kernel, kernel]).with_stride([stride, stride]),
    );
    PooledWithIndices {
        output,
        indices,
        input_size: [h, w],
    }
}

/// Max-unpooling: places each value of `x` at its recorded position in a
/// zero map of `output_size` (duplicate positions keep one value, as in
/// PyTorch).
///
/// # Shapes
/// - x, indices `[B, C, H', W']`
/// - output `[B, C, H, W]` with `[H, W] = output_size`
pub fn max_unpool2d(x: Tensor<4>, indices: Tensor<4, Int>, output_size: [usize; 2]) -> Tensor<4> {
    let [b, c, ph, pw] = x.dims();
    assert_eq!(
        indices.dims(),
        [b, c, ph, pw],
        "max_unpool2d: indices must have the shape of x"
    );
    let [h, w] = output_size;
    let flat = Tensor::<3>::zeros([b, c, h * w], &x.device());
    flat.scatter(
        2,
        indices.reshape([b, c, ph * pw]),
        x.reshape([b, c, ph * pw]),
        IndexingUpdateOp::Assign,
    )
    .reshape([b, c, h, w])
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::test_device;
    use burn::tensor::TensorData;

    #[test]
    fn pool_then_unpool_puts_maxima_back_in_place() {
        // 4 × 4 plane; the maximum of each 2 × 2 window:
        //  1  2 |  0  5        window (0,0): 7 at (1,0) → flat 4
        //  7  3 |  6  1        window (0,1): 6 at (1,2) → flat 6
        //  ----------          window (1,0): 9 at (3,1) → flat 13
        //  0  1 |  8  2        window (1,1): 8 at (2,2) → flat 10
        //  4  9 |  3  3
        let d = test_device();
        let x = Tensor::<1>::from_floats(
            [
                1.0, 2.0, 0.0, 5.0, 7.0, 3.0, 6.0, 1.0, 0.0, 1.0, 8.0, 2.0, 4.0, 9.0, 3.0, 3.0,
            ],
            &d,
        )
        .reshape([1, 1, 4, 4]);
        let p = max_pool2d_indexed(x, 2, 2);
        assert_eq!(
            p.output.clone().into_data(),
            TensorData::new(vec![7.0f32, 6.0, 9.0, 8.0], [1, 1, 2, 2])
        );
        assert_eq!(
            p.indices.clone().into_data().convert::<i64>(),
            TensorData::new(vec![4i64, 6, 13, 10], [1, 1, 2, 2])
        );
        let u = max_unpool2d(p.output, p.indices, p.input_size);
        let expected = [
            0.0f32, 0.0, 0.0, 0.0, 7.0, 0.0, 6.0, 0.0, 0.0, 0.0, 8.0, 0.0, 0.0, 9.0, 0.0, 0.0,
        ];
        assert_eq!(
            u.into_data(),
            TensorData::new(expected.to_vec(), [1, 1, 4, 4])
        );
    }

    #[test]
    fn odd_sizes_and_channels() {
        let d = test_device();
        let p = max_pool2d_indexed(Tensor::ones([2, 3, 7, 5], &d), 2, 2);
        assert_eq!(p.output.dims(), [2, 3, 3, 2]);
        assert_eq!(
            max_unpool2d(p.output, p.indices, p.input_size).dims(),
            [2, 3, 7, 5]
        );
    }
}
