#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench keypoint_voting`.

Requirements: Python 3.10+, torch 2.x.
posekit's keypoint-voting network (posekit_models::KeypointVoting) written
again in PyTorch, layer for layer, in its two designs:
- the paper's: a pre-activation ResNet-50 (v2, timm's layout: 7x7 stem,
  max pool, bottlenecks with the norm before each convolution) tapped
  after stage 1 (1/4), stride-2 3x3 Conv-BN-ReLU to 1/8, 1/16, 1/32, a 3x3
  Conv-BN-ReLU per level, all resized to 1/4 (bilinear) and concatenated,
  two 4x4 stride-2 transposed convolutions with BN and ReLU back to full
  resolution, one 1x1 head to m + 1 classes and m*8*2 vectors;
- PVNet's, as clean-pvnet builds it: a ResNet-18 at output stride 8 with
  every block of stages 3 and 4 dilated, a 3x3 Conv-BN-ReLU to 256, and
  four stages that resize to the skip's size (bilinear with aligned
  corners, as torch's UpsamplingBilinear2d; layer2, layer1, the stem, the
  image), concatenate it and apply a 3x3 Conv-BN-LeakyReLU(0.1) (widths
  128, 64, 32, 32), then the one 1x1 head.

Timed on the CPU with PyTorch's default threads, median of 10 runs after
2 warm-ups (scripts/benchutil.py):
- forward at 480x640, batch 1, one object class, eval mode, no_grad, for
  both designs (widths 256);
- one training step of cpu_tiny (pyramid and decoder 64 wide, 160x128,
  batch 8, seven classes) and of the paper's sizes (widths 256, 640x480,
  batch 1, one class): forward, cross-entropy + per-component
  smooth-L1 on each pixel's class vectors summed over the keypoints and
  averaged over the mask pixels + 1e-3 x the distance-regularised voting
  loss, backward, Adam.

Usage: python3 scripts/bench_torch_keypoint_voting.py
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from benchutil import measure, measure_inference, wanted
from twin_blocks import ConvNormAct

K = 8


class Conv(nn.Module):
    """A bare convolution under posekit's `conv` field."""

    def __init__(self, *args, **kwargs):
        super().__init__()
        self.conv = nn.Conv2d(*args, **kwargs)

    def forward(self, x):
        return self.conv(x)


class PreAct(nn.Module):
    def __init__(self, cin, planes, stride):
        super().__init__()
        cout = 4 * planes
        self.norm1 = nn.BatchNorm2d(cin)
        self.downsample = (Conv(cin, cout, 1, stride, bias=False)
                           if (cin != cout or stride != 1) else None)
        self.conv1 = nn.Conv2d(cin, planes, 1, bias=False)
        self.norm2 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, stride, 1, bias=False)
        self.norm3 = nn.BatchNorm2d(planes)
        self.conv3 = nn.Conv2d(planes, cout, 1, bias=False)

    def forward(self, x):
        pre = F.relu(self.norm1(x))
        short = self.downsample(pre) if self.downsample is not None else x
        h = self.conv1(pre)
        h = self.conv2(F.relu(self.norm2(h)))
        h = self.conv3(F.relu(self.norm3(h)))
        return h + short


class Up(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.up = nn.ConvTranspose2d(cin, cout, 4, 2, 1)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x):
        return F.relu(self.bn(self.up(x)))


class Stage(nn.Module):
    def __init__(self, blocks):
        super().__init__()
        self.blocks = nn.Sequential(*blocks)

    def forward(self, x):
        return self.blocks(x)


class ResNetV2Stage1(nn.Module):
    """timm's resnetv2_50 run to its first stage: a 7x7 stem, max pool,
    three pre-activation bottlenecks. `norm` is the backbone's final norm,
    which posekit keeps (so that timm's checkpoint loads) and this design
    never applies."""

    def __init__(self):
        super().__init__()
        self.stem = Conv(3, 64, 7, 2, 3, bias=False)
        self.stages = nn.ModuleList([Stage([PreAct(64, 64, 1), PreAct(256, 64, 1), PreAct(256, 64, 1)])])
        self.norm = nn.BatchNorm2d(2048)

    def forward(self, x):
        return self.stages[0](F.max_pool2d(self.stem(x), 3, 2, 1))


class Pyramid(nn.Module):
    def __init__(self, objects, width, decoder, keypoints=K):
        super().__init__()
        self.keypoints = keypoints
        self.classes = objects + 1
        self.design = PyramidNet(width, decoder)
        self.head = nn.Conv2d(decoder, objects + 1 + objects * keypoints * 2, 1)

    def forward(self, x):
        f = self.design(x)
        f = F.interpolate(f, size=x.shape[-2:], mode="bilinear", align_corners=False)
        out = self.head(f)
        return out[:, :self.classes], out[:, self.classes:]


class PyramidNet(nn.Module):
    def __init__(self, width, decoder):
        super().__init__()
        self.backbone = ResNetV2Stage1()
        self.down = nn.ModuleList([ConvNormAct(256 if i == 0 else width, width, 3, 2) for i in range(3)])
        self.levels = nn.ModuleList([ConvNormAct(c, width) for c in (256, width, width, width)])
        self.up = nn.Sequential(Up(4 * width, decoder), Up(decoder, decoder))

    def forward(self, x):
        h = self.backbone(x)
        taps = [h]
        for d in self.down:
            h = d(h)
            taps.append(h)
        size = taps[0].shape[-2:]
        fused = [F.interpolate(conv(t), size=size, mode="bilinear", align_corners=False)
                 for t, conv in zip(taps, self.levels)]
        return self.up(torch.cat(fused, 1))


class BasicBlock(nn.Module):
    def __init__(self, cin, cout, stride, dilation):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, dilation, dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, dilation, dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(cout)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), nn.BatchNorm2d(cout))
                           if (cin != cout or stride != 1) else None)

    def forward(self, x):
        h = F.relu(self.bn1(self.conv1(x)))
        h = self.bn2(self.conv2(h))
        return F.relu(h + (self.downsample(x) if self.downsample is not None else x))


class ResNet18Os8(nn.Module):
    """torchvision's ResNet-18 (its keys) with stages 3 and 4 dilated,
    every block of a dilated stage at its new dilation (clean-pvnet's rule;
    torchvision's first block keeps the previous one)."""

    def __init__(self):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        self.layer1 = nn.Sequential(BasicBlock(64, 64, 1, 1), BasicBlock(64, 64, 1, 1))
        self.layer2 = nn.Sequential(BasicBlock(64, 128, 2, 1), BasicBlock(128, 128, 1, 1))
        self.layer3 = nn.Sequential(BasicBlock(128, 256, 1, 2), BasicBlock(256, 256, 1, 2))
        self.layer4 = nn.Sequential(BasicBlock(256, 512, 1, 4), BasicBlock(512, 512, 1, 4))


def os8_taps(r, x):
    """The stem (1/2), layer1 (1/4), layer2 (1/8) and layer4 (1/8) maps of
    `x` through a module with ResNet18Os8's fields."""
    c1 = F.relu(r.bn1(r.conv1(x)))
    c2 = r.layer1(F.max_pool2d(c1, 3, 2, 1))
    c3 = r.layer2(c2)
    return c1, c2, c3, r.layer4(r.layer3(c3))


class DecoderStage(nn.Module):
    def __init__(self, cin, skip, cout):
        super().__init__()
        self.convs = nn.ModuleList([ConvNormAct(cin + skip, cout, 3, 1, slope=0.1)])

    def forward(self, h, skip):
        h = F.interpolate(h, size=skip.shape[-2:], mode="bilinear", align_corners=True)
        return self.convs[0](torch.cat([h, skip], 1))


class PvnetNet(nn.Module):
    def __init__(self, widths):
        super().__init__()
        fc, s8, s4, s2, raw = widths
        self.backbone = ResNet18Os8()
        self.fc = ConvNormAct(512, fc)
        self.stages = nn.ModuleList([DecoderStage(fc, 128, s8), DecoderStage(s8, 64, s4),
                                     DecoderStage(s4, 64, s2), DecoderStage(s2, 3, raw)])

    def forward(self, x):
        c1, c2, c3, top = os8_taps(self.backbone, x)
        h = self.fc(top)
        for stage, skip in zip(self.stages, (c3, c2, c1, x)):
            h = stage(h, skip)
        return h


class Pvnet(nn.Module):
    def __init__(self, objects, widths=(256, 128, 64, 32, 32), keypoints=K):
        super().__init__()
        self.keypoints = keypoints
        self.classes = objects + 1
        self.design = PvnetNet(widths)
        self.head = nn.Conv2d(widths[-1], objects + 1 + objects * keypoints * 2, 1)

    def forward(self, x):
        out = self.head(self.design(x))
        return out[:, :self.classes], out[:, self.classes:]


def smooth_l1(x):
    a = x.abs()
    return torch.where(a < 1, 0.5 * x * x, a - 0.5)


def train_step_fn(objects=7, batch=8, h=128, w=160, width=64):
    torch.manual_seed(3)
    net = Pyramid(objects, width, width).train()
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    x = torch.randn(batch, 3, h, w)
    labels = torch.where(torch.rand(batch, h, w) < 0.25,
                         torch.randint(1, objects + 1, (batch, h, w)), torch.zeros(batch, h, w, dtype=torch.long))
    mask = (labels > 0).float().unsqueeze(1)
    base = ((labels - 1).clamp(min=0) * 2 * K).unsqueeze(1)
    channels = base + torch.arange(2 * K).view(1, -1, 1, 1)
    angle = torch.rand(batch, K, h, w) * 6.2832
    dirs = torch.stack([angle.cos(), angle.sin()], 2).view(batch, 2 * K, h, w)
    kps = torch.rand(batch, 2 * K, h, w) * w
    ys, xs = torch.meshgrid(torch.arange(h, dtype=torch.float32), torch.arange(w, dtype=torch.float32), indexing="ij")

    def step():
        opt.zero_grad()
        seg, vec = net(x)
        pred = vec.gather(1, channels)
        count = mask.sum().clamp(min=1)
        ce = F.cross_entropy(seg, labels)
        lvec = (smooth_l1((pred - dirs) * mask)).sum() / count
        vx, vy = pred[:, 0::2], pred[:, 1::2]
        dx, dy = kps[:, 0::2] - xs, kps[:, 1::2] - ys
        dist = (vx * dy - vy * dx).abs() / (vx * vx + vy * vy + 1e-6).sqrt() * mask
        lvot = smooth_l1(dist).sum() / count
        (ce + lvec + 1e-3 * lvot).backward()
        opt.step()

    return step


def main():
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads")
    torch.manual_seed(0)
    x = torch.randn(1, 3, 480, 640)
    for name, make in (("resnet50v2_pyramid", lambda: Pyramid(1, 256, 256)), ("pvnet_resnet18", lambda: Pvnet(1))):
        key = f"keypoint_voting_forward_480x640_flex/{name}"
        if not wanted(key, inference=True):
            continue
        net = make().eval()

        def infer():
            with torch.no_grad():
                return net(x)

        med, lo, hi = measure_inference(key, infer, net, (x,), runs=10, warmup=2)
        print(f"forward 480x640 {name}: {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")
    key = "keypoint_voting_cpu_tiny_b8_flex/train_step"
    if wanted(key):
        med, lo, hi = measure(train_step_fn(), runs=10, warmup=2, key=key)
        print(f"cpu_tiny train step b8 160x128: {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")
    key = "keypoint_voting_paper_640x480_b1_flex/train_step"
    if wanted(key):
        med, lo, hi = measure(train_step_fn(objects=1, batch=1, h=480, w=640, width=256), runs=10, warmup=2, key=key)
        print(f"paper train step b1 640x480: {med * 1e3:.1f} ms (min {lo * 1e3:.1f}, max {hi * 1e3:.1f})")

if __name__ == "__main__":
    main()
