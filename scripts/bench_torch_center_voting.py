#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench center_voting`.

Requirements: Python 3.10+, torch 2.x, torchvision.
posekit's centre-voting network (posekit_models::CenterVoting) written
again in PyTorch, layer for layer:
- torchvision's EfficientNet features without the 1x1 head (posekit's
  backbone loads those weights key for key), tapped after stages 2, 3, 5
  and 7 (strides 4, 8, 16, 32);
- 1x1 Conv-BN laterals to the BiFPN width for C2..C5 and a fifth on C5
  pooled (3x3/2 max pool) to P6, P7 = P6 pooled;
- BiFPN layers over P2..P7: fast normalised fusion (ReLU'd weights,
  eps 1e-4), SiLU, then a depthwise 3x3 (bias) and a pointwise 1x1 + BN;
  nearest resizing top-down, 3x3/2 max pooling bottom-up;
- every level resized to P2 (bilinear) and concatenated, two 4x4 stride-2
  transposed convolutions with BN and SiLU, three separable blocks
  (depthwise 3x3 with bias, pointwise 1x1 + BN + SiLU), 1x1 heads to K + 1
  classes and 7K pose channels (2K directions, K depths, 4K quaternions,
  normalised per class).

The training steps are cpu_tiny's (B0, BiFPN 64 x 3, decoder 64 -> 32,
160x128, batch 8, seven classes) and the paper's sizes' (B4, BiFPN
224 x 7, decoder 256 -> 128, 640x480 padded to 640x512, batch 1, seven
classes), with the QLoss rotation term:
cross-entropy + masked smooth-L1 on each pixel's class directions and
depth + mean over the foreground of log(1e-4 + 1 - |q.q*|), SGD 1e-3 with
momentum 0.9. (posekit's bench times the same step with QLoss and with
its default shape-match loss; the ratio is taken on QLoss.) Targets are
random: a class per pixel (one in four an object), unit directions,
depths near 0.7 m, unit quaternions.

Timed on the CPU with PyTorch's default threads, median of 10 runs after
2 warm-ups (scripts/benchutil.py): the forward pass at 480x640 (padded to
512x640), batch 1, eight classes, eval mode, no_grad, for B0 (BiFPN
64 x 3) and B4 (224 x 7) with the default decoder 256 -> 128; and the
training steps.

Usage: python3 scripts/bench_torch_center_voting.py [forward|train]
"""
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision

from benchutil import measure, measure_inference, wanted

EPS = 1e-4


class Named(nn.Module):
    """A convolution (and its batch norm) under posekit's field names
    (`conv`, `bn`): the twin names its modules as posekit does, so its state
    dict loads into posekit's network as it is (torchvision's EfficientNet
    keys under `backbone.` aside)."""

    def __init__(self, conv, bn=None):
        super().__init__()
        self.conv = conv
        self.bn = bn

    def forward(self, x):
        x = self.conv(x)
        return self.bn(x) if self.bn is not None else x


class Separable(nn.Module):
    def __init__(self, c, act):
        super().__init__()
        self.depthwise = Named(nn.Conv2d(c, c, 3, 1, 1, groups=c, bias=True))
        self.pointwise = Named(nn.Conv2d(c, c, 1, bias=False), nn.BatchNorm2d(c))
        self.act = act

    def forward(self, x):
        h = self.pointwise(self.depthwise(x))
        return F.silu(h) if self.act else h


def fuse(w, xs):
    w = F.relu(w)
    acc = sum(x * w[i] for i, x in enumerate(xs))
    return acc / (w.sum() + EPS)


class BiFpn(nn.Module):
    def __init__(self, c, n=6):
        super().__init__()
        self.n = n
        self.td_convs = nn.ModuleList([Separable(c, False) for _ in range(n - 1)])
        self.td_weights = nn.ParameterList([nn.Parameter(torch.ones(2)) for _ in range(n - 1)])
        self.out_convs = nn.ModuleList([Separable(c, False) for _ in range(n - 1)])
        self.out_weights = nn.ParameterList(
            [nn.Parameter(torch.ones(2 if i == n - 2 else 3)) for i in range(n - 1)])

    def forward(self, inputs):
        n = self.n
        td = list(inputs)
        for k, i in enumerate(reversed(range(n - 1))):
            up = F.interpolate(td[i + 1], size=inputs[i].shape[-2:], mode="nearest")
            td[i] = self.td_convs[k](F.silu(fuse(self.td_weights[k], [inputs[i], up])))
        out = [td[0]]
        for i in range(1, n):
            down = F.max_pool2d(out[i - 1], 3, 2, 1)
            if down.shape[-2:] != inputs[i].shape[-2:]:
                down = F.interpolate(down, size=inputs[i].shape[-2:], mode="nearest")
            rest = [down] if i == n - 1 else [td[i], down]
            out.append(self.out_convs[i - 1](F.silu(fuse(self.out_weights[i - 1], [inputs[i]] + rest))))
        return out


class Up(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.up = nn.ConvTranspose2d(cin, cout, 4, 2, 1)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x):
        return F.silu(self.bn(self.up(x)))


class CenterVoting(nn.Module):
    def __init__(self, variant, objects, width, repeats, decoder, pad, stochastic_depth=0.2):
        super().__init__()
        net = getattr(torchvision.models, f"efficientnet_{variant}")(
            weights=None, stochastic_depth_prob=stochastic_depth)
        self.backbone = nn.Module()
        self.backbone.features = net.features[:8]
        chans = [self.backbone.features[i][-1].out_channels if i > 0 else 0 for i in range(8)]
        c2, c3, c4, c5 = chans[2], chans[3], chans[5], chans[7]

        def lateral(cin):
            return Named(nn.Conv2d(cin, width, 1, bias=False), nn.BatchNorm2d(width))

        self.laterals = nn.ModuleList([lateral(c) for c in (c2, c3, c4, c5, c5)])
        self.bifpn = nn.Sequential(*[BiFpn(width) for _ in range(repeats)])
        self.up = nn.Sequential(Up(6 * width, decoder[0]), Up(decoder[0], decoder[1]))
        self.tail = nn.Sequential(*[Separable(decoder[1], True) for _ in range(3)])
        self.seg_head = nn.Conv2d(decoder[1], objects + 1, 1)
        self.pose_head = nn.Conv2d(decoder[1], 7 * objects, 1)
        self.objects, self.pad = objects, pad

    def forward(self, x):
        b, _, h, w = x.shape
        hp, wp = -(-h // self.pad) * self.pad, -(-w // self.pad) * self.pad
        if (hp, wp) != (h, w):
            x = F.pad(x, (0, wp - w, 0, hp - h))
        taps, t = [], x
        for i, stage in enumerate(self.backbone.features):
            t = stage(t)
            if i in (2, 3, 5, 7):
                taps.append(t)
        p6 = F.max_pool2d(self.laterals[4](taps[3]), 3, 2, 1)
        p7 = F.max_pool2d(p6, 3, 2, 1)
        levels = [lat(c) for lat, c in zip(self.laterals, taps)] + [p6, p7]
        levels = self.bifpn(levels)
        size = levels[0].shape[-2:]
        f = torch.cat([F.interpolate(p, size=size, mode="bilinear", align_corners=False) for p in levels], 1)
        f = self.tail(self.up(f))
        seg = self.seg_head(f)[:, :, :h, :w]
        pose = self.pose_head(f)[:, :, :h, :w]
        k = self.objects
        dirs, depth = pose[:, :2 * k], pose[:, 2 * k:3 * k]
        raw = pose[:, 3 * k:].reshape(b, k, 4, h, w)
        q = (raw / (raw.square().sum(2, keepdim=True) + 1e-12).sqrt()).reshape(b, 4 * k, h, w)
        return seg, dirs, depth, q


def smooth_l1(x):
    a = x.abs()
    return torch.where(a < 1, 0.5 * x * x, a - 0.5)


def train_step_fn(objects=7, batch=8, h=128, w=160, variant="b0", width=64, repeats=3, decoder=(64, 32), pad=32):
    torch.manual_seed(3)
    net = CenterVoting(variant, objects, width, repeats, decoder, pad).train()
    opt = torch.optim.SGD(net.parameters(), lr=1e-3, momentum=0.9)
    x = torch.randn(batch, 3, h, w)
    labels = torch.where(torch.rand(batch, h, w) < 0.25,
                         torch.randint(1, objects + 1, (batch, h, w)), torch.zeros(batch, h, w, dtype=torch.long))
    mask = (labels > 0).float().unsqueeze(1)
    cls = (labels - 1).clamp(min=0).unsqueeze(1)
    dch = cls * 2 + torch.arange(2).view(1, -1, 1, 1)
    zch = cls
    qch = cls * 4 + torch.arange(4).view(1, -1, 1, 1)
    angle = torch.rand(batch, 1, h, w) * 6.2832
    dirs_t = torch.cat([angle.cos(), angle.sin()], 1)
    depth_t = 0.5 + 0.4 * torch.rand(batch, 1, h, w)
    q_t = torch.randn(batch, 4, h, w)
    q_t = q_t / q_t.norm(dim=1, keepdim=True)

    def step():
        opt.zero_grad()
        seg, dirs, depth, q = net(x)
        count = mask.sum().clamp(min=1)
        ce = F.cross_entropy(seg, labels)
        lt = (smooth_l1((dirs.gather(1, dch) - dirs_t) * mask).sum()
              + smooth_l1((depth.gather(1, zch) - depth_t) * mask).sum()) / count
        dot = (q.gather(1, qch) * q_t).sum(1, keepdim=True).abs()
        lr = (torch.log(1 + EPS - dot) * mask).sum() / count
        (ce + lt + lr).backward()
        opt.step()

    return step


def main():
    which = sys.argv[1:] or ["forward", "train"]
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    torch.manual_seed(0)
    if "forward" in which:
        x = torch.randn(1, 3, 480, 640)
        for name, variant, width, repeats in (("b0", "b0", 64, 3), ("b4", "b4", 224, 7)):
            key = f"center_voting_forward_480x640_flex/{name}"
            if not wanted(key, inference=True):
                continue
            net = CenterVoting(variant, 8, width, repeats, (256, 128), 128).eval()

            def infer():
                with torch.no_grad():
                    return net(x)

            med, lo, hi = measure_inference(key, infer, net, (x,), runs=10, warmup=2)
            print(f"forward 480x640 {name}: {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")
    if "train" in which:
        key = "center_voting_cpu_tiny_b8_flex/train_step_qloss"
        if wanted(key):
            med, lo, hi = measure(train_step_fn(), runs=10, warmup=2, key=key)
            print(f"cpu_tiny train step b8 160x128 (QLoss): {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")
        key = "center_voting_paper_640x480_b1_flex/train_step_qloss"
        if wanted(key):
            step = train_step_fn(batch=1, h=480, w=640, variant="b4", width=224, repeats=7, decoder=(256, 128), pad=128)
            med, lo, hi = measure(step, runs=10, warmup=2, key=key)
            print(f"paper train step b1 640x480 B4 (QLoss): {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")

if __name__ == "__main__":
    main()
