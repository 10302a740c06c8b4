//! Tensor operations posekit implements itself.
//!
//! [`conv2d`] is burn's `conv2d` with one difference: on the `flex` backend
//! (with or without autodiff) and `f32` tensors, the forward pass and both
//! gradients run posekit's own kernels ([`conv_kernels`]: im2col + gemm,
//! the input gradient as a flipped-kernel convolution, a direct stencil
//! for depthwise convolutions). flex has no convolution backward of its
//! own; with burn's generic fallback a conv layer trains at 0.2–0.9× of
//! PyTorch's speed on a CPU, with posekit's kernels at 0.7–2× of it,
//! depending on the layer (`docs/benchmarks.md`).
//! On every other backend, dtype or autodiff checkpointing strategy it is
//! burn's `conv2d`, unchanged.
//!
//! **Choosing the kernels.** [`with_conv_kernels`] runs a closure with
//! [`ConvKernels::Burn`] (burn's convolution, batch norm and max pooling
//! everywhere) or [`ConvKernels::Posekit`] (the default) on the calling
//! thread; nothing in the library reads the environment. posekit's
//! binaries (the examples, the benchmarks, the `posekit` command) wrap
//! their work in `with_conv_kernels(ConvKernels::from_env(), ..)`, so
//! `POSEKIT_CONV=burn` before one of them runs it on burn's kernels.
//!
//! The flex path goes through burn 0.22's backend-extension API
//! (`Tensor::try_into_primitive` / `from_primitive`) and registers its own
//! backward step with burn-autodiff, so gradients flow through it exactly
//! as through burn's operation. `posekit_nn::conv::Conv2d` calls it; so
//! does everything built from that module.
//!
//! [`batch_norm`] is burn-nn's `BatchNorm` forward on the same terms: on
//! flex its statistics, output and gradients are fused kernels
//! ([`norm_kernels`]) instead of burn's generic composition of tensor
//! operations; elsewhere it is `BatchNorm::forward`. Every batch norm in
//! posekit's networks goes through it, and [`batch_norm_relu`] where a ReLU
//! follows (the ReLU fused into the same kernels). The same choice turns
//! both back to burn's.
//!
//! [`max_pool2d`] is burn's `max_pool2d` on the same terms (symmetric
//! padding, no partial windows in ceil mode; otherwise burn's), with the
//! same switch; [`silu`] is burn's `silu` as one pass each way, and
//! [`bilinear_resize`] the bilinear resizing of `blocks::resize` as one
//! pass each way instead of two gathers and three element-wise passes per
//! axis.

mod batch_norm;
pub mod conv_kernels;
mod max_pool;
pub mod norm_kernels;
pub mod resize;
mod silu;

pub use batch_norm::{batch_norm, batch_norm_relu};
pub use max_pool::max_pool2d;
pub use resize::bilinear_resize;
pub use silu::{silu, silu_backward, silu_forward};

use std::cell::Cell;

use burn::backend::autodiff::Autodiff;
use burn::backend::autodiff::NodeId;
use burn::backend::autodiff::checkpoint::base::Checkpointer;
use burn::backend::autodiff::checkpoint::strategy::NoCheckpointing;
use burn::backend::autodiff::grads::Gradients;
use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
use burn::backend::flex::{Flex, FlexTensor, Layout};
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend, DispatchDevice, DispatchKindConversion, DispatchTensor};
use burn::tensor::ops::ConvOptions;
use burn::tensor::{Bytes, DType, Shape, Tensor};

use conv_kernels::ConvGeometry;

/// burn's autodiff backend over flex, with the default (no) checkpointing:
/// what `Device::flex().autodiff()` creates.
type FlexAd = Autodiff<Flex, NoCheckpointing>;

/// A float tensor primitive of [`FlexAd`]: flex data with its autodiff node.
type AdTensor = FloatTensor<FlexAd>;

/// Two-dimensional convolution; see the [module docs](self) for when
/// posekit's kernels run instead of burn's.
///
/// # Shapes
/// - `x`: `[batch, channels_in, height, width]`
/// - `weight`: `[channels_out, channels_in / groups, kernel_h, kernel_w]`
/// - `bias`: `[channels_out]`
/// - output: `[batch, channels_out, out_h, out_w]`
///
/// Shapes that do not fit together are handed to burn's `conv2d`, which
/// panics with its own message, so the two paths fail alike.
pub fn conv2d(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    match Route::of(&x, &weight, bias.as_ref(), &options) {
        Some((Route::Flex, geometry)) => flex_forward(x, weight, bias, options, geometry),
        Some((Route::FlexAutodiff, geometry)) => {
            flex_autodiff_forward(x, weight, bias, options, geometry)
        }
        None => burn::tensor::module::conv2d(x, weight, bias, options),
    }
}

/// burn's own `conv2d`, whatever the backend: the reference for posekit's
/// kernels in tests and benchmarks.
pub fn conv2d_burn(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
) -> Tensor<4> {
    burn::tensor::module::conv2d(x, weight, bias, options)
}

/// Which kernels [`conv2d`] and [`batch_norm`] run where posekit's apply.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ConvKernels {
    /// posekit's kernels on flex (the default).
    #[default]
    Posekit,
    /// burn's convolution and batch norm everywhere: for comparisons
    /// ("before" figures) and for ruling the kernels out when chasing a
    /// numerical problem.
    Burn,
}

impl ConvKernels {
    /// The choice of the environment variable `POSEKIT_CONV`: `burn` (any
    /// case) for [`ConvKernels::Burn`], anything else or unset for
    /// [`ConvKernels::Posekit`]. Only binaries read it (posekit's examples,
    /// benchmarks and command), at their start; the library never does.
    pub fn from_env() -> Self {
        if std::env::var("POSEKIT_CONV").is_ok_and(|v| v.eq_ignore_ascii_case("burn")) {
            ConvKernels::Burn
        } else {
            ConvKernels::Posekit
        }
    }
}

thread_local! {
    /// The calling thread's choice ([`with_conv_kernels`]).
    static CONV_KERNELS: Cell<ConvKernels> = const { Cell::new(ConvKernels::Posekit) };
}

/// Runs `f` with `kernels` for every convolution, batch norm and max pool
/// the calling thread runs inside it (their backward passes follow the
/// forward's choice), and restores the previous choice afterwards, also
/// when `f` panics. Threads started inside `f` start from the default,
/// [`ConvKernels::Posekit`]: pass the choice on with
/// [`current_conv_kernels`] (posekit's trainer does for its data-parallel
/// workers).
pub fn with_conv_kernels<R>(kernels: ConvKernels, f: impl FnOnce() -> R) -> R {
    struct Restore(ConvKernels);
    impl Drop for Restore {
        fn drop(&mut self) {
            CONV_KERNELS.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(CONV_KERNELS.with(|c| c.replace(kernels)));
    f()
}

/// The calling thread's choice: [`ConvKernels::Posekit`] unless inside
/// [`with_conv_kernels`].
pub fn current_conv_kernels() -> ConvKernels {
    CONV_KERNELS.with(Cell::get)
}

/// Whether [`conv2d`] runs posekit's kernels for tensors on `device` (flex,
/// with or without autodiff, and no gradient checkpointing), given the
/// calling thread's [`current_conv_kernels`] choice.
pub fn uses_posekit_kernels(device: &burn::tensor::Device) -> bool {
    device_route(device).is_some()
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Route {
    Flex,
    FlexAutodiff,
}

fn device_route(device: &burn::tensor::Device) -> Option<Route> {
    if current_conv_kernels() == ConvKernels::Burn {
        return None;
    }
    let autodiff = device.is_autodiff();
    if autodiff
        && device.gradient_checkpointing_strategy()
            != Some(burn::tensor::GradientCheckpointingStrategy::Disabled)
    {
        return None;
    }
    match device.clone().inner().as_dispatch() {
        DispatchDevice::Flex(_) if autodiff => Some(Route::FlexAutodiff),
        DispatchDevice::Flex(_) => Some(Route::Flex),
        _ => None,
    }
}

impl Route {
    fn of(
        x: &Tensor<4>,
        weight: &Tensor<4>,
        bias: Option<&Tensor<1>>,
        options: &ConvOptions<2>,
    ) -> Option<(Self, ConvGeometry)> {
        let device = x.device();
        let route = device_route(&device)?;
        let f32_on_device =
            |dtype: DType, d: burn::tensor::Device| dtype == DType::F32 && d == device;
        if !f32_on_device(x.dtype(), x.device())
            || !f32_on_device(weight.dtype(), weight.device())
            || bias.is_some_and(|b| {
                !f32_on_device(b.dtype(), b.device()) || b.dims()[0] != weight.dims()[0]
            })
        {
            return None;
        }
        let geometry = ConvGeometry::new(
            x.dims(),
            weight.dims(),
            options.stride,
            options.padding,
            options.dilation,
            options.groups,
        )
        .ok()?;
        Some((route, geometry))
    }
}

/// The `f32` elements of a contiguous flex tensor (callers make it so with
/// `to_contiguous`, which copies only strided views).
fn slice(t: &FlexTensor) -> &[f32] {
    t.as_slice::<f32>()
        .expect("posekit_nn::ops: a contiguous f32 flex tensor")
}

/// A contiguous `f32` flex tensor of `dims` holding `data`.
fn flex_tensor(data: Vec<f32>, dims: &[usize]) -> FlexTensor {
    FlexTensor::new(
        Bytes::from_elems(data),
        Layout::contiguous(Shape::from(dims.to_vec())),
        DType::F32,
    )
}

/// Input, weight and bias primitives of one backend.
type ConvPrimitives<B> = (FloatTensor<B>, FloatTensor<B>, Option<FloatTensor<B>>);

/// The primitives of the convolution's tensors on backend `B`, or `None`
/// when one of them lives elsewhere (then burn's convolution runs).
fn primitives<B>(
    x: &Tensor<4>,
    weight: &Tensor<4>,
    bias: Option<&Tensor<1>>,
) -> Option<ConvPrimitives<B>>
where
    B: Backend,
    DispatchTensor: DispatchKindConversion<B>,
{
    let x = x.clone().try_into_primitive::<B>().ok()?;
    let weight = weight.clone().try_into_primitive::<B>().ok()?;
    let bias = match bias {
        Some(b) => Some(b.clone().try_into_primitive::<B>().ok()?),
        None => None,
    };
    Some((x, weight, bias))
}

fn output_shape(g: &ConvGeometry) -> [usize; 4] {
    [g.batch, g.c_out, g.output[0], g.output[1]]
}

/// The forward kernel on flex primitives.
fn forward_primitive(
    g: &ConvGeometry,
    x: &FlexTensor,
    weight: &FlexTensor,
    bias: Option<&FlexTensor>,
) -> FlexTensor {
    let (x, weight) = (x.to_contiguous(), weight.to_contiguous());
    let bias = bias.map(FlexTensor::to_contiguous);
    let out = conv_kernels::conv2d_forward(g, slice(&x), slice(&weight), bias.as_ref().map(slice));
    flex_tensor(out, &output_shape(g))
}

fn flex_forward(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
    g: ConvGeometry,
) -> Tensor<4> {
    let Some((xp, wp, bp)) = primitives::<Flex>(&x, &weight, bias.as_ref()) else {
        return conv2d_burn(x, weight, bias, options);
    };
    Tensor::from_primitive::<Flex>(forward_primitive(&g, &xp, &wp, bp.as_ref()))
}

/// State of a recorded convolution: the input and weight checkpoints and the
/// geometry.
type ConvState = (NodeId, NodeId, ConvGeometry);

/// The backward step of a convolution with a bias.
#[derive(Debug)]
struct ConvWithBias;

/// The backward step of a convolution without a bias.
#[derive(Debug)]
struct ConvNoBias;

/// Computes and registers the gradients the parents need.
fn backward_step<const N: usize>(
    ops: Ops<ConvState, N>,
    grads: &mut Gradients,
    checkpointer: &mut Checkpointer,
) {
    let dy = grads.consume::<Flex>(&ops.node).to_contiguous();
    let (x_id, w_id, g) = ops.state;
    let x = checkpointer
        .retrieve_node_output::<FlexTensor>(x_id)
        .to_contiguous();
    let weight = checkpointer
        .retrieve_node_output::<FlexTensor>(w_id)
        .to_contiguous();
    let mut parents = ops.parents.into_iter();
    let (node_x, node_w, node_b) = (
        parents.next().flatten(),
        parents.next().flatten(),
        parents.next().flatten(),
    );
    if let Some(node) = node_x {
        let dx = conv_kernels::conv2d_input_grad(&g, slice(&weight), slice(&dy));
        grads.register::<Flex>(
            node.id,
            flex_tensor(dx, &[g.batch, g.c_in, g.input[0], g.input[1]]),
        );
    }
    if node_w.is_some() || node_b.is_some() {
        let (dw, db) = conv_kernels::conv2d_weight_grad(&g, slice(&x), slice(&dy));
        if let Some(node) = node_w {
            grads.register::<Flex>(
                node.id,
                flex_tensor(dw, &[g.c_out, g.cg(), g.kernel[0], g.kernel[1]]),
            );
        }
        if let Some(node) = node_b {
            grads.register::<Flex>(node.id, flex_tensor(db, &[g.c_out]));
        }
    }
}

impl Backward<Flex, 3> for ConvWithBias {
    type State = ConvState;

    fn backward(
        self,
        ops: Ops<Self::State, 3>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        backward_step(ops, grads, checkpointer);
    }
}

impl Backward<Flex, 2> for ConvNoBias {
    type State = ConvState;

    fn backward(
        self,
        ops: Ops<Self::State, 2>,
        grads: &mut Gradients,
        checkpointer: &mut Checkpointer,
    ) {
        backward_step(ops, grads, checkpointer);
    }
}

/// Runs the forward kernel and, when a parent needs a gradient, records the
/// backward step with checkpoints of the input and weight.
fn record<BO, const N: usize>(
    kind: OpsKind<BO, Flex, ConvState, NoCheckpointing, N>,
    x: &AdTensor,
    weight: &AdTensor,
    bias: Option<&FlexTensor>,
    g: &ConvGeometry,
) -> AdTensor
where
    BO: Backward<Flex, N, State = ConvState>,
{
    match kind {
        OpsKind::Tracked(mut prep) => {
            let state = (prep.checkpoint(x), prep.checkpoint(weight), *g);
            prep.finish(
                state,
                forward_primitive(g, x.primitive(), weight.primitive(), bias),
            )
        }
        OpsKind::UnTracked(prep) => prep.finish(forward_primitive(
            g,
            x.primitive(),
            weight.primitive(),
            bias,
        )),
    }
}

fn flex_autodiff_forward(
    x: Tensor<4>,
    weight: Tensor<4>,
    bias: Option<Tensor<1>>,
    options: ConvOptions<2>,
    g: ConvGeometry,
) -> Tensor<4> {
    let Some((xp, wp, bp)) = primitives::<FlexAd>(&x, &weight, bias.as_ref()) else {
        return conv2d_burn(x, weight, bias, options);
    };
    let out = match bp {
        Some(bp) => {
            let kind = ConvWithBias
                .prepare::<NoCheckpointing>([xp.node(), wp.node(), bp.node()])
                .compute_bound()
                .stateful();
            record(kind, &xp, &wp, Some(bp.primitive()), &g)
        }
        None => {
            let kind = ConvNoBias
                .prepare::<NoCheckpointing>([xp.node(), wp.node()])
                .compute_bound()
                .stateful();
            record(kind, &xp, &wp, None, &g)
        }
    };
    Tensor::from_primitive::<FlexAd>(out)
}
