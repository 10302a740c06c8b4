//! Backend parity: the same modules with the same weights on `flex`,
//! `ndarray` and `wgpu`, forward and backward (input and parameter
//! gradients), including the losses.
//!
//! The wgpu part needs a Vulkan/Metal/DX12 adapter (lavapipe, Mesa's
//! software Vulkan, in CI: `apt-get install -y mesa-vulkan-drivers`). With
//! `POSEKIT_REQUIRE_WGPU=1` (set by `.ci/run`) a missing adapter fails the
//! test; without it the wgpu part is skipped with a loud message.
//!
//! ndarray is deprecated upstream but still a supported backend here.
#![allow(deprecated)]

use burn::module::Module;
use burn::tensor::{Device, DeviceKind, Distribution, Tensor, TensorData};
use posekit_nn::backbones::{ResNetConfig, ResNetDepth};
use posekit_nn::blocks::{
    CbamConfig, ConvNormAct, ConvNormActConfig, DecoderStage, DecoderStageConfig, MbConv,
    MbConvConfig, ResizeMode, Upsampling, resize,
};
use posekit_nn::losses::{soft_dice_loss, voting_loss};

/// A small net touching the kinds of ops the networks use: strided and
/// depthwise convolutions, batch norm (training statistics on autodiff),
/// attention, squeeze-excitation, a transposed convolution, bilinear
/// resizing, concatenation, and two losses.
#[derive(Module, Debug)]
struct Probe {
    down: ConvNormAct,
    cbam: posekit_nn::blocks::Cbam,
    mb: MbConv,
    up: DecoderStage,
}

impl Probe {
    fn new(device: &Device) -> Self {
        Probe {
            down: ConvNormActConfig::new(3, 8).with_stride(2).init(device),
            cbam: CbamConfig::new(8).with_reduction(4).init(device),
            mb: MbConvConfig::new(8, 8)
                .with_expand_ratio(2)
                .with_kernel_size(5)
                .init(device),
            up: DecoderStageConfig::new(8, 3, 4)
                .with_upsampling(Upsampling::Transposed { kernel: 4 })
                .with_convs(1)
                .init(device),
        }
    }

    fn loss(&self, x: Tensor<4>) -> (Tensor<4>, Tensor<1>) {
        let device = x.device();
        let h = self
            .mb
            .forward(self.cbam.forward(self.down.forward(x.clone())));
        // Nearest resizing (BiFPN, cross-layer gates) round trip.
        let [_, _, hh, ww] = h.dims();
        let h = resize(
            resize(h, [hh + 3, ww + 2], ResizeMode::Nearest),
            [hh, ww],
            ResizeMode::Bilinear,
        );
        let out = self.up.forward(h, Some(x)); // [B, 4, H, W]: 2 keypoint fields
        let [b, _, hh, ww] = out.dims();
        let kp = Tensor::<3>::from_data(
            TensorData::new([2.5f32, 3.0, 7.0, 1.5].repeat(b), [b, 2, 2]),
            &device,
        );
        let mask = Tensor::<4>::ones([b, 1, hh, ww], &device);
        let vote = voting_loss(out.clone(), kp, mask.clone(), 1e-6, 1.0).unwrap();
        let dice = soft_dice_loss(
            burn::tensor::activation::sigmoid(out.clone().narrow(1, 0, 1)),
            mask,
            1.0,
        )
        .unwrap();
        (out, vote + dice)
    }
}

struct Run {
    out: Vec<f32>,
    loss: f32,
    grad_x: Vec<f32>,
    grad_w: Vec<f32>,
}

fn run(probe: &Probe, x: &TensorData, device: &Device) -> Run {
    let ad = device.clone().autodiff();
    let probe = probe.clone().fork(&ad).train();
    let x = Tensor::<4>::from_data(x.clone(), &ad).require_grad();
    let (out, loss) = probe.loss(x.clone());
    let grads = loss.backward();
    let v = |t: Tensor<4>| {
        t.into_data()
            .convert::<f32>()
            .try_into_vec::<f32>()
            .unwrap()
    };
    Run {
        out: v(out.inner()),
        loss: loss.inner().into_scalar(),
        grad_x: v(x.grad(&grads).unwrap()),
        grad_w: v(probe.down.conv.weight.grad(&grads).unwrap()),
    }
}

fn close(name: &str, a: &[f32], b: &[f32], rel: f32) {
    assert_eq!(a.len(), b.len(), "{name}: lengths");
    let scale = b.iter().fold(0.0f32, |m, v| m.max(v.abs())).max(1e-12);
    let err = a
        .iter()
        .zip(b)
        .fold(0.0f32, |m, (x, y)| m.max((x - y).abs()));
    eprintln!(
        "{name}: max difference {err:.2e} (scale {scale:.2e}, relative {:.2e})",
        err / scale
    );
    assert!(
        err <= rel * scale,
        "{name}: max difference {err:e} > {rel:e} · {scale:e}"
    );
}

/// Outputs within 1e-4 of their scale; gradients, which go back through
/// batch statistics and reductions summed in backend-specific order, within 1e-3.
fn compare(reference: &Run, other: &Run, backend: &str) {
    close(
        &format!("{backend} output"),
        &other.out,
        &reference.out,
        1e-4,
    );
    close(
        &format!("{backend} loss"),
        &[other.loss],
        &[reference.loss],
        1e-4,
    );
    close(
        &format!("{backend} input gradient"),
        &other.grad_x,
        &reference.grad_x,
        1e-3,
    );
    close(
        &format!("{backend} weight gradient"),
        &other.grad_w,
        &reference.grad_w,
        1e-3,
    );
}

fn inputs() -> (Probe, TensorData) {
    let flex = Device::flex();
    flex.seed(7);
    let probe = Probe::new(&flex);
    let x = Tensor::<4>::random([2, 3, 11, 10], Distribution::Normal(0.0, 1.0), &flex).into_data();
    (probe, x)
}

#[test]
fn ndarray_matches_flex() {
    let (probe, x) = inputs();
    let reference = run(&probe, &x, &Device::flex());
    assert!(reference.loss.is_finite() && reference.grad_x.iter().any(|g| *g != 0.0));
    compare(&reference, &run(&probe, &x, &Device::ndarray()), "ndarray");
}

#[test]
fn ndarray_resnet18_forward_matches_flex() {
    let flex = Device::flex();
    flex.seed(11);
    let net = ResNetConfig::new(ResNetDepth::R18)
        .with_num_classes(Some(5))
        .init(&flex);
    let x = Tensor::<4>::random([1, 3, 32, 32], Distribution::Normal(0.0, 1.0), &flex);
    let a: Vec<f32> = net
        .classify(x.clone())
        .unwrap()
        .into_data()
        .try_into_vec()
        .unwrap();
    let nd = Device::ndarray();
    let b: Vec<f32> = net
        .fork(&nd)
        .classify(Tensor::from_data(x.into_data(), &nd))
        .unwrap()
        .into_data()
        .try_into_vec()
        .unwrap();
    close("ndarray resnet18 logits", &b, &a, 1e-4);
}

fn wgpu_required() -> bool {
    std::env::var("POSEKIT_REQUIRE_WGPU").is_ok_and(|v| v == "1")
}

/// The wgpu device if an adapter answers, probed with one tiny op.
fn wgpu_device() -> Option<Device> {
    let probe = std::panic::catch_unwind(|| {
        let d = Device::wgpu(DeviceKind::DefaultDevice);
        let s: f32 = (Tensor::<1>::ones([4], &d) * 2.0).sum().into_scalar();
        assert_eq!(s, 8.0);
        d
    });
    probe.ok()
}

#[test]
fn wgpu_matches_flex() {
    let Some(device) = wgpu_device() else {
        if wgpu_required() {
            panic!(
                "POSEKIT_REQUIRE_WGPU=1 but no wgpu adapter answered (install mesa-vulkan-drivers for lavapipe)"
            );
        }
        eprintln!(
            "\n\n!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n\
             !! SKIPPED wgpu backend parity: no Vulkan/Metal/DX12 adapter found.   !!\n\
             !! Install one (Debian: apt-get install -y mesa-vulkan-drivers) or   !!\n\
             !! set POSEKIT_REQUIRE_WGPU=1 to make this a failure (CI does).      !!\n\
             !!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!!\n"
        );
        return;
    };
    let (probe, x) = inputs();
    let reference = run(&probe, &x, &Device::flex());
    compare(&reference, &run(&probe, &x, &device), "wgpu");
}
