#!/usr/bin/env python3
"""Generates the whole-network PyTorch parity fixtures (tests/fixtures/networks/).

Requirements: Python 3.10+, torch 2.x, numpy, safetensors
(`pip install torch torchvision safetensors`). Runs on the CPU in about 30
seconds; nothing is downloaded.

Each network's PyTorch twin is the one its benchmark times
(scripts/bench_torch_*.py), built at a small configuration. The twins name
their modules as posekit does, so their state-dict keys are posekit's
parameter paths (torch's `weight`/`bias`/`running_*` leaf names; burn-store's
PyTorch adapter maps them). Per network the script writes:

- `<name>.keys.json`: `meta` (the configuration) and `tensors`, one
  `[key, shape, scale, offset]` per state-dict entry. The weights themselves
  are not stored: both sides compute them from one formula (tensor number
  `ti` in state-dict order, element `e`):

      value = offset + scale * sin(0.37 * e + 1.3 * ti + 0.1)

- `<name>.safetensors` (references computed in float64 from the float32
  weights and inputs, then stored as float32, so that a comparison measures
  posekit's rounding and not the sum of both sides'):
  - `input.*`: the batch (floats, and int64 labels/indices);
  - `eval.*`: every head's output in eval mode (running statistics);
  - `loss.*`: each loss term, the same reductions as posekit's training
    task, with batch norm in the mode `meta.loss_mode` says;
  - `grad.<key>`: the gradient of the total loss with respect to the
    parameter `<key>` (torch's layout; linear weights `[out, in]`), batch
    norm in `meta.grad_mode` ("train": batch statistics; "eval": running
    ones, where train mode is too ill-conditioned to compare, see
    `reference`);
  - `step.<key>` (DenseFusion, keypoint voting): the parameter after one
    step of torch's Adam from those gradients (`meta.adam_lr`,
    `meta.adam_eps`).

Each fixture's batch is the first of a seed sequence that passes the
conditioning gate of `reference` (`meta.seed`). The twins' ReLU, max-pool
and arg-max choices must not sit within rounding of a tie, or the two sides
may take different routes.

The Rust tests (crates/train/tests/network_parity/) rebuild the weights,
load them through `posekit_nn::weights::load_torch`, and require every
tensor within 1e-4 relative (of the tensor's largest magnitude; the Adam
step within 1e-5).

Usage: python3 scripts/gen_network_fixtures.py [OUT_DIR]
"""
import copy
import json
import os
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F
from safetensors.torch import save_file

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bench_torch_center_voting as center  # noqa: E402
import bench_torch_densefusion as densefusion  # noqa: E402
import bench_torch_keypoint_voting as keypoint  # noqa: E402
import bench_torch_multitask_vgg as multitask  # noqa: E402
import bench_torch_rgbd_classifier as classifier  # noqa: E402
import bench_torch_rgbd_unet as unet  # noqa: E402
import bench_torch_three_stream as three_stream  # noqa: E402
from gen_torch_fixtures import formula, key_params  # noqa: E402

OUT = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
    os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures", "networks")


def fill(module):
    """Sets every state-dict tensor from the layer fixtures' formula
    (gen_torch_fixtures.py); returns the key list."""
    entries, new = [], {}
    for ti, (key, t) in enumerate(
            (k, v) for k, v in module.state_dict().items() if not k.endswith("num_batches_tracked")):
        scale, offset = key_params(key, tuple(t.shape))
        new[key] = torch.from_numpy(formula(t.numel(), ti, scale, offset).reshape(t.shape))
        entries.append([key, list(t.shape), scale, offset])
    missing, unexpected = module.load_state_dict(new, strict=False)
    assert not unexpected and all(k.endswith("num_batches_tracked") for k in missing)
    return entries


# The one-step Adam fixtures' learning rate and epsilon. Adam's first step
# is `lr * g / (|g| + eps)`: with torch's eps of 1e-8 that is `lr * sign(g)`,
# and an element whose gradient is zero to within float32 rounding moves by
# +lr or -lr at a coin toss. With eps = 1e-2 the step is a smooth function
# of the gradient below 1e-2 (its sensitivity to a gradient's rounding
# lr / eps = 0.1), and a comparison within 1e-5 checks Adam's arithmetic.
ADAM_LR, ADAM_EPS = 1e-3, 1e-2


def rel(a, b):
    return ((a.double() - b.double()).abs().max() / b.double().abs().max().clamp_min(1e-30)).item()


def run(net, inputs, evaluate, loss, dtype, modes, jitter=0.0):
    """On a copy of `net` in `dtype` (float inputs times
    `1 + jitter * N(0, 1)`): `evaluate(net, inputs)` in eval mode, the loss
    terms `loss(net, inputs)` with batch norm in `modes[1]` and the total's
    gradients in `modes[0]` ("train": batch statistics, "eval": running
    ones). Returns the copy (its gradients set), the outputs and the terms."""
    grad_mode, loss_mode = modes
    n = copy.deepcopy(net).to(dtype)
    noise = torch.Generator().manual_seed(99)
    x = {}
    for k, v in inputs.items():
        if v.is_floating_point():
            v = v.to(dtype)
            v = v * (1 + jitter * torch.randn(v.shape, generator=noise, dtype=dtype))
        x[k] = v
    n.eval()
    with torch.no_grad():
        evals = evaluate(n, x)
        # Train mode updates the running statistics: on a copy.
        terms = loss(copy.deepcopy(n).train(loss_mode == "train"), x)
    n.train(grad_mode == "train")
    loss(n, x)["total"].backward()
    return n, evals, terms


def compared(n, evals, terms, grad_keys):
    params = dict(n.named_parameters())
    out = {f"eval.{k}": v for k, v in evals.items()}
    out.update({f"loss.{k}": v.reshape(1) for k, v in terms.items()})
    out.update({f"grad.{k}": params[k].grad for k in grad_keys})
    return out


def reference(net, make_inputs, evaluate, loss, grad_keys, grad_mode="train", loss_mode="train",
              seeds=range(20), decisions=None, adam_lr=None):
    """The float64 reference of the first batch `make_inputs(seed)` that is
    well conditioned: PyTorch's own float32 result within 2e-5 of it, and
    inputs jittered by 1e-6 (1e-5) moving no compared tensor by more than
    1e-4 (1e-3).
    Returns `(seed, inputs, tensors, (grad_mode, loss_mode), (float32
    error, jitter change))`.

    Why the gate: train-mode batch norm over few values (a deep stage, a
    1x1 pyramid bin) amplifies a relative change of the input about a
    hundredfold in the gradients of deep networks, and a near-tie in a
    max-pooling window or a ReLU / PReLU input next to zero flips a
    gradient's route under a change of 1e-5: the larger jitter finds those
    as a jump past the linear response. Such a batch cannot tell an implementation difference
    from float32 rounding. Networks for which no batch passes in train mode
    compare their gradients with batch norm in eval mode (`grad_mode`),
    where the same networks amplify twentyfold; their loss terms stay
    train-mode values unless those too are ill-conditioned (`loss_mode`).
    `decisions(ref)`, where given, is the smallest relative margin of the
    batch's discrete choices (an arg-max the loss takes): it must exceed
    1e-4, or rounding on either side may choose differently. With
    `adam_lr`, the parameters `grad_keys` after one step of torch's Adam
    (that learning rate, eps `ADAM_EPS`) from these gradients are
    `step.<key>`."""
    modes = (grad_mode, loss_mode)
    for seed in seeds:
        inputs = make_inputs(torch.Generator().manual_seed(seed))
        n64, evals, terms = run(net, inputs, evaluate, loss, torch.float64, modes)
        ref = compared(n64, evals, terms, grad_keys)
        f32 = compared(*run(net, inputs, evaluate, loss, torch.float32, modes), grad_keys)
        jit = compared(*run(net, inputs, evaluate, loss, torch.float64, modes, 1e-6), grad_keys)
        e32 = max(rel(f32[k], ref[k]) for k in ref)
        ejit = max(rel(jit[k], ref[k]) for k in ref)
        jit5 = compared(*run(net, inputs, evaluate, loss, torch.float64, modes, 1e-5), grad_keys)
        ejit5 = max(rel(jit5[k], ref[k]) for k in ref)
        margin = decisions(ref) if decisions else 1.0
        if e32 < 2e-5 and ejit < 1e-4 and ejit5 < 1e-3 and margin > 1e-4:
            if adam_lr is not None:
                torch.optim.Adam(n64.parameters(), lr=adam_lr, eps=ADAM_EPS).step()
                params = dict(n64.named_parameters())
                ref.update({f"step.{k}": params[k].detach().clone() for k in grad_keys})
            return seed, inputs, ref, modes, (e32, ejit)
        print(f"  seed {seed}: float32 {e32:.1e}, jitter {ejit:.1e} / {ejit5:.1e}, "
              f"margin {margin:.1e}: skipped")
    raise SystemExit("no well-conditioned batch")


def save(name, entries, meta, ref):
    seed, inputs, outputs, (grad_mode, loss_mode), (e32, ejit) = ref
    tensors = {f"input.{k}": v for k, v in inputs.items()}
    tensors.update({k: v.float() for k, v in outputs.items()})
    meta = dict(meta, seed=seed, grad_mode=grad_mode, loss_mode=loss_mode)
    if any(k.startswith("step.") for k in outputs):
        meta.update(adam_lr=ADAM_LR, adam_eps=ADAM_EPS)
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, f"{name}.keys.json"), "w") as f:
        json.dump({"meta": meta, "tensors": entries}, f)
    save_file({k: v.detach().contiguous() for k, v in tensors.items()},
              os.path.join(OUT, f"{name}.safetensors"))
    size = sum(v.numel() * v.element_size() for v in tensors.values())
    print(f"{name}: {len(entries)} weights, {len(tensors)} tensors, {size / 1024:.0f} KiB, "
          f"batch seed {seed}, {loss_mode}-mode loss, {grad_mode}-mode gradients; PyTorch float32 within {e32:.1e}, "
          f"jitter 1e-6 moves {ejit:.1e}")


def rand(gen, *shape):
    return torch.randn(*shape, generator=gen)


def rgbd_classifier():
    widths, classes, b, s = (4, 8, 8, 16), 5, 4, 32
    net = classifier.RgbdClassifier(True, widths, classes)
    entries = fill(net)

    def inputs(gen):
        return {"color": rand(gen, b, 3, s, s), "depth": rand(gen, b, 1, s, s),
                "labels": torch.randint(0, classes, (b,), generator=gen)}

    ref = reference(
        net, inputs,
        lambda n, x: {"logits": n(x["color"], x["depth"])},
        lambda n, x: {"total": F.cross_entropy(n(x["color"], x["depth"]), x["labels"])},
        ["color.0.conv.weight", "depth.2.conv.weight", "color.3.bn.weight", "fc.weight",
         "fc.bias"])
    save("rgbd_classifier", entries, {"widths": widths, "classes": classes}, ref)


def segmentation_loss(weights, classes):
    """posekit's segmentation task: the class-weighted pixel cross-entropy
    plus the soft dice (smoothing 1) per (sample, class), averaged."""
    def loss(n, x):
        logits = n(x["rgb"], x["depth"])
        labels = x["labels"]
        b = labels.shape[0]
        ce = F.cross_entropy(logits, labels, weight=weights.to(logits.dtype))
        p = logits.softmax(1).reshape(b * classes, -1)
        g = F.one_hot(labels, classes).permute(0, 3, 1, 2).reshape(b * classes, -1).to(p.dtype)
        dice = (1 - (2 * (p * g).sum(1) + 1) / (p.sum(1) + g.sum(1) + 1)).mean()
        return {"ce": ce, "dice": dice, "total": ce + dice}
    return loss


def rgbd_unet():
    widths, bottleneck, classes, b, h, w = [4, 8, 8, 16], 16, 5, 4, 24, 32
    net = unet.RgbdUnet(widths, bottleneck, classes)
    entries = fill(net)
    weights = torch.tensor([0.05, 1.0, 0.5, 2.0, 1.0])

    def inputs(gen):
        return {"rgb": rand(gen, b, 3, h, w), "depth": rand(gen, b, 1, h, w),
                "labels": torch.randint(0, classes, (b, h, w), generator=gen)}

    loss = segmentation_loss(weights, classes)

    ref = reference(net, inputs, lambda n, x: {"logits": n(x["rgb"], x["depth"])}, loss,
                    ["color.0.convs.0.conv.weight", "bottleneck.1.conv.weight",
                     "ppm.stages.2.conv.weight", "rrbs.1.conv3x3.bias",
                     "decoder.3.convs.1.bn.weight", "head.weight", "head.bias"], "eval")
    save("rgbd_unet", entries,
         {"widths": widths, "bottleneck": bottleneck, "classes": classes,
          "class_weights": weights.tolist()}, ref)


class PoseNetwork(torch.nn.Module):
    """posekit's networks on DenseFusion's scheme (DenseFusion,
    ThreeStreamPose): an estimator and a refiner."""

    def __init__(self, estimator, refiner):
        super().__init__()
        self.estimator = estimator
        self.refiner = refiner


def estimator_inputs(x):
    """The estimator's inputs of a batch (the three-stream one reads the mask)."""
    crops = (x["image"], x["mask"]) if "mask" in x else (x["image"],)
    return crops + (x["points"], x["choose"], x["obj"])


def densefusion_refine_loss(net, x, iterations):
    """The refiner phase of posekit's DenseFusion task: the estimator in eval
    mode without gradient, its most confident hypothesis, then `iterations`
    refiner steps on the re-framed cloud, each one's ADD(-S) summed."""
    b = x["points"].shape[0]
    mode = net.estimator.training
    net.estimator.eval()
    with torch.no_grad():
        q, t, conf, emb = net.estimator(*estimator_inputs(x))
        best = conf.argmax(1)
        r = densefusion.quat_to_rot(q[torch.arange(b), best])
        t = (x["points"] + t)[torch.arange(b), best]
    net.estimator.train(mode)
    frame = lambda r, t, p: torch.einsum("bij,bni->bnj", r, p - t.unsqueeze(1))
    points, target = frame(r, t, x["points"]), frame(r, t, x["target"])
    total = 0
    for _ in range(iterations):
        dq, dt = net.refiner(points, emb, x["obj"])
        dr = densefusion.quat_to_rot(dq)
        pred = torch.einsum("bij,bmj->bmi", dr, x["model_points"]) + dt.unsqueeze(1)
        dist = []
        for i in range(b):
            tgt = target[i]
            if x["symmetric"][i]:
                with torch.no_grad():
                    idx = torch.cdist(pred[i], tgt).argmin(1)
                tgt = tgt[idx]
            dist.append((pred[i] - tgt).norm(dim=1).mean())
        total = total + torch.stack(dist).mean()
        dr, dt = dr.detach(), dt.detach()
        points, target = frame(dr, dt, points), frame(dr, dt, target)
    return total


def pose_batch(gen, b, s, n, m, objects):
    """Crops, points near 0.7 m, their pixels, objects, model points and the
    target under a rotation about z (half the samples symmetric)."""
    centre = torch.tensor([0.02, -0.01, 0.7])
    model_points = (torch.rand(b, m, 3, generator=gen) - 0.5) * 0.1
    angle = torch.rand(b, generator=gen) * 0.6
    rot = torch.zeros(b, 3, 3)
    rot[:, 0, 0], rot[:, 0, 1] = angle.cos(), -angle.sin()
    rot[:, 1, 0], rot[:, 1, 1] = angle.sin(), angle.cos()
    rot[:, 2, 2] = 1
    target = torch.einsum("bij,bmj->bmi", rot, model_points) + centre
    return {"image": rand(gen, b, 3, s, s),
            "points": (torch.rand(b, n, 3, generator=gen) - 0.5) * 0.1 + centre,
            "choose": torch.randperm(s * s, generator=gen)[:b * n].view(b, n),
            "obj": torch.randint(0, objects, (b,), generator=gen),
            "model_points": model_points, "target": target,
            "symmetric": torch.tensor([i % 2 for i in range(b)])}


def pose_evaluate(n, x):
    q, t, conf, emb = n.estimator(*estimator_inputs(x))
    rq, rt = n.refiner(x["points"] - x["points"].mean(1, keepdim=True), emb, x["obj"])
    return {"rotation_quat": q, "translation_offset": t, "confidence": conf,
            "color_embedding": emb, "refiner_rotation_quat": rq, "refiner_translation": rt}


def pose_loss(n, x, refine=True):
    """DenseFusion's schedule's two phases: the estimator's confidence-
    weighted ADD(-S) (w = 0.015), and two refiner iterations."""
    q, t, conf, _ = n.estimator(*estimator_inputs(x))
    est = densefusion.df_loss(q, x["points"] + t, conf, x["model_points"], x["target"],
                              x["symmetric"].bool().tolist())
    if not refine:
        return {"estimator": est, "total": est}
    ref = densefusion_refine_loss(n, x, 2)
    return {"estimator": est, "refiner": ref, "total": est + ref}


def confidence_margin(ref):
    """The relative gap between each sample's two most confident points,
    the smallest: the refiner phase starts from the arg-max."""
    top = ref["eval.confidence"].topk(2, 1).values
    return ((top[:, 0] - top[:, 1]) / top[:, 0]).min().item()


def densefusion_net():
    c = dict(densefusion.CONFIGS["cpu_tiny"], psp_dropout=0.0, decoder_dropout=0.0)
    objects, b, s, n, m = 3, 4, 48, 64, 50
    net = PoseNetwork(densefusion.PoseNet(c, objects), densefusion.Refiner(c, objects))
    entries = fill(net)
    ref = reference(net, lambda gen: pose_batch(gen, b, s, n, m, objects), pose_evaluate, pose_loss,
                    ["estimator.cnn.feats.conv1.weight", "estimator.cnn.feats.layer2.0.downsample.0.weight",
                     "estimator.cnn.rrbs.2.conv3x3.weight", "estimator.cnn.up_3.conv.weight",
                     "estimator.cnn.final_conv.bias", "estimator.feat.e_conv1.weight",
                     "estimator.conv4_r.weight", "estimator.conv4_t.bias", "estimator.conv4_c.weight",
                     "refiner.feat.conv5.weight", "refiner.conv3_r.weight", "refiner.conv3_t.bias"],
                    "eval", decisions=confidence_margin, adam_lr=ADAM_LR)
    save("densefusion", entries, {"objects": objects, "w": 0.015, "refine_iterations": 2}, ref)


def densefusion_released():
    # DenseFusion's widths; the crop a multiple of 8, as its crops are.
    c = dict(densefusion.CONFIGS["paper"], psp_dropout=0.0, decoder_dropout=0.0)
    objects, b, s, n, m = 3, 2, 32, 32, 30
    net = PoseNetwork(densefusion.released_posenet(c, objects), densefusion.Refiner(c, objects))
    entries = fill(net)
    psp = "estimator.cnn.model.module."
    # The estimator phase: as in the three-stream network, the points in
    # metres leave the confidences flat over the points with the formula's
    # weights, so the refiner phase's start is a coin toss; the refiner is
    # compared through its outputs, its phase in the `cpu_tiny` fixture.
    ref = reference(net, lambda gen: pose_batch(gen, b, s, n, m, objects), pose_evaluate,
                    lambda n, x: pose_loss(n, x, refine=False),
                    [psp + "feats.conv1.weight", psp + "feats.layer2.0.downsample.0.weight",
                     psp + "psp.bottleneck.bias", psp + "up_1.conv.2.weight", psp + "up_3.conv.1.bias",
                     psp + "final.0.weight", "estimator.feat.e_conv2.bias", "estimator.conv4_t.weight"])
    save("densefusion_released", entries, {"objects": objects, "w": 0.015, "refine_iterations": 0}, ref)


def three_stream_pose():
    c = dict(three_stream.POSE["cpu_tiny"], psp_dropout=0.0, decoder_dropout=0.0)
    objects, b, s, n, m = 3, 4, 48, 64, 50
    net = PoseNetwork(three_stream.CbamPoseNet(c, objects), densefusion.Refiner(c, objects))
    entries = fill(net)

    def inputs(gen):
        x = pose_batch(gen, b, s, n, m, objects)
        col = torch.arange(s).view(1, 1, 1, s).expand(b, 1, s, s)
        x["mask"] = ((col > s // 4) & (col < 3 * s // 4)).float()
        return x

    # The estimator phase only: the refiner phase is DenseFusion's code and
    # refiner, pinned by the DenseFusion fixture, and here the refiner's
    # start (the arg-max of confidences that agree to six digits over the
    # points with the formula's weights) is a coin toss.
    ref = reference(net, inputs, pose_evaluate, lambda n, x: pose_loss(n, x, refine=False),
                    ["estimator.base.cnn.feats.conv1.weight", "estimator.base.cnn.up_2.conv.weight",
                     "estimator.mask_cnn.feats.conv1.weight", "estimator.mask_cnn.up_2.prelu.weight",
                     "estimator.cbam_rgb.spatial.weight", "estimator.cbam_mask.mlp2.bias",
                     "estimator.cbam_points.point.weight", "estimator.mask_fuse.bias",
                     "estimator.base.feat.conv6.weight", "estimator.base.conv4_c.weight"], "eval",
                    # Batch 0 passes the gate, but an input of up_1's PReLU sits
                    # at 6e-6 against a largest 4.4: float32 rounding on either
                    # side may put it across the kink, which moves the colour
                    # stream's gradients by 1e-3 to 1e-2.
                    seeds=range(1, 20))
    save("three_stream_pose", entries, {"objects": objects, "w": 0.015, "refine_iterations": 0}, ref)


def keypoint_batch(gen, b, h, w, objects, k):
    """Two square objects per image, each pixel with its instance's
    keypoints, unit directions to them and its class's vector channels."""
    labels = torch.zeros(b, h, w, dtype=torch.long)
    kps = torch.zeros(b, 2 * k, h, w)
    for i in range(b):
        for obj in range(1, objects + 1):
            y0, x0 = (int(v) for v in torch.randint(0, h // 2, (2,), generator=gen))
            size = h // 3
            labels[i, y0:y0 + size, x0:x0 + size] = obj
            pts = torch.rand(k, 2, generator=gen) * torch.tensor([w, h]).float()
            kps[i, :, y0:y0 + size, x0:x0 + size] = pts.reshape(2 * k, 1, 1)
    mask = (labels > 0).float().unsqueeze(1)
    ys, xs = torch.meshgrid(torch.arange(h).float(), torch.arange(w).float(), indexing="ij")
    d = kps.view(b, k, 2, h, w) - torch.stack([xs, ys]).view(1, 1, 2, h, w)
    dirs = (d / d.norm(dim=2, keepdim=True).clamp_min(1e-6)).view(b, 2 * k, h, w) * mask
    channels = torch.where(labels.unsqueeze(1) > 0,
                           ((labels - 1).clamp(min=0) * 2 * k).unsqueeze(1) + torch.arange(2 * k).view(1, -1, 1, 1),
                           torch.zeros(1, dtype=torch.long))
    return {"rgb": rand(gen, b, 3, h, w), "labels": labels, "channels": channels, "mask": mask,
            "directions": dirs, "keypoints": kps * mask}


def keypoint_loss(n, x, lambda_pv):
    """posekit's keypoint task: cross-entropy, the per-component smooth-L1
    vector loss and the distance-regularised voting loss, both summed over
    the keypoints and averaged over the mask pixels."""
    seg, vec = n(x["rgb"])
    mask = x["mask"]
    count = mask.sum().clamp(min=1)
    pred = vec.gather(1, x["channels"])
    ce = F.cross_entropy(seg, x["labels"])
    vector = keypoint.smooth_l1((pred - x["directions"]) * mask).sum() / count
    h, w = mask.shape[-2:]
    ys, xs = torch.meshgrid(torch.arange(h, dtype=pred.dtype), torch.arange(w, dtype=pred.dtype),
                            indexing="ij")
    vx, vy = pred[:, 0::2], pred[:, 1::2]
    kx, ky = x["keypoints"][:, 0::2], x["keypoints"][:, 1::2]
    dist = (vx * (ky - ys) - vy * (kx - xs)) / (vx * vx + vy * vy + 1e-6).sqrt() * mask
    voting = keypoint.smooth_l1(dist).sum() / count
    return {"seg": ce, "vector": vector, "voting": voting,
            "total": ce + vector + lambda_pv * voting}


def keypoint_net(name, net, grad_keys, meta, b, h, w, loss_mode):
    objects, k, lambda_pv = 2, net.keypoints, 1e-3
    entries = fill(net)
    ref = reference(net, lambda gen: keypoint_batch(gen, b, h, w, objects, k),
                    lambda n, x: dict(zip(("seg", "vectors"), n(x["rgb"]))),
                    lambda n, x: keypoint_loss(n, x, lambda_pv), grad_keys, "eval", loss_mode,
                    adam_lr=ADAM_LR)
    save(name, entries, dict(meta, objects=objects, keypoints=k, lambda_pv=lambda_pv), ref)


def keypoint_nets():
    # Four keypoints (PnP's least) and 32x32 frames keep the per-pixel
    # targets small.
    keypoint_net("keypoint_voting_pyramid", keypoint.Pyramid(2, 16, 16, 4),
                 ["design.backbone.stem.conv.weight", "design.backbone.stages.0.blocks.1.conv2.weight",
                  "design.down.2.conv.weight", "design.levels.0.bn.weight", "design.up.0.up.weight",
                  "design.up.1.up.bias", "head.weight", "head.bias"],
                 {"pyramid_width": 16, "decoder_width": 16}, 2, 32, 32, "train")
    widths = [32, 16, 16, 8, 8]
    # Train-mode batch norm over two frames' dilated ResNet-18 loses three
    # digits of the loss in float32: eval-mode loss terms.
    keypoint_net("keypoint_voting_pvnet", keypoint.Pvnet(2, widths, 4),
                 ["design.backbone.conv1.weight", "design.backbone.layer2.0.downsample.0.weight",
                  "design.backbone.layer1.1.conv2.weight", "design.stages.0.convs.0.bn.weight",
                  "design.stages.3.convs.0.conv.weight", "head.bias", "head.weight"],
                 {"pvnet_widths": widths}, 2, 32, 40, "eval")


class CleanPvnet(nn.Module):
    """PVNet's ResNet-18 network in clean-pvnet's own module layout (its
    `lib/networks/pvnet/resnet18.py`, written again here): the attribute
    names, and so the state-dict keys and shapes, of its released
    checkpoints. `resnet18_8s` is its ResNet-18 at output stride 8 (every
    block of layer3 and layer4 dilated) whose `fc` is the 3x3 Conv-BN-ReLU;
    `conv8s`, `conv4s`, `conv2s` and `convraw` run on the concatenation of
    the upsampled map and a skip, `convraw`'s last 1x1 convolution giving
    the classes then the vectors."""

    def __init__(self, ver_dim, seg_dim, fcdim=256, s8dim=128, s4dim=64, s2dim=32, raw_dim=32):
        super().__init__()
        self.seg_dim = seg_dim
        r = keypoint.ResNet18Os8()
        r.fc = nn.Sequential(nn.Conv2d(512, fcdim, 3, 1, 1, bias=False), nn.BatchNorm2d(fcdim), nn.ReLU())
        self.resnet18_8s = r

        def cbl(cin, cout):
            return [nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.LeakyReLU(0.1)]

        self.conv8s = nn.Sequential(*cbl(128 + fcdim, s8dim))
        self.conv4s = nn.Sequential(*cbl(64 + s8dim, s4dim))
        self.conv2s = nn.Sequential(*cbl(64 + s4dim, s2dim))
        self.convraw = nn.Sequential(*cbl(3 + s2dim, raw_dim), nn.Conv2d(raw_dim, seg_dim + ver_dim, 1))
        self.up = nn.UpsamplingBilinear2d(scale_factor=2)

    def forward(self, x):
        r = self.resnet18_8s
        x2s, x4s, x8s, top = keypoint.os8_taps(r, x)
        xfc = r.fc(top)
        fm = self.up(self.conv8s(torch.cat([xfc, x8s], 1)))
        fm = self.up(self.conv4s(torch.cat([fm, x4s], 1)))
        fm = self.up(self.conv2s(torch.cat([fm, x2s], 1)))
        out = self.convraw(torch.cat([fm, x], 1))
        return out[:, :self.seg_dim], out[:, self.seg_dim:]


def pvnet_released():
    """clean-pvnet's LINEMOD network (2 classes, 9 keypoints), its forward
    outputs only: PyTorch's float32 within 2e-5 of float64 and a 1e-6
    jitter of the input moving no output by more than 1e-4 (as `reference`
    requires)."""
    net = CleanPvnet(ver_dim=18, seg_dim=2).eval()
    entries = fill(net)

    def outputs(dtype, rgb):
        n = copy.deepcopy(net).to(dtype)
        with torch.no_grad():
            seg, vectors = n(rgb.to(dtype))
        return {"eval.seg": seg, "eval.vectors": vectors}

    for seed in range(20):
        rgb = rand(torch.Generator().manual_seed(seed), 1, 3, 48, 64)
        ref = outputs(torch.float64, rgb)
        f32 = outputs(torch.float32, rgb)
        noise = torch.randn(rgb.shape, generator=torch.Generator().manual_seed(99), dtype=torch.float64)
        jit = outputs(torch.float64, rgb.double() * (1 + 1e-6 * noise))
        e32 = max(rel(f32[k], ref[k]) for k in ref)
        ejit = max(rel(jit[k], ref[k]) for k in ref)
        if e32 < 2e-5 and ejit < 1e-4:
            save("pvnet_released", entries, {"keypoints": 9, "objects": 1},
                 (seed, {"rgb": rgb}, ref, ("eval", "eval"), (e32, ejit)))
            container(net)
            return
        print(f"  seed {seed}: float32 {e32:.1e}, jitter {ejit:.1e}: skipped")
    raise SystemExit("no well-conditioned input")


def container(net):
    """`pvnet_checkpoint.pth`: a checkpoint as clean-pvnet's trainer saves
    it (`net`, `optim`, `scheduler`, `recorder`, `epoch`), its `net` cut to
    the stem so that the file stays small."""
    stem = {k: v.clone() for k, v in net.state_dict().items()
            if k.startswith(("resnet18_8s.conv1.", "resnet18_8s.bn1."))}
    # The optimiser's state, from one step on a copy of the stem.
    params = [p for k, p in copy.deepcopy(net).named_parameters() if k in stem]
    optim = torch.optim.Adam(params, lr=1e-3)
    for p in params:
        p.grad = torch.ones_like(p)
    optim.step()
    scheduler = torch.optim.lr_scheduler.MultiStepLR(optim, milestones=[20, 40, 60], gamma=0.5)
    torch.save({"net": stem, "optim": optim.state_dict(), "scheduler": scheduler.state_dict(),
                "recorder": {"step": 100}, "epoch": 239}, os.path.join(OUT, "pvnet_checkpoint.pth"))


def center_batch(gen, b, h, w, objects, m):
    """One square instance of each object per image: its pixels' unit
    directions to its projected centre, its depth and quaternion; the
    instances' rays, translations and model points (the first symmetric)."""
    labels = torch.zeros(b, h, w, dtype=torch.long)
    pixel_instance = torch.full((b, h, w), -1, dtype=torch.long)
    dirs, depth, quats = torch.zeros(b, 2, h, w), torch.zeros(b, 1, h, w), torch.zeros(b, 4, h, w)
    rays, trans, gtq, sym = [], [], [], []
    fx, cx, cy = 60.0, w / 2, h / 2
    ys, xs = torch.meshgrid(torch.arange(h).float(), torch.arange(w).float(), indexing="ij")
    for i in range(b):
        for obj in range(1, objects + 1):
            size = h // 3
            y0 = int(torch.randint(0, h - size, (1,), generator=gen))
            x0 = (obj - 1) * (w // objects) + int(torch.randint(0, w // objects - size, (1,), generator=gen))
            c = torch.tensor([x0 + size / 2, y0 + size / 2]) + torch.rand(2, generator=gen) - 0.5
            z = 0.5 + 0.4 * float(torch.rand(1, generator=gen))
            q = torch.randn(4, generator=gen)
            q = q / q.norm()
            sl = (i, slice(y0, y0 + size), slice(x0, x0 + size))
            labels[sl] = obj
            pixel_instance[sl] = len(rays)
            d = torch.stack([c[0] - xs[sl[1:]], c[1] - ys[sl[1:]]])
            dirs[i, :, sl[1], sl[2]] = d / d.norm(dim=0, keepdim=True).clamp_min(1e-6)
            depth[i, 0, sl[1], sl[2]] = z
            quats[i, :, sl[1], sl[2]] = q.view(4, 1, 1)
            ray = torch.tensor([(c[0] - cx) / fx, (c[1] - cy) / fx, 1.0])
            rays.append(ray)
            trans.append(ray * z)
            gtq.append(q)
            sym.append(obj == 1)
    mask = (labels > 0).float().unsqueeze(1)
    cls = (labels - 1).clamp(min=0).unsqueeze(1)
    fg = labels.unsqueeze(1) > 0
    zero = torch.zeros(1, dtype=torch.long)
    n = len(rays)
    return {"rgb": rand(gen, b, 3, h, w), "labels": labels, "mask": mask,
            "direction_channels": torch.where(fg, cls * 2 + torch.arange(2).view(1, -1, 1, 1), zero),
            "depth_channel": torch.where(fg, cls, zero),
            "quaternion_channels": torch.where(fg, cls * 4 + torch.arange(4).view(1, -1, 1, 1), zero),
            "directions": dirs, "depth": depth, "quaternions": quats,
            "pixel_instance": pixel_instance.view(-1),
            "instance_quaternions": torch.stack(gtq), "instance_translations": torch.stack(trans),
            "instance_rays": torch.stack(rays),
            "instance_points": (torch.rand(n, m, 3, generator=gen) - 0.5) * 0.1,
            "instance_symmetric": torch.tensor(sym, dtype=torch.long)}


def center_loss(n, x, gamma=100.0, eps=1e-4):
    """posekit's centre-voting task (Eq. 6): cross-entropy, L_T (smooth-L1
    directions and depth over the foreground) and the shape-match loss on
    each instance's pose aggregated from its pixels (quaternions weighted
    by the detached probability of the true class and sign-aligned to the
    truth, the depth averaged); QLoss beside it."""
    seg, dirs, depth, q = n(x["rgb"])
    mask = x["mask"]
    count = mask.sum().clamp(min=1)
    ce = F.cross_entropy(seg, x["labels"])
    d = dirs.gather(1, x["direction_channels"])
    z = depth.gather(1, x["depth_channel"])
    lt = (center.smooth_l1((d - x["directions"]) * mask).sum()
          + center.smooth_l1((z - x["depth"]) * mask).sum()) / count
    qg = q.gather(1, x["quaternion_channels"])
    dot = (qg * x["quaternions"]).sum(1, keepdim=True)
    qloss = (torch.log(1 + eps - dot.abs()) * mask).sum() / count
    probs = seg.softmax(1).gather(1, x["labels"].unsqueeze(1)).detach()
    sign = dot.detach().sign()
    sign = sign + (sign == 0).to(sign.dtype)
    weighted = qg * probs * sign
    inst = x["pixel_instance"]
    count_i = int(x["instance_rays"].shape[0])
    assign = torch.zeros(count_i, inst.numel(), dtype=q.dtype)
    valid = inst >= 0
    assign[inst[valid], torch.arange(inst.numel())[valid]] = 1
    flat = lambda t: t.transpose(0, 1).reshape(t.shape[1], -1).transpose(0, 1)
    qs = assign @ flat(weighted)
    pred_q = qs / (qs.square().sum(1, keepdim=True) + 1e-12).sqrt()
    zi = (assign @ flat(z)) / assign.sum(1, keepdim=True).clamp(min=1)
    pred_t = x["instance_rays"] * zi
    pts = x["instance_points"]
    pred = torch.einsum("nij,nmj->nmi", densefusion.quat_to_rot(pred_q), pts) + pred_t.unsqueeze(1)
    gt = (torch.einsum("nij,nmj->nmi", densefusion.quat_to_rot(x["instance_quaternions"]), pts)
          + x["instance_translations"].unsqueeze(1))
    per = []
    for i in range(count_i):
        if x["instance_symmetric"][i]:
            with torch.no_grad():
                idx = torch.cdist(pred[i], gt[i]).argmin(1)
            per.append((pred[i] - gt[i][idx]).square().sum(1).sum() / (2 * pts.shape[1]))
        else:
            per.append((pred[i] - gt[i]).square().sum(1).sum() / (2 * pts.shape[1]))
    rotation = torch.stack(per).mean()
    return {"seg": ce, "translation": lt, "rotation": rotation, "rotation_qloss": qloss,
            "total": ce + lt + gamma * rotation}


def center_net():
    objects, width, repeats, decoder, b, h, w, m = 2, 16, 1, (16, 8), 2, 32, 64, 30
    net = center.CenterVoting("b0", objects, width, repeats, decoder, 32, stochastic_depth=0.0)
    entries = fill(net)

    def evaluate(n, x):
        return dict(zip(("seg", "directions", "depth", "quaternions"), n(x["rgb"])))

    # P7 is 1x1: train-mode batch norm there normalises two values.
    ref = reference(net, lambda gen: center_batch(gen, b, h, w, objects, m), evaluate, center_loss,
                    ["backbone.features.0.0.weight", "backbone.features.4.1.block.1.0.weight",
                     "backbone.features.6.0.block.2.fc1.weight", "laterals.2.conv.weight",
                     "bifpn.0.td_weights.1", "bifpn.0.out_convs.3.depthwise.conv.weight",
                     "up.0.up.weight", "tail.2.pointwise.bn.weight", "seg_head.weight",
                     "pose_head.weight", "pose_head.bias"], "eval", "eval")
    save("center_voting", entries,
         {"objects": objects, "bifpn_width": width, "bifpn_repeats": repeats,
          "decoder_widths": list(decoder), "pad_multiple": 32, "gamma": 100.0}, ref)


def multitask_net():
    cfg = dict(multitask.CONFIGS["cpu_tiny_b32"][0])
    b, h, w = 2, 64, 96
    net = multitask.MultiTaskVgg(**cfg)
    entries = fill(net)
    wt, wq = torch.tensor([0.5, 1.0, 2.0]), torch.tensor([1.0, 0.5, 0.25, 2.0])

    def inputs(gen):
        ys, xs = torch.meshgrid(torch.arange(h).float(), torch.arange(w).float(), indexing="ij")
        masks = []
        for _ in range(b):
            cy, cx = h * (0.3 + 0.4 * torch.rand(2, generator=gen))
            masks.append((((ys - cy) / (0.25 * h)) ** 2 + ((xs - cx) / (0.2 * w)) ** 2 <= 1).float())
        mask = torch.stack(masks).unsqueeze(1)
        q = torch.randn(b, 4, generator=gen)
        return {"rgb": rand(gen, b, 3, h, w), "mask": mask, "target_mask": mask.roll(2, 3),
                "translation": torch.rand(b, 3, generator=gen) * torch.tensor([0.2, 0.2, 1.0]),
                "quaternion": q / q.norm(dim=1, keepdim=True)}

    def loss(n, x):
        """posekit's multi-task loss: per-axis weighted squared errors
        (separate sets, summed over the axes, averaged over the batch) and
        the soft dice (smoothing 1) of the sigmoid mask."""
        t, q, logits = n(x["rgb"], x["mask"])
        lt = ((t - x["translation"]) * wt.to(t.dtype)).square().sum() / b
        lq = ((q - x["quaternion"]) * wq.to(q.dtype)).square().sum() / b
        dice = multitask.dice(torch.sigmoid(logits), x["target_mask"])
        return {"translation": lt, "rotation": lq, "dice": dice, "total": lt + lq + dice}

    ref = reference(net, inputs,
                    lambda n, x: dict(zip(("translation", "quaternion", "mask_logits"),
                                          n(x["rgb"], x["mask"]))),
                    loss, ["vgg.features.0.weight", "vgg.features.7.bias", "vgg.norms.12.weight",
                           "mask_branch.0.conv.weight", "fusion.0.conv.weight", "t_hidden.0.bias",
                           "q_out.weight", "q_out.bias", "decoder.2.conv.weight",
                           "mask_out.conv.bias"], "eval")
    save("multitask_vgg", entries,
         {"translation_weights": wt.tolist(), "rotation_weights": wq.tolist()}, ref)


def three_stream_seg():
    widths, convs, classes, b, h, w = [8, 16, 16], [1, 1, 2], 3, 4, 32, 40
    net = three_stream.ThreeStreamSeg(classes, widths, convs)
    entries = fill(net)
    weights = torch.tensor([0.2, 1.0, 1.5])

    def inputs(gen):
        return {"rgb": rand(gen, b, 3, h, w), "depth": rand(gen, b, 1, h, w),
                "labels": torch.randint(0, classes, (b, h, w), generator=gen)}

    ref = reference(net, inputs, lambda n, x: {"logits": n(x["rgb"], x["depth"])},
                    segmentation_loss(weights, classes),
                    ["rgb_encoder.0.layers.0.conv.weight", "depth_encoder.2.layers.1.bn.weight",
                     "fused_encoder.0.layers.0.conv.weight", "fusion.conv.weight",
                     "cross_modal.1.rgb_gate.conv.weight", "cross_modal.2.depth_gate.conv.bias",
                     "cross_layer_fused.1.gate.conv.weight", "cross_layer_rgb.0.gate.conv.bias",
                     "depth_decoder.1.layers.0.conv.weight", "fused_decoder.2.layers.0.bn.bias",
                     "head.weight", "head.bias"], "eval")
    save("three_stream_seg", entries,
         {"widths": widths, "convs": convs, "classes": classes, "class_weights": weights.tolist()}, ref)


def main():
    torch.manual_seed(0)
    for build in (rgbd_classifier, rgbd_unet, densefusion_net, keypoint_nets, center_net,
                  multitask_net, three_stream_seg, three_stream_pose, densefusion_released,
                  pvnet_released):
        build()


if __name__ == "__main__":
    main()
