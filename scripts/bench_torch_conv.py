#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-nn --bench conv`.

Requirements: Python 3.10+, torch 2.x (`pip install torch`).
Same workloads as the Rust benchmark, on the CPU with PyTorch's default
threads (oneDNN): a 3×3 convolution 64→64 with padding 1 on 8×64×128×128
(forward, and forward + backward of the sum of the output with gradients of
the input, weight and bias), plus the other layer shapes the benchmark
covers. Prints the median and spread of 20 timed runs after 3 warm-ups, and
GFLOP/s (2 flops per multiply-add; forward + backward counts three passes).

Usage: python3 scripts/bench_torch_conv.py
"""
import torch
import torch.nn.functional as F

from benchutil import measure

# (name, input shape, weight shape, stride, padding, groups): keep in step
# with crates/nn/benches/conv.rs.
CASES = [
    ("conv3x3_64_8x64x128x128", (8, 64, 128, 128), (64, 64, 3, 3), 1, 1, 1),
    ("conv7x7s2_3_64_8x3x128x128", (8, 3, 128, 128), (64, 3, 7, 7), 2, 3, 1),
    ("conv3x3_256_8x256x16x16", (8, 256, 16, 16), (256, 256, 3, 3), 1, 1, 1),
    ("conv1x1_64_256_8x64x32x32", (8, 64, 32, 32), (256, 64, 1, 1), 1, 0, 1),
    ("dwconv3x3_144_8x144x32x32", (8, 144, 32, 32), (144, 1, 3, 3), 1, 1, 144),
]


def main():
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    for name, xs, ws, stride, pad, groups in CASES:
        x = torch.randn(*xs)
        w = torch.randn(*ws) * 0.05
        b = torch.randn(ws[0])
        out_hw = [(xs[2 + i] + 2 * pad - ws[2 + i]) // stride + 1 for i in range(2)]
        macs = xs[0] * ws[0] * out_hw[0] * out_hw[1] * ws[1] * ws[2] * ws[3]

        def forward():
            with torch.no_grad():
                F.conv2d(x, w, b, stride=stride, padding=pad, groups=groups)

        xg = x.clone().requires_grad_()
        wg = w.clone().requires_grad_()
        bg = b.clone().requires_grad_()

        def forward_backward():
            xg.grad = wg.grad = bg.grad = None
            F.conv2d(xg, wg, bg, stride=stride, padding=pad, groups=groups).sum().backward()

        for label, fn, passes in [("forward", forward, 1), ("forward_backward", forward_backward, 3)]:
            med, lo, hi = measure(fn)
            gflops = 2 * macs * passes / med / 1e9
            print(
                f"{name} {label}: median {med * 1e3:.2f} ms (min {lo * 1e3:.2f}, max {hi * 1e3:.2f}), "
                f"{gflops:.0f} GFLOP/s"
            )


if __name__ == "__main__":
    main()
