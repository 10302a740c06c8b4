#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench ssd`.

Requirements: Python 3.10+, torch 2.x, torchvision 0.2x.
The CPU configuration of the Rust benchmark (`SsdRun::cpu_tiny`): SSD300
in torchvision's layout at width/8 with batch norm after every convolution
of the base and the extras (as posekit's `batch_norm = true`), 7 classes
with the background, torchvision's default boxes, box coder and
post-processing. Timed on the CPU with PyTorch's default threads, median
of 10 runs after 2 warm-ups (the timing helper of bench_torch_resnet18.py):

- tiled detection of one 1280x960 frame: 20 tiles of 300x300 in one batch
  (eval mode, no_grad), torchvision's `postprocess_detections` per tile,
  and a class-aware NMS over the mapped-back boxes;
- one training step at batch 8: forward, the multibox loss (smooth L1 over
  the positives, cross-entropy over positives and 3:1 hard negatives, one
  prior in 50 positive as in the Rust benchmark), backward, Adam.

With --full, also torchvision's full-width SSD300 (no batch norm), the
Rust benchmark's `POSEKIT_BENCH_FULL=1` configuration.

Usage: python3 scripts/bench_torch_ssd.py [--full]
"""
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision
from torchvision.models.detection.anchor_utils import DefaultBoxGenerator
from torchvision.models.detection.ssd import SSD

from benchutil import measure_inference, measure_ms, wanted

CLASSES = 7


class Extractor(nn.Module):
    """posekit's SsdVggBase + extras at width / div, with batch norm when bn."""

    def __init__(self, div, bn):
        super().__init__()
        w = lambda n: n // div  # noqa: E731

        def conv(cin, cout, k, **kw):
            norm = [nn.BatchNorm2d(cout)] if bn else []
            return [nn.Conv2d(cin, cout, k, **kw), *norm, nn.ReLU(inplace=True)]

        layers, c = [], 3
        for v in [64, 64, "M", 128, 128, "M", 256, 256, 256, "C", 512, 512, 512]:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            elif v == "C":
                layers.append(nn.MaxPool2d(2, 2, ceil_mode=True))
            else:
                layers += conv(c, w(v), 3, padding=1)
                c = w(v)
        self.features = nn.Sequential(*layers)
        self.scale_weight = nn.Parameter(torch.ones(w(512)) * 20)
        self.conv5 = nn.Sequential(nn.MaxPool2d(2, 2), *conv(c, w(512), 3, padding=1),
                                   *conv(w(512), w(512), 3, padding=1), *conv(w(512), w(512), 3, padding=1),
                                   nn.MaxPool2d(3, 1, 1), *conv(w(512), w(1024), 3, padding=6, dilation=6),
                                   *conv(w(1024), w(1024), 1))
        self.extra = nn.ModuleList([
            nn.Sequential(*conv(w(1024), w(256), 1), *conv(w(256), w(512), 3, padding=1, stride=2)),
            nn.Sequential(*conv(w(512), w(128), 1), *conv(w(128), w(256), 3, padding=1, stride=2)),
            nn.Sequential(*conv(w(256), w(128), 1), *conv(w(128), w(256), 3)),
            nn.Sequential(*conv(w(256), w(128), 1), *conv(w(128), w(256), 3)),
        ])

    def forward(self, x):
        x = self.features(x)
        out = [self.scale_weight.view(1, -1, 1, 1) * F.normalize(x)]
        x = self.conv5(x)
        out.append(x)
        for block in self.extra:
            x = block(x)
            out.append(x)
        return {str(i): v for i, v in enumerate(out)}


def model(div, bn):
    anchors = DefaultBoxGenerator(
        [[2], [2, 3], [2, 3], [2, 3], [2], [2]],
        scales=[0.07, 0.15, 0.33, 0.51, 0.69, 0.87, 1.05],
        steps=[8, 16, 32, 64, 100, 300],
    )
    return SSD(Extractor(div, bn), anchors, (300, 300), CLASSES,
               image_mean=[0.48235, 0.45882, 0.40784],
               image_std=[1.0 / 255.0, 1.0 / 255.0, 1.0 / 255.0])


def multibox(loc, conf, loc_t, labels):
    ce = F.cross_entropy(conf.reshape(-1, CLASSES), labels.reshape(-1), reduction="none").view(labels.shape)
    pos = labels > 0
    n_pos = pos.sum(1, keepdim=True)
    neg_loss = ce.clone()
    neg_loss[pos] = -float("inf")
    _, idx = neg_loss.sort(1, descending=True)
    neg = idx.sort(1)[1] < 3 * n_pos
    n = max(1, int(n_pos.sum()))
    loc_l = F.smooth_l1_loss(loc[pos], loc_t[pos], reduction="sum")
    return (ce[pos].sum() + ce[neg].sum() + loc_l) / n


def main():
    configs = [("cpu_tiny", 8, True)]
    if "--full" in sys.argv[1:]:
        configs.append(("full", 1, False))
    for name, div, bn in configs:
        bench(name, div, bn)


class TileNetwork(nn.Module):
    """The network part of tiled detection (normalisation, backbone, heads),
    what ONNX Runtime times; anchors, decoding and NMS stay on the host."""

    def __init__(self, net):
        super().__init__()
        self.net = net
        self.register_buffer("mean", torch.tensor(net.transform.image_mean).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(net.transform.image_std).view(1, 3, 1, 1))

    def forward(self, tiles):
        head = self.net.head(list(self.net.backbone((tiles - self.mean) / self.std).values()))
        return head["bbox_regression"], head["cls_logits"]


def bench(name, div, bn):
    torch.manual_seed(0)
    group = f"ssd300_{name}"
    key = f"{group}/tiled_detection_960x1280"
    if wanted(key, inference=True):
        net = model(div, bn)
        net.eval()
        frame = torch.rand(3, 960, 1280)
        xs = [0, 245, 490, 735, 980]
        ys = [0, 220, 440, 660]
        tiles = torch.stack([frame[:, y:y + 300, x:x + 300] for y in ys for x in xs])

        @torch.no_grad()
        def tiled():
            images = (tiles - torch.tensor(net.transform.image_mean).view(1, 3, 1, 1)) / torch.tensor(
                net.transform.image_std).view(1, 3, 1, 1)
            feats = list(net.backbone(images).values())
            head = net.head(feats)
            image_list = torchvision.models.detection.image_list.ImageList(images, [(300, 300)] * len(xs) * len(ys))
            anchors = net.anchor_generator(image_list, feats)
            dets = net.postprocess_detections(head, anchors, image_list.image_sizes)
            boxes, scores, labels = [], [], []
            for i, d in enumerate(dets):
                off = torch.tensor([xs[i % 5], ys[i // 5]] * 2, dtype=torch.float32)
                boxes.append(d["boxes"] + off)
                scores.append(d["scores"])
                labels.append(d["labels"])
            keep = torchvision.ops.batched_nms(torch.cat(boxes), torch.cat(scores), torch.cat(labels), 0.45)
            return keep.numel()

        med, lo, hi = measure_inference(key, tiled, TileNetwork(net), (tiles,), runs=10, warmup=2)
        print(f"{name} tiled detection 1280x960 (20 tiles): {med * 1e3:.0f} ms [{lo * 1e3:.0f}, {hi * 1e3:.0f}]")

    key = f"{group}/train_step_batch8"
    if not wanted(key):
        return
    net = model(div, bn)
    net.train()
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)
    images = torch.rand(8, 3, 300, 300)
    loc_t = torch.randn(8, 8732, 4)
    labels = torch.zeros(8, 8732, dtype=torch.long)
    labels.view(-1)[::50] = 2

    def step():
        opt.zero_grad()
        x = (images - torch.tensor(net.transform.image_mean).view(1, 3, 1, 1)) / torch.tensor(
            net.transform.image_std).view(1, 3, 1, 1)
        head = net.head(list(net.backbone(x).values()))
        loss = multibox(head["bbox_regression"], head["cls_logits"], loc_t, labels)
        loss.backward()
        opt.step()

    med, lo, hi = measure_ms(step, runs=10, warmup=2, key=key)
    print(f"{name} training step batch 8: {med:.0f} ms [{lo:.0f}, {hi:.0f}]")

if __name__ == "__main__":
    main()
