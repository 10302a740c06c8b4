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
import torch.nn.functional as F

from benchutil import measure_inference, measure_ms, wanted
from twin_blocks import ConvNormAct

CLASSES = 8
BATCH = 32
SIZE = 64
WIDTHS = (32, 64, 128, 256)


def branch(cin, batch_norm, widths=WIDTHS):
    layers = []
    for w in widths:
        layers.append(ConvNormAct(cin, w, 3, bn=batch_norm))
        cin = w
    return nn.ModuleList(layers)


class RgbdClassifier(nn.Module):
    def __init__(self, batch_norm, widths=WIDTHS, classes=CLASSES):
        super().__init__()
        self.color = branch(3, batch_norm, widths)
        self.depth = branch(1, batch_norm, widths)
        self.fc = nn.Linear(widths[-1], classes)

    @staticmethod
    def run_branch(convs, x):
        for conv in convs:
            x = F.max_pool2d(conv(x), 2, 2)
        return x.mean((2, 3))

    def forward(self, color, depth):
        return self.fc(self.run_branch(self.color, color) * self.run_branch(self.depth, depth))


def main():
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    color = torch.rand(BATCH, 3, SIZE, SIZE)
    depth = torch.rand(BATCH, 1, SIZE, SIZE)
    labels = torch.arange(BATCH) % CLASSES
    for name, batch_norm in [("default", True), ("spec_plain", False)]:
        group = f"rgbd_classifier_{name}_{SIZE}x{SIZE}_flex"
        key = f"{group}/inference_b{BATCH}"
        if wanted(key, inference=True):
            net = RgbdClassifier(batch_norm).eval()

            def inference():
                with torch.no_grad():
                    net(color, depth).argmax(1)

            med, lo, hi = measure_inference(key, inference, net, (color, depth), runs=20, warmup=3)
            print(f"rgbd_classifier {name} {SIZE}x{SIZE} inference_b{BATCH}: median {med * 1e3:.1f} ms "
                  f"(min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")
        key = f"{group}/train_step_b{BATCH}"
        if wanted(key):
            train = RgbdClassifier(batch_norm).train()
            optim = torch.optim.Adam(train.parameters(), lr=2e-3)
            loss_fn = nn.CrossEntropyLoss()

            def step():
                optim.zero_grad(set_to_none=True)
                loss_fn(train(color, depth), labels).backward()
                optim.step()

            med, lo, hi = measure_ms(step, key=key)
            print(f"rgbd_classifier {name} {SIZE}x{SIZE} train_step_b{BATCH}: median {med:.1f} ms "
                  f"(min {lo:.1f}, max {hi:.1f})")

if __name__ == "__main__":
    main()
