//! What the estimator's and the refiner's per-class heads share.

use burn::tensor::{Int, Tensor};

/// Outputs of the quaternion, translation and confidence heads per class.
pub(super) const HEAD_OUTPUTS: [usize; 3] = [4, 3, 1];

/// Picks class `obj[b]`'s `per` channels from `[B, per·K, N]`: `[B, per, N]`.
pub(super) fn class_slice(x: Tensor<3>, obj: &Tensor<1, Int>, per: usize) -> Tensor<3> {
    let [b, pk, n] = x.dims();
    let k = pk / per;
    let idx = obj.clone().reshape([b, 1, 1, 1]).expand([b, 1, per, n]);
    x.reshape([b, k, per, n])
        .gather(1, idx)
        .reshape([b, per, n])
}

/// Checks the object indices' batch size.
pub(super) fn check_objects(net: &str, obj: &Tensor<1, Int>, b: usize) {
    assert_eq!(
        obj.dims()[0],
        b,
        "{net}: one object index per sample is needed"
    );
}
