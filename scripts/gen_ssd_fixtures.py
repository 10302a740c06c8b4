#!/usr/bin/env python3
"""Generates the SSD300 fixtures of posekit-models (tests/fixtures/torch/).

Requirements as scripts/gen_torch_fixtures.py, whose weight and input
formulas it shares (see its docstring). Nothing is downloaded.

- `ssd300_vgg16.keys.json`: every state-dict key of torchvision's
  `ssd300_vgg16(num_classes=91)` with its shape (no weights), for the key-set
  and parameter-count test.
- `ssd300_w8`: torchvision's `SSD` (its head, `DefaultBoxGenerator`, box
  coder and `postprocess_detections`) over a VGG16 feature extractor with
  torchvision's module layout and every width divided by 8 (torchvision's
  extractor hard-codes the full widths, so it is restated here with a
  divisor). Outputs: the raw head outputs for one 300x300 image, the
  default boxes, and torchvision's post-processed detections.

Usage: python3 scripts/gen_ssd_fixtures.py [OUT_DIR]
"""
import os
import sys
from collections import OrderedDict

import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision
from torchvision.models.detection.anchor_utils import DefaultBoxGenerator
from torchvision.models.detection.ssd import SSD

sys.path.insert(0, os.path.dirname(__file__))
import gen_torch_fixtures as g  # noqa: E402

if len(sys.argv) > 1:
    g.OUT = sys.argv[1]


class ScaledVggExtractor(nn.Module):
    """torchvision's SSDFeatureExtractorVGG (highres=False) with widths / d."""

    def __init__(self, d):
        super().__init__()
        vgg = torchvision.models.vgg16().features
        layers = []
        c = 3
        for m in vgg:
            if isinstance(m, nn.Conv2d):
                layers.append(nn.Conv2d(c, m.out_channels // d, 3, padding=1))
                c = m.out_channels // d
            elif isinstance(m, nn.MaxPool2d):
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers.append(nn.ReLU(inplace=True))
        pools = [i for i, m in enumerate(layers) if isinstance(m, nn.MaxPool2d)]
        layers[pools[2]].ceil_mode = True
        self.scale_weight = nn.Parameter(torch.ones(512 // d) * 20)
        self.features = nn.Sequential(*layers[: pools[3]])
        w = lambda n: n // d  # noqa: E731
        extra = nn.ModuleList([
            nn.Sequential(nn.Conv2d(w(1024), w(256), 1), nn.ReLU(inplace=True),
                          nn.Conv2d(w(256), w(512), 3, padding=1, stride=2), nn.ReLU(inplace=True)),
            nn.Sequential(nn.Conv2d(w(512), w(128), 1), nn.ReLU(inplace=True),
                          nn.Conv2d(w(128), w(256), 3, padding=1, stride=2), nn.ReLU(inplace=True)),
            nn.Sequential(nn.Conv2d(w(256), w(128), 1), nn.ReLU(inplace=True),
                          nn.Conv2d(w(128), w(256), 3), nn.ReLU(inplace=True)),
            nn.Sequential(nn.Conv2d(w(256), w(128), 1), nn.ReLU(inplace=True),
                          nn.Conv2d(w(128), w(256), 3), nn.ReLU(inplace=True)),
        ])
        fc = nn.Sequential(
            nn.MaxPool2d(3, 1, 1),
            nn.Conv2d(w(512), w(1024), 3, padding=6, dilation=6), nn.ReLU(inplace=True),
            nn.Conv2d(w(1024), w(1024), 1), nn.ReLU(inplace=True),
        )
        extra.insert(0, nn.Sequential(*layers[pools[3]:-1], fc))
        self.extra = extra

    def forward(self, x):
        x = self.features(x)
        out = [self.scale_weight.view(1, -1, 1, 1) * F.normalize(x)]
        for block in self.extra:
            x = block(x)
            out.append(x)
        return OrderedDict((str(i), v) for i, v in enumerate(out))


@torch.no_grad()
def main():
    torch.manual_seed(0)
    import json

    full = torchvision.models.detection.ssd300_vgg16(
        weights=None, weights_backbone=None, num_classes=91)
    keys = [[k, list(v.shape)] for k, v in full.state_dict().items()]
    params = sum(p.numel() for p in full.parameters())
    os.makedirs(g.OUT, exist_ok=True)
    with open(os.path.join(g.OUT, "ssd300_vgg16.keys.json"), "w") as f:
        json.dump({"meta": {"num_classes": 91, "parameters": params}, "tensors": keys}, f)
    print(f"ssd300_vgg16: {len(keys)} tensors, {params} parameters")

    num_classes = 5
    anchors = DefaultBoxGenerator(
        [[2], [2, 3], [2, 3], [2, 3], [2], [2]],
        scales=[0.07, 0.15, 0.33, 0.51, 0.69, 0.87, 1.05],
        steps=[8, 16, 32, 64, 100, 300],
    )
    model = SSD(ScaledVggExtractor(8), anchors, (300, 300), num_classes,
                image_mean=[0.48235, 0.45882, 0.40784],
                image_std=[1.0 / 255.0, 1.0 / 255.0, 1.0 / 255.0])
    entries = g.fill(model)
    image = 0.5 + 0.5 * g.make_input((3, 300, 300))
    images, _ = model.transform([image])
    features = list(model.backbone(images.tensors).values())
    head = model.head(features)
    boxes = model.anchor_generator(images, features)
    det = model.postprocess_detections(head, boxes, images.image_sizes)[0]
    out = {
        "bbox_regression": head["bbox_regression"],
        "cls_logits": head["cls_logits"],
        "anchors": boxes[0],
        "det_boxes": det["boxes"],
        "det_scores": det["scores"],
        "det_labels": det["labels"].to(torch.float32),
    }
    g.save("ssd300_w8", entries, out,
           {"image": [3, 300, 300], "num_classes": num_classes, "width_divisor": 8})


if __name__ == "__main__":
    main()
