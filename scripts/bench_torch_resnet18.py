#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-nn --bench resnet18`.

Requirements: Python 3.10+, torch 2.x, torchvision (`pip install torch torchvision`).
Same workload as the Rust benchmark: torchvision ResNet-18 with its
classifier, a batch of 8×3×128×128 on the CPU with PyTorch's default threads,
forward in eval mode under no_grad, forward + backward of the mean logit in
train mode. Prints the median and the spread of 20 timed runs after 3 warm-ups.

Usage: python3 scripts/bench_torch_resnet18.py
"""
import torch
import torchvision

from benchutil import measure_inference, measure_ms, wanted


def main():
    torch.manual_seed(0)
    net = torchvision.models.resnet18()
    x = torch.randn(8, 3, 128, 128)

    net.eval()

    def forward():
        with torch.no_grad():
            net(x)

    net_train = torchvision.models.resnet18()
    net_train.train()

    def forward_backward():
        net_train.zero_grad(set_to_none=True)
        net_train(x).mean().backward()

    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    group = "resnet18_8x3x128x128_flex"
    r = measure_inference(f"{group}/forward", forward, net, (x,), runs=20, warmup=3)
    if r is not None:
        print(f"resnet18 8x3x128x128 forward: median {r[0] * 1e3:.1f} ms (min {r[1] * 1e3:.1f}, max {r[2] * 1e3:.1f})")
    if wanted(f"{group}/forward_backward"):
        med, lo, hi = measure_ms(forward_backward, key=f"{group}/forward_backward")
        print(f"resnet18 8x3x128x128 forward_backward: median {med:.1f} ms (min {lo:.1f}, max {hi:.1f})")


if __name__ == "__main__":
    main()
