#!/usr/bin/env python3
"""Generates the PyTorch parity fixtures of posekit-nn (tests/fixtures/torch/).

Requirements: Python 3.10+, torch 2.x, torchvision 0.2x, timm 1.x, numpy,
safetensors (`pip install torch torchvision timm safetensors`). Runs on the
CPU in about a minute; nothing is downloaded (no pretrained weights).

Weights and inputs are not stored: both sides compute them from one formula,
so the fixtures stay small while every parameter is exercised. For tensor
number `ti` (in state-dict order, `num_batches_tracked` skipped) element `e`:

    value = offset + scale * sin(0.37 * e + 1.3 * ti + 0.1)        (float64, then float32)

with `scale`/`offset` chosen per key (He-like for convolutions, near 1 for
batch-norm scales and variances) and written to `<name>.keys.json` as
`[key, shape, scale, offset]`. The input is `sin(0.11 * e + 0.5)`. The outputs
of torchvision's / timm's own modules in eval mode go to
`<name>.safetensors`. The Rust test writes the weights under torch's keys
to a temporary `.safetensors`, loads it through `posekit_nn::weights`, and
compares outputs within 1e-4 relative.

Usage: python3 scripts/gen_torch_fixtures.py [OUT_DIR]
"""
import json
import math
import os
import sys

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
import torchvision
from safetensors.torch import save_file

from twin_blocks import ConvNormAct, Ppm

OUT = sys.argv[1] if len(sys.argv) > 1 else os.path.join(
    os.path.dirname(__file__), "..", "tests", "fixtures", "torch")


def formula(n, ti, scale, offset):
    e = np.arange(n, dtype=np.float64)
    return (offset + scale * np.sin(0.37 * e + 1.3 * ti + 0.1)).astype(np.float32)


def key_params(key, shape):
    leaf = key.rsplit(".", 1)[-1]
    if leaf == "running_var":
        return 0.5, 1.0
    if leaf == "running_mean" or leaf == "bias":
        return 0.1, 0.0
    if len(shape) == 1:  # batch-norm weight
        return 0.2, 1.0
    fan_in = int(np.prod(shape[1:]))
    # sin has variance 1/2: scale sqrt(2/fan_in)/sqrt(1/2) = 2/sqrt(fan_in)
    # (He), a little lower to keep deep stacks bounded.
    return 1.6 / math.sqrt(fan_in), 0.0


def fill(module):
    entries = []
    sd = module.state_dict()
    ti = 0
    new = {}
    for key, t in sd.items():
        if key.endswith("num_batches_tracked"):
            continue
        scale, offset = key_params(key, tuple(t.shape))
        new[key] = torch.from_numpy(formula(t.numel(), ti, scale, offset).reshape(t.shape))
        entries.append([key, list(t.shape), scale, offset])
        ti += 1
    module.load_state_dict(new, strict=False)
    module.eval()
    return entries


def make_input(shape):
    n = int(np.prod(shape))
    e = np.arange(n, dtype=np.float64)
    return torch.from_numpy(np.sin(0.11 * e + 0.5).astype(np.float32).reshape(shape))


def save(name, entries, outputs, meta):
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, f"{name}.keys.json"), "w") as f:
        json.dump({"meta": meta, "tensors": entries}, f)
    save_file({k: v.detach().contiguous() for k, v in outputs.items()},
              os.path.join(OUT, f"{name}.safetensors"))
    sizes = {k: tuple(v.shape) for k, v in outputs.items()}
    print(f"{name}: {len(entries)} tensors, outputs {sizes}")


def resnet_stages(net, x):
    c1 = net.relu(net.bn1(net.conv1(x)))
    h = net.maxpool(c1)
    c2 = net.layer1(h)
    c3 = net.layer2(c2)
    c4 = net.layer3(c3)
    c5 = net.layer4(c4)
    return {"c1": c1, "c2": c2, "c3": c3, "c4": c4, "c5": c5}


def dilate_basic(net, layers):
    """Dilates torchvision's BasicBlocks the way posekit does (torchvision
    refuses dilation in BasicBlock): the first block of a dilated stage keeps
    the previous dilation, every 3x3 of a block uses the block's dilation."""
    dilation = 1
    for name, dilate in zip(["layer2", "layer3", "layer4"], layers):
        layer = getattr(net, name)
        previous = dilation
        if dilate:
            dilation *= 2
            layer[0].conv1.stride = (1, 1)
            layer[0].downsample[0].stride = (1, 1)
        for i, block in enumerate(layer):
            d = previous if i == 0 else dilation
            for conv in (block.conv1, block.conv2):
                conv.dilation = (d, d)
                conv.padding = (d, d)


@torch.no_grad()
def main():
    torch.manual_seed(0)
    # ResNet-18, plain, with classifier.
    net = torchvision.models.resnet18()
    entries = fill(net)
    x = make_input((1, 3, 64, 64))
    out = resnet_stages(net, x)
    out = {k: out[k] for k in ("c3", "c5")}
    out["logits"] = net(x)
    save("resnet18", entries, out, {"input": [1, 3, 64, 64]})

    # ResNet-18 at output stride 8 (layer3, layer4 dilated), headless use.
    net = torchvision.models.resnet18()
    entries = fill(net)
    dilate_basic(net, [False, True, True])
    x = make_input((1, 3, 48, 48))
    out = resnet_stages(net, x)
    save("resnet18_os8", entries, {"c4": out["c4"], "c5": out["c5"]},
         {"input": [1, 3, 48, 48]})

    # ResNet-50 (bottlenecks) at output stride 16, torchvision's own dilation.
    net = torchvision.models.resnet50(replace_stride_with_dilation=[False, False, True])
    entries = fill(net)
    x = make_input((1, 3, 64, 64))
    out = resnet_stages(net, x)
    save("resnet50_os16", entries, {"c3": out["c3"], "c5": out["c5"]},
         {"input": [1, 3, 64, 64]})

    # VGG16 features.
    net = torchvision.models.vgg16()
    entries = [e for e in fill(net.features)]
    # Only the feature keys: prefix them as in the full model.
    entries = [["features." + e[0]] + e[1:] for e in entries]
    x = make_input((1, 3, 32, 32))
    taps = {}
    h = x
    block = 1
    for layer in net.features:
        if isinstance(layer, nn.MaxPool2d):
            taps[f"conv{block}"] = h
            block += 1
        h = layer(h)
    save("vgg16_features", entries, {"conv3": taps["conv3"], "conv5": taps["conv5"]},
         {"input": [1, 3, 32, 32]})

    # EfficientNet-B0 stage stack (features.0 .. features.7), headless use.
    net = torchvision.models.efficientnet_b0()
    entries = fill(net)
    x = make_input((1, 3, 64, 64))
    h = x
    outs = []
    for i in range(8):
        h = net.features[i](h)
        outs.append(h)
    save("efficientnet_b0", entries, {"c2": outs[2], "c3": outs[3], "c5": outs[7]},
         {"input": [1, 3, 64, 64]})

    # Pre-activation ResNet-50 v2 (timm), with classifier.
    import timm
    net = timm.create_model("resnetv2_50", pretrained=False)
    entries = fill(net)
    x = make_input((1, 3, 64, 64))
    feats = net.forward_features(x)
    save("resnetv2_50", entries, {"c5": feats, "logits": net(x)}, {"input": [1, 3, 64, 64]})

    # CBAM (Woo et al. 2018) and PSPNet's PPM (scripts/twin_blocks.py), in
    # plain torch with posekit's field names (neither torchvision nor timm
    # ships them).
    class Cbam(nn.Module):
        def __init__(self, c, r, k):
            super().__init__()
            self.mlp1 = nn.Conv2d(c, c // r, 1)
            self.mlp2 = nn.Conv2d(c // r, c, 1)
            self.spatial = nn.Conv2d(2, 1, k, padding=k // 2)

        def forward(self, x):
            mlp = lambda t: self.mlp2(F.relu(self.mlp1(t)))
            ca = torch.sigmoid(mlp(F.adaptive_avg_pool2d(x, 1)) + mlp(F.adaptive_max_pool2d(x, 1)))
            x = x * ca
            sa = torch.sigmoid(self.spatial(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)))
            return x * sa

    net = Cbam(32, 8, 7)
    entries = fill(net)
    x = make_input((2, 32, 9, 11))
    save("cbam", entries, {"out": net(x)}, {"input": [2, 32, 9, 11], "channels": 32, "reduction": 8})

    net = Ppm(16, 8, [1, 2, 3, 6])
    entries = fill(net)
    x = make_input((1, 16, 13, 12))
    save("ppm", entries, {"out": net(x)}, {"input": [1, 16, 13, 12], "in": 16, "out": 8})

    # A .pth checkpoint (pickle + zip, torch.save's format) nesting its state
    # dict under "state_dict", for the .pth reader path.
    net = ConvNormAct(4, 6, 3)
    entries = fill(net)
    x = make_input((1, 4, 5, 7))
    save("convnormact", entries, {"out": net(x)}, {"input": [1, 4, 5, 7]})
    torch.save({"state_dict": net.state_dict(), "epoch": 3}, os.path.join(OUT, "convnormact.pth"))


if __name__ == "__main__":
    main()
