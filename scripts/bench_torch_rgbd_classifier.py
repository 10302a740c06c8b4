#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench rgbd_classifier`.

Requirements: Python 3.10+, torch 2.x.
posekit's two-branch RGB-D object classifier (posekit_models::RgbdClassifier)
written again in PyTorch, layer for layer: a colour branch (3 channels) and
a depth branch (1 channel), each four stages of a 3x3 "same" convolution
(no bias when batch norm follows), batch norm, ReLU and a 2x2 max-pool;
global average pooling of each branch to a 256-d vector; their
element-wise product; one Linear(256, 8).

Timed on the CPU with PyTorch's default threads, median of 20 runs after
3 warm-ups (scripts/benchutil.py):
- inference on a batch of 32 crops of 64x64 (eval mode, no_grad, arg-max);
- one training step at batch 32: forward, cross-entropy, backward, Adam
  (learning rate 2e-3, the run's default).

Configurations: default (widths 32/64/128/256 with batch norm, what the
classifier example trains) and spec_plain (the same without batch norm).

Usage: python3 scripts/bench_torch_rgbd_classifier.py
"""
import torch
import torch.nn as nn

from benchutil import measure_ms

CLASSES = 8
BATCH = 32
SIZE = 64
WIDTHS = (32, 64, 128, 256)


def branch(cin, batch_norm):
    layers = []
    for w in WIDTHS:
        layers.append(nn.Conv2d(cin, w, 3, padding=1, bias=not batch_norm))
        if batch_norm:
            layers.append(nn.BatchNorm2d(w))
        layers += [nn.ReLU(inplace=True), nn.MaxPool2d(2, 2)]
        cin = w
    layers += [nn.AdaptiveAvgPool2d(1), nn.Flatten()]
    return nn.Sequential(*layers)


class RgbdClassifier(nn.Module):
    def __init__(self, batch_norm):
        super().__init__()
        self.color = branch(3, batch_norm)
        self.depth = branch(1, batch_norm)
        self.fc = nn.Linear(WIDTHS[-1], CLASSES)

    def forward(self, color, depth):
        return self.fc(self.color(color) * self.depth(depth))


def main():
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    color = torch.rand(BATCH, 3, SIZE, SIZE)
    depth = torch.rand(BATCH, 1, SIZE, SIZE)
    labels = torch.arange(BATCH) % CLASSES
    for name, batch_norm in [("default", True), ("spec_plain", False)]:
        net = RgbdClassifier(batch_norm).eval()

        def inference():
            with torch.no_grad():
                net(color, depth).argmax(1)

        train = RgbdClassifier(batch_norm).train()
        optim = torch.optim.Adam(train.parameters(), lr=2e-3)
        loss_fn = nn.CrossEntropyLoss()

        def step():
            optim.zero_grad(set_to_none=True)
            loss_fn(train(color, depth), labels).backward()
            optim.step()

        for what, fn in [(f"inference_b{BATCH}", inference), (f"train_step_b{BATCH}", step)]:
            med, lo, hi = measure_ms(fn)
            print(f"rgbd_classifier {name} {SIZE}x{SIZE} {what}: median {med:.1f} ms "
                  f"(min {lo:.1f}, max {hi:.1f})")


if __name__ == "__main__":
    main()
