//! PointNet-style per-point features and DenseFusion's dense-fusion block
//! (Wang et al., DenseFusion, CVPR 2019, <https://arxiv.org/abs/1901.04780>;
//! reference `lib/network.py`, `PoseNetFeat`, at
//! <https://github.com/j96w/DenseFusion/blob/cb3de3f/lib/network.py>).
//!
//! Geometry (points) and colour embeddings are embedded per point with 1×1
//! 1D convolutions, concatenated at two depths, lifted to a global feature
//! that is averaged over the points and repeated, and all three are
//! concatenated per point.
//!
//! **NOTE:** DenseFusion averages with `AvgPool1d(num_points)`, which ties
//! the network to one point count; here the global feature is a mean over
//! the point axis, so any number of points works (STYLE rule 5).
//! Field names follow the reference (`conv1`, `e_conv1`, …) so that its
//! weights map one to one.

use super::attention::PointCbam;
use crate::config::{ConfigError, ensure};
use crate::conv::{Conv1d, Conv1dConfig};
use burn::config::Config;
use burn::module::Module;
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};

/// Widths of DenseFusion's `PoseNetFeat`. \[PAPER\]/\[DF\] values as defaults.
#[derive(Config, Debug)]
pub struct DenseFusionFeatConfig {
    /// Point coordinate channels. \[DF\] 3.
    #[config(default = 3)]
    pub point_channels: usize,
    /// Colour-embedding channels per point. \[DF\] 32.
    #[config(default = 32)]
    pub emb_channels: usize,
    /// First per-point width (both streams). \[DF\] 64.
    #[config(default = 64)]
    pub width1: usize,
    /// Second per-point width (both streams). \[DF\] 128.
    #[config(default = 128)]
    pub width2: usize,
    /// Hidden width of the global branch. \[DF\] 512.
    #[config(default = 512)]
    pub global_hidden: usize,
    /// Global feature width. \[DF\] 1024.
    #[config(default = 1024)]
    pub global_width: usize,
}

impl DenseFusionFeatConfig {
    /// Channels of the fused output: `2·width1 + 2·width2 + global_width`
    /// (1408 with the defaults).
    pub fn out_channels(&self) -> usize {
        2 * self.width1 + 2 * self.width2 + self.global_width
    }

    /// # Errors
    /// On any zero width.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let widths = [
            self.point_channels,
            self.emb_channels,
            self.width1,
            self.width2,
            self.global_hidden,
            self.global_width,
        ];
        ensure(
            widths.iter().all(|&w| w > 0),
            "widths",
            "all widths must be positive",
        )?;
        Ok(())
    }

    /// Builds the block.
    pub fn init(&self, device: &Device) -> DenseFusionFeat {
        let [conv1, conv2, e_conv1, e_conv2, conv5, conv6] = self.layers(2 * self.width2, device);
        DenseFusionFeat {
            conv1,
            conv2,
            e_conv1,
            e_conv2,
            conv5,
            conv6,
        }
    }

    /// Channels entering the refiner's global branch: `2·width1 + 2·width2`
    /// (384 with the defaults; the refiner lifts both depths, not only the
    /// second).
    pub fn refiner_global_in(&self) -> usize {
        2 * self.width1 + 2 * self.width2
    }

    /// Builds the refiner's feature block (DenseFusion's
    /// `PoseRefineNetFeat`) with these widths.
    pub fn init_refiner(&self, device: &Device) -> DenseFusionRefineFeat {
        let [conv1, conv2, e_conv1, e_conv2, conv5, conv6] =
            self.layers(self.refiner_global_in(), device);
        DenseFusionRefineFeat {
            conv1,
            conv2,
            e_conv1,
            e_conv2,
            conv5,
            conv6,
        }
    }

    /// `conv1, conv2, e_conv1, e_conv2, conv5, conv6` with `global_in`
    /// channels into `conv5`.
    fn layers(&self, global_in: usize, device: &Device) -> [Conv1d; 6] {
        self.validate()
            .unwrap_or_else(|e| e.panic_in("DenseFusionFeat"));
        let c = |i, o| Conv1dConfig::new(i, o, 1).init(device);
        [
            c(self.point_channels, self.width1),
            c(self.width1, self.width2),
            c(self.emb_channels, self.width1),
            c(self.width1, self.width2),
            c(global_in, self.global_hidden),
            c(self.global_hidden, self.global_width),
        ]
    }
}

/// DenseFusion's per-point fusion network.
#[derive(Module, Debug)]
pub struct DenseFusionFeat {
    /// Geometry stream, first layer.
    pub conv1: Conv1d,
    /// Geometry stream, second layer.
    pub conv2: Conv1d,
    /// Colour stream, first layer.
    pub e_conv1: Conv1d,
    /// Colour stream, second layer.
    pub e_conv2: Conv1d,
    /// Global branch, first layer.
    pub conv5: Conv1d,
    /// Global branch, second layer.
    pub conv6: Conv1d,
}

/// Named outputs of [`DenseFusionFeat`].
#[derive(Debug, Clone)]
pub struct DenseFusionFeatOutput {
    /// Per-point fused features `[B, 2·w1 + 2·w2 + g, N]`: first-depth
    /// geometry and colour, second-depth geometry and colour, global.
    pub fused: Tensor<3>,
    /// The global feature before repetition, `[B, g]`.
    pub global: Tensor<2>,
}

impl DenseFusionFeat {
    /// # Shapes
    /// - points `[B, point_channels, N]`
    /// - emb `[B, emb_channels, N]`
    /// - output `fused [B, out_channels, N]`, `global [B, global_width]`
    pub fn forward(&self, points: Tensor<3>, emb: Tensor<3>) -> DenseFusionFeatOutput {
        self.forward_attended(points, emb, None)
    }

    /// [`Self::forward`] with `attention` applied to the first-depth
    /// geometry features (`relu(conv1(points))`, `[B, width1, N]`): the
    /// point-cloud features the three-stream pose network recalibrates with
    /// CBAM before they meet the colour features.
    pub fn forward_attended(
        &self,
        points: Tensor<3>,
        emb: Tensor<3>,
        attention: Option<&PointCbam>,
    ) -> DenseFusionFeatOutput {
        check_point_inputs("DenseFusionFeat", &points, &emb);
        let [b, _, n] = points.dims();
        let [pointfeat_1, pointfeat_2] = two_streams(
            [&self.conv1, &self.conv2],
            [&self.e_conv1, &self.e_conv2],
            points,
            emb,
            attention,
        );
        let g = relu(
            self.conv6
                .forward(relu(self.conv5.forward(pointfeat_2.clone()))),
        );
        let global = g.mean_dim(2); // [B, g, 1]
        let [_, gw, _] = global.dims();
        let repeated = global.clone().expand([b, gw, n]);
        DenseFusionFeatOutput {
            fused: Tensor::cat(vec![pointfeat_1, pointfeat_2, repeated], 1),
            global: global.reshape([b, gw]),
        }
    }
}

/// The geometry and colour streams of both DenseFusion feature networks:
/// two 1×1 layers each, concatenated per point after each depth.
/// Returns `[pointfeat_1 [B, 2·w1, N], pointfeat_2 [B, 2·w2, N]]`.
fn two_streams(
    geometry: [&Conv1d; 2],
    color: [&Conv1d; 2],
    points: Tensor<3>,
    emb: Tensor<3>,
    attention: Option<&PointCbam>,
) -> [Tensor<3>; 2] {
    let x = relu(geometry[0].forward(points));
    let x = match attention {
        Some(a) => a.forward(x),
        None => x,
    };
    let e = relu(color[0].forward(emb));
    let pointfeat_1 = Tensor::cat(vec![x.clone(), e.clone()], 1);
    let x = relu(geometry[1].forward(x));
    let e = relu(color[1].forward(e));
    [pointfeat_1, Tensor::cat(vec![x, e], 1)]
}

fn check_point_inputs(block: &str, points: &Tensor<3>, emb: &Tensor<3>) {
    let [b, _, n] = points.dims();
    assert_eq!(emb.dims()[0], b, "{block}: batch of points and emb differ");
    assert_eq!(
        emb.dims()[2],
        n,
        "{block}: point counts of points and emb differ"
    );
}

/// DenseFusion's refiner feature network (`PoseRefineNetFeat`, built by
/// [`DenseFusionFeatConfig::init_refiner`]): the two point streams of
/// [`DenseFusionFeat`], both depths lifted to one global vector (no
/// per-point output).
#[derive(Module, Debug)]
pub struct DenseFusionRefineFeat {
    /// Geometry stream, first layer.
    pub conv1: Conv1d,
    /// Geometry stream, second layer.
    pub conv2: Conv1d,
    /// Colour stream, first layer.
    pub e_conv1: Conv1d,
    /// Colour stream, second layer.
    pub e_conv2: Conv1d,
    /// Global branch, first layer.
    pub conv5: Conv1d,
    /// Global branch, second layer.
    pub conv6: Conv1d,
}

impl DenseFusionRefineFeat {
    /// **NOTE:** DenseFusion averages with `AvgPool1d(num_points)`; here it
    /// is a mean over the point axis (any point count).
    ///
    /// # Shapes
    /// - points `[B, point_channels, N]`, emb `[B, emb_channels, N]`
    /// - output `[B, global_width]`
    pub fn forward(&self, points: Tensor<3>, emb: Tensor<3>) -> Tensor<2> {
        check_point_inputs("DenseFusionRefineFeat", &points, &emb);
        let b = points.dims()[0];
        let [pointfeat_1, pointfeat_2] = two_streams(
            [&self.conv1, &self.conv2],
            [&self.e_conv1, &self.e_conv2],
            points,
            emb,
            None,
        );
        let x = Tensor::cat(vec![pointfeat_1, pointfeat_2], 1); // [B, 2·w1 + 2·w2, N]
        let g = relu(self.conv6.forward(relu(self.conv5.forward(x))));
        let gw = g.dims()[1];
        g.mean_dim(2).reshape([b, gw])
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::test_device;
    use burn::module::Param;
    use burn::tensor::{TensorData, Tolerance};

    fn fill(conv: &mut Conv1d, weight: f32, bias: f32) {
        let d = conv.weight.val().device();
        conv.weight = Param::from_tensor(Tensor::full(conv.weight.val().dims(), weight, &d));
        conv.bias = Some(Param::from_tensor(Tensor::full(
            [conv.weight.val().dims()[0]],
            bias,
            &d,
        )));
    }

    /// Tiny widths: w1 = 2, w2 = 2, hidden 4, global 2, emb 1.
    fn tiny() -> DenseFusionFeatConfig {
        DenseFusionFeatConfig::new()
            .with_emb_channels(1)
            .with_width1(2)
            .with_width2(2)
            .with_global_hidden(4)
            .with_global_width(2)
    }

    /// p1 = (1, 2, 3), p2 = (0, 0, 3) as `[1, 3, 2]`.
    fn two_points(d: &burn::tensor::Device) -> Tensor<3> {
        Tensor::<1>::from_floats([1.0, 0.0, 2.0, 0.0, 3.0, 3.0], d).reshape([1, 3, 2])
    }

    #[test]
    fn default_widths_give_densefusions_1408_channels() {
        let d = test_device();
        let cfg = DenseFusionFeatConfig::new();
        assert_eq!(cfg.out_channels(), 1408);
        let net = cfg.init(&d);
        // Any point count works (no AvgPool1d(num_points)).
        for n in [1, 37] {
            let out = net.forward(Tensor::zeros([2, 3, n], &d), Tensor::zeros([2, 32, n], &d));
            assert_eq!(out.fused.dims(), [2, 1408, n]);
            assert_eq!(out.global.dims(), [2, 1024]);
        }
    }

    #[test]
    fn constant_weights_give_the_hand_computed_features() {
        // Tiny widths: w1 = 2, w2 = 2, hidden 4, global 2, emb 1.
        // Points p1 = (1, 2, 3), p2 = (0, 0, 3); emb = 0 everywhere.
        // conv1 = 1/3, bias 0:     x1 = (2, 1)        e_conv1 = 0, bias 0.5: e1 = 0.5
        // conv2 = 1/2 (sum of 2):  x2 = x1            e_conv2 = 1/2:       e2 = 0.5
        // conv5 = 1/4 over [x2, x2, e2, e2]: (2·x2 + 1)/4 = (1.25, 0.75)
        // conv6 = 1/4 over 4 equal values: same, (1.25, 0.75); mean over points = 1.0.
        let d = test_device();
        let mut net = tiny().init(&d);
        fill(&mut net.conv1, 1.0 / 3.0, 0.0);
        fill(&mut net.e_conv1, 0.0, 0.5);
        fill(&mut net.conv2, 0.5, 0.0);
        fill(&mut net.e_conv2, 0.5, 0.0);
        fill(&mut net.conv5, 0.25, 0.0);
        fill(&mut net.conv6, 0.25, 0.0);
        let out = net.forward(two_points(&d), Tensor::zeros([1, 1, 2], &d));
        // Channels: x1 x1 e1 e1 | x2 x2 e2 e2 | g g ; columns p1, p2.
        let expected = [
            2.0, 1.0, 2.0, 1.0, 0.5, 0.5, 0.5, 0.5, 2.0, 1.0, 2.0, 1.0, 0.5, 0.5, 0.5, 0.5, 1.0,
            1.0, 1.0, 1.0,
        ];
        out.fused.into_data().assert_approx_eq::<f32>(
            &TensorData::new(expected.to_vec(), [1, 10, 2]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
        out.global.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![1.0f32, 1.0], [1, 2]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
    }

    #[test]
    fn refiner_features_lift_both_depths_to_one_vector() {
        let d = test_device();
        assert_eq!(DenseFusionFeatConfig::new().refiner_global_in(), 384);
        // Same tiny widths and weights as above, but conv5 (1/8) sees all 8
        // channels [x1 x1 e1 e1 x2 x2 e2 e2] of each point:
        // p1 = (2+2+0.5+0.5+2+2+0.5+0.5)/8 = 1.25, p2 = (1+1+0.5+0.5+1+1+0.5+0.5)/8 = 0.75;
        // conv6 (1/4 over 4 equal values) keeps them; the mean over the points is 1.0.
        let mut net = tiny().init_refiner(&d);
        fill(&mut net.conv1, 1.0 / 3.0, 0.0);
        fill(&mut net.e_conv1, 0.0, 0.5);
        fill(&mut net.conv2, 0.5, 0.0);
        fill(&mut net.e_conv2, 0.5, 0.0);
        fill(&mut net.conv5, 0.125, 0.0);
        fill(&mut net.conv6, 0.25, 0.0);
        let g = net.forward(two_points(&d), Tensor::zeros([1, 1, 2], &d));
        g.into_data().assert_approx_eq::<f32>(
            &TensorData::new(vec![1.0f32, 1.0], [1, 2]),
            Tolerance::rel_abs(1e-6, 1e-6),
        );
        // Any point count and batch.
        let net = DenseFusionFeatConfig::new().init_refiner(&d);
        let g = net.forward(
            Tensor::zeros([3, 3, 17], &d),
            Tensor::zeros([3, 32, 17], &d),
        );
        assert_eq!(g.dims(), [3, 1024]);
    }

    #[test]
    #[should_panic(expected = "DenseFusionFeat: all widths must be positive")]
    fn zero_width_panics() {
        DenseFusionFeatConfig::new()
            .with_width2(0)
            .init(&test_device());
    }

    #[test]
    #[should_panic(expected = "DenseFusionFeat: point counts of points and emb differ")]
    fn mismatched_point_counts_panic() {
        let d = test_device();
        let net = DenseFusionFeatConfig::new().init(&d);
        net.forward(Tensor::zeros([1, 3, 5], &d), Tensor::zeros([1, 32, 6], &d));
    }
}
