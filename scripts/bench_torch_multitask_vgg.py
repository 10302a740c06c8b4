#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench multitask_vgg`.

Requirements: Python 3.10+, torch 2.x.
posekit's multi-task VGG16 pose network (posekit_models::MultiTaskVgg)
written again in PyTorch, layer for layer:
- VGG16's 13 convolutions (3x3, bias; batch norm before each ReLU when
  `bn`), 2x2 max pooling between the five blocks and after the last;
- the mask branch: 11x11/4, 7x7/4, 3x3/2 Conv(-BN)-ReLU from the 1-channel
  mask, average-pooled onto pool5's grid when the sizes differ, and
  concatenated with pool5;
- the fusion 3x3 Conv(-BN)-ReLU, an adaptive average pool to the grid, and
  separate FC heads (one hidden layer of `fc` with ReLU, then 3 and 4
  outputs);
- the mask decoder: five 3x3 Conv(-BN)-ReLU stages, each after a nearest
  resize to conv5, conv4, conv3, conv2 and conv1's size, and a 1x1 conv to
  one logit.

The loss is the per-axis weighted squared error of translation and
quaternion (uniform weights) plus the soft dice of the sigmoid mask; the
optimiser Keras' RMSprop (rho 0.9, eps 1e-7). Inputs: random images, a
centred elliptical mask.

Timed on the CPU with PyTorch's default threads, median of 10 runs after 2
warm-ups (scripts/benchutil.py), for cpu_tiny (trunk at 1/8 width with
batch norm, mask branch 8/16/32, fusion 64, grid 3x4, FC 256, decoder
32/16/8/8/8, 160x120, batch 32) and the paper's sizes (full width, no batch
norm, 64/128/256, 512, grid 1x1, FC 2048, decoder 512/256/128/64/32,
640x480, batch 1): inference (eval mode, no_grad) and one training step.

Usage: python3 scripts/bench_torch_multitask_vgg.py
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from benchutil import measure, measure_inference, wanted
from twin_blocks import ConvNormAct

VGG16 = [2, 2, 3, 3, 3]
WIDTHS = [64, 128, 256, 512, 512]


class Vgg(nn.Module):
    """VGG16's convolutions as posekit holds them: `features` the 13
    convolutions (torchvision's VGG keeps their bias under batch norm),
    `norms` their batch norms."""

    def __init__(self, divisor, bn):
        super().__init__()
        convs, norms, c = [], [], 3
        for n, w in zip(VGG16, WIDTHS):
            w //= divisor
            for i in range(n):
                convs.append(nn.Conv2d(c, w, 3, 1, 1))
                norms.append(nn.BatchNorm2d(w) if bn else nn.Identity())
                c = w
        self.features = nn.ModuleList(convs)
        self.norms = nn.ModuleList(norms) if bn else None
        self.out_channels = c

    def forward(self, x):
        """The last activation of each of the five blocks."""
        taps, i = [], 0
        for block, n in enumerate(VGG16):
            if block > 0:
                x = F.max_pool2d(x, 2)
            for _ in range(n):
                x = self.features[i](x)
                if self.norms is not None:
                    x = self.norms[i](x)
                x = F.relu(x, inplace=True)
                i += 1
            taps.append(x)
        return taps


class MultiTaskVgg(nn.Module):
    def __init__(self, divisor, vgg_bn, bn, mask_widths, fusion, grid, fc, decoder):
        super().__init__()
        self.vgg = Vgg(divisor, vgg_bn)
        c = self.vgg.out_channels
        m, branch = 1, []
        for k, w, s in zip((11, 7, 3), mask_widths, (4, 4, 2)):
            branch.append(ConvNormAct(m, w, k, s, bn))
            m = w
        self.mask_branch = nn.ModuleList(branch)
        self.fusion = nn.ModuleList([ConvNormAct(c + m, fusion, 3, 1, bn)])
        self.grid = grid
        flat = fusion * grid[0] * grid[1]
        self.t_hidden = nn.ModuleList([nn.Linear(flat, fc)])
        self.q_hidden = nn.ModuleList([nn.Linear(flat, fc)])
        self.t_out, self.q_out = nn.Linear(fc, 3), nn.Linear(fc, 4)
        dec, d = [], fusion
        for w in decoder:
            dec.append(ConvNormAct(d, w, 3, 1, bn))
            d = w
        self.decoder = nn.ModuleList(dec)
        self.mask_out = nn.Module()
        self.mask_out.conv = nn.Conv2d(d, 1, 1)

    def forward(self, rgb, mask):
        taps = self.vgg(rgb)
        pool5 = F.max_pool2d(taps[-1], 2)
        m = mask
        for conv in self.mask_branch:
            m = conv(m)
        if m.shape[-2:] != pool5.shape[-2:]:
            m = F.adaptive_avg_pool2d(m, pool5.shape[-2:])
        x = self.fusion[0](torch.cat([pool5, m], 1))
        d = x
        for stage, tap in zip(self.decoder, reversed(taps)):
            d = stage(F.interpolate(d, size=tap.shape[-2:], mode="nearest"))
        logits = self.mask_out.conv(d)
        v = F.adaptive_avg_pool2d(x, self.grid).flatten(1)
        t = self.t_out(F.relu(self.t_hidden[0](v)))
        q = self.q_out(F.relu(self.q_hidden[0](v)))
        return t, q, logits


CONFIGS = {
    "cpu_tiny_b32": (dict(divisor=8, vgg_bn=True, bn=True, mask_widths=(8, 16, 32), fusion=64,
                          grid=(3, 4), fc=256, decoder=(32, 16, 8, 8, 8)), 32, 120, 160),
    "paper_640x480_b1": (dict(divisor=1, vgg_bn=False, bn=False, mask_widths=(64, 128, 256), fusion=512,
                              grid=(1, 1), fc=2048, decoder=(512, 256, 128, 64, 32)), 1, 480, 640),
}


def inputs(b, h, w):
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")
    ell = (((ys - h / 2) / (0.2 * h)) ** 2 + ((xs - w / 2) / (0.2 * w)) ** 2 <= 1).float()
    mask = ell.expand(b, 1, h, w).contiguous()
    q = torch.randn(b, 4)
    return torch.randn(b, 3, h, w), mask, torch.rand(b, 3), q / q.norm(dim=1, keepdim=True)


def dice(probs, target, smooth=1.0):
    p, g = probs.flatten(1), target.flatten(1)
    return (1 - (2 * (p * g).sum(1) + smooth) / (p.sum(1) + g.sum(1) + smooth)).mean()


def main():
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    for name, (cfg, b, h, w) in CONFIGS.items():
        rgb, mask, t, q = inputs(b, h, w)
        key = f"multitask_vgg_inference_flex/{name}"
        if wanted(key, inference=True):
            net = MultiTaskVgg(**cfg).eval()

            def infer():
                with torch.no_grad():
                    return net(rgb, mask)

            med, lo, hi = measure_inference(key, infer, net, (rgb, mask), runs=10, warmup=2)
            print(f"inference {name}: {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")
        key = f"multitask_vgg_train_step_flex/{name}"
        if not wanted(key):
            continue
        net = MultiTaskVgg(**cfg).train()
        opt = torch.optim.RMSprop(net.parameters(), lr=1e-3, alpha=0.9, eps=1e-7)
        wt, wq = torch.full((3,), 1 / 3), torch.full((4,), 0.25)

        def step():
            opt.zero_grad()
            pt, pq, logits = net(rgb, mask)
            lt = ((pt - t) * wt).square().sum() / b
            lq = ((pq - q) * wq).square().sum() / b
            (100 * lt + 100 * lq + dice(torch.sigmoid(logits), mask)).backward()
            opt.step()

        med, lo, hi = measure(step, runs=10, warmup=2, key=key)
        print(f"train step {name}: {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")

if __name__ == "__main__":
    main()
