#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench rgbd_unet`.

Requirements: Python 3.10+, torch 2.x.
posekit's two-branch RGB-D segmentation U-Net (posekit_models::RgbdUnet)
written again in PyTorch, layer for layer: per branch, stages of two 3x3
Conv-BN-ReLU and a 2x2 ceil-mode max-pool; skips = colour || depth
features of each stage through a refinement residual block; bottleneck
double convolution on the fused pooled features, pyramid pooling (bins 1,
2, 3, 6); decoder stages of bilinear upsampling to the skip's size,
concatenation and two 3x3 Conv-BN-ReLU; a 1x1 head to 8 classes.

Timed on the CPU with PyTorch's default threads, median of 10 runs after
2 warm-ups (the timing helper of scripts/benchutil.py):
- inference on one frame (eval mode, no_grad, arg-max over classes);
- one training step at batch 8: forward, weighted cross-entropy
  (background 0.05, objects 1), backward, Adam.

Configurations: cpu_tiny (widths 8/16/32/64, bottleneck 64, 160x120) and,
with --full, the spec's (64/128/256/512, 1024, 320x240).

Usage: python3 scripts/bench_torch_rgbd_unet.py [--full]
"""
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

from benchutil import measure, measure_inference, wanted
from twin_blocks import ConvNormAct, Ppm, Rrb

CLASSES = 8
BATCH = 8


class DoubleConv(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.convs = nn.ModuleList([ConvNormAct(cin, cout), ConvNormAct(cout, cout)])

    def forward(self, x):
        return self.convs[1](self.convs[0](x))


def double(cin, cout):
    return DoubleConv(cin, cout)


class RgbdUnet(nn.Module):
    def __init__(self, widths, bottleneck, classes=CLASSES):
        super().__init__()
        self.color, self.depth = nn.ModuleList(), nn.ModuleList()
        cc, cd = 3, 1
        for w in widths:
            self.color.append(double(cc, w))
            self.depth.append(double(cd, w))
            cc = cd = w
        self.bottleneck = nn.Sequential(ConvNormAct(2 * widths[-1], bottleneck), ConvNormAct(bottleneck, bottleneck))
        self.ppm = Ppm(bottleneck, bottleneck)
        self.rrbs = nn.ModuleList([Rrb(2 * w, w) for w in widths])
        self.decoder = nn.ModuleList()
        cin = bottleneck
        for w in reversed(widths):
            self.decoder.append(double(cin + w, w))
            cin = w
        self.head = nn.Conv2d(widths[0], classes, 1)

    def forward(self, c, d):
        skips = []
        for sc, sd in zip(self.color, self.depth):
            c, d = sc(c), sd(d)
            skips.append(torch.cat([c, d], 1))
            c = F.max_pool2d(c, 2, ceil_mode=True)
            d = F.max_pool2d(d, 2, ceil_mode=True)
        x = self.ppm(self.bottleneck(torch.cat([c, d], 1)))
        for stage, i in zip(self.decoder, reversed(range(len(skips)))):
            s = self.rrbs[i](skips[i])
            x = F.interpolate(x, size=s.shape[2:], mode="bilinear", align_corners=False)
            x = stage(torch.cat([x, s], 1))
        return self.head(x)


def bench(name, widths, bottleneck, h, w):
    torch.manual_seed(0)
    rgb, depth = torch.randn(BATCH, 3, h, w), torch.randn(BATCH, 1, h, w)
    group = f"rgbd_unet_{name}"
    key = f"{group}/inference_1x{w}x{h}"
    if wanted(key, inference=True):
        net = RgbdUnet(widths, bottleneck).eval()
        one = (rgb[:1], depth[:1])

        def infer():
            with torch.no_grad():
                net(*one).argmax(1)

        inf = measure_inference(key, infer, net, one, runs=10, warmup=2)
        print(f"{group}: inference 1x{w}x{h} {inf[0] * 1e3:.1f} ms (min {inf[1] * 1e3:.1f}, max {inf[2] * 1e3:.1f})")
    key = f"{group}/train_step_{BATCH}x{w}x{h}"
    if wanted(key):
        net = RgbdUnet(widths, bottleneck).train()
        labels = torch.zeros(BATCH, h, w, dtype=torch.long)
        xs = torch.arange(w) * CLASSES // w
        labels[:, h // 4:h // 2, :] = xs
        weight = torch.tensor([0.05] + [1.0] * (CLASSES - 1))
        opt = torch.optim.Adam(net.parameters(), lr=1e-3)

        def step():
            opt.zero_grad(set_to_none=True)
            loss = F.cross_entropy(net(rgb, depth), labels, weight=weight)
            loss.backward()
            opt.step()

        train = measure(step, runs=10, warmup=2, key=key)
        print(f"{group}: train step {BATCH}x{w}x{h} {train[0] * 1e3:.1f} ms "
              f"(min {train[1] * 1e3:.1f}, max {train[2] * 1e3:.1f}); threads {torch.get_num_threads()}")


if __name__ == "__main__":
    bench("cpu_tiny", [8, 16, 32, 64], 64, 120, 160)
    if "--full" in sys.argv[1:]:
        bench("full", [64, 128, 256, 512], 1024, 240, 320)
