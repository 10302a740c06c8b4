#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench densefusion`.

Requirements: Python 3.10+, torch 2.x (`pip install torch`).
The same networks and shapes as the Rust benchmark, written here layer for
layer after posekit's DenseFusion (crates/models/src/densefusion.rs):
a ResNet-18 with dilated basic blocks, PSPNet's pyramid pooling, four
refinement residual blocks fused by concatenation, three upsampling stages
with PReLU, a log-softmax embedding, DenseFusion's per-point fusion and
heads, and its confidence-weighted ADD / ADD-S loss (half the samples
symmetric). Two configurations: `cpu_tiny` (output stride 16, 48-px crops,
256 points, 100 model points, narrow widths) and `paper` (output stride 8,
80-px crops, 1000 points, 500 model points, DenseFusion's widths); batches
of 8 on the CPU with PyTorch's default threads. Timed: the estimator's
forward (eval mode, no_grad) with the most-confident pick, one refiner
iteration, and one training step (forward, backward, Adam). Prints the
median and the spread of 10 runs after 2 warm-ups (the timing helper of
bench_torch_resnet18.py, beside this file).

Usage: python3 scripts/bench_torch_densefusion.py
"""
import torch
import torch.nn as nn
import torch.nn.functional as F

from benchutil import measure_inference, measure_ms, wanted
from twin_blocks import Ppm, Rrb

BATCH = 8
OBJECTS = 7

CONFIGS = {
    "cpu_tiny": dict(dilation=(False, False, True), centred_point_scale_m=0.05, psp=256, rrb=64, dec=(64, 32, 32), emb=16,
                     w1=32, w2=64, gh=128, gw=256, heads=(160, 64, 32), rheads=(128, 32),
                     crop=48, n=256, m=100),
    "paper": dict(dilation=(False, True, True), psp=1024, rrb=256, dec=(256, 64, 64), emb=32,
                  w1=64, w2=128, gh=512, gw=1024, heads=(640, 256, 128), rheads=(512, 128),
                  crop=80, n=1000, m=500),
}


class Block(nn.Module):
    def __init__(self, cin, planes, stride, dilation):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 3, stride, dilation, dilation, bias=False)
        self.bn1 = nn.BatchNorm2d(planes)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, dilation, dilation, bias=False)
        self.bn2 = nn.BatchNorm2d(planes)
        self.downsample = None
        if stride != 1 or cin != planes:
            self.downsample = nn.Sequential(nn.Conv2d(cin, planes, 1, stride, bias=False),
                                            nn.BatchNorm2d(planes))

    def forward(self, x):
        idt = x if self.downsample is None else self.downsample(x)
        h = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(h)) + idt)


class ResNet18(nn.Module):
    def __init__(self, dilation):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        cin, d = 64, 1
        for i, planes in enumerate([64, 128, 256, 512]):
            stride, prev = (1 if i == 0 else 2), d
            if i > 0 and dilation[i - 1]:
                d *= stride
                stride = 1
            setattr(self, f"layer{i + 1}",
                    nn.Sequential(Block(cin, planes, stride, prev), Block(planes, planes, 1, d)))
            cin = planes

    def forward(self, x):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        c2 = self.layer1(x)
        c3 = self.layer2(c2)
        c4 = self.layer3(c3)
        return c3, c4, self.layer4(c4)


class Up(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, padding=1)
        self.prelu = nn.PReLU()

    def forward(self, x, size):
        return self.prelu(self.conv(F.interpolate(x, size, mode="bilinear", align_corners=False)))


class ColorStream(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.feats = ResNet18(c["dilation"])
        self.psp = Ppm(512, c["psp"])
        self.rrbs = nn.ModuleList([Rrb(ch, c["rrb"]) for ch in (128, 256, 512, c["psp"])])
        d1, d2, d3 = c["dec"]
        self.up_1, self.up_2, self.up_3 = Up(4 * c["rrb"], d1), Up(d1, d2), Up(d2, d3)
        self.drop_1 = nn.Dropout2d(c.get("psp_dropout", 0.3))
        self.drop_2 = nn.Dropout2d(c.get("decoder_dropout", 0.15))
        self.final_conv = nn.Conv2d(d3, c["emb"], 1)

    def forward(self, x):
        h, w = x.shape[2:]
        c3, c4, c5 = self.feats(x)
        size = c3.shape[2:]
        maps = [c3, c4, c5, self.psp(c5)]
        x = torch.cat([F.interpolate(r(m), size, mode="bilinear", align_corners=False)
                       for r, m in zip(self.rrbs, maps)], 1)
        fh, fw = size
        x = self.drop_2(self.up_1(self.drop_1(x), (2 * fh, 2 * fw)))
        x = self.drop_2(self.up_2(x, (4 * fh, 4 * fw)))
        return F.log_softmax(self.final_conv(self.up_3(x, (h, w))), 1)


def c1(i, o):
    return nn.Conv1d(i, o, 1)


class PoseNetFeat(nn.Module):
    """DenseFusion's per-point fusion: geometry and colour 1x1 streams
    concatenated at two depths, a global feature averaged over the points."""

    def __init__(self, c, refine=False):
        super().__init__()
        w1, w2, gh, gw, e = c["w1"], c["w2"], c["gh"], c["gw"], c["emb"]
        self.refine = refine
        self.conv1, self.e_conv1 = c1(3, w1), c1(e, w1)
        self.conv2, self.e_conv2 = c1(w1, w2), c1(w1, w2)
        self.conv5 = c1(2 * w1 + 2 * w2 if refine else 2 * w2, gh)
        self.conv6 = c1(gh, gw)

    def forward(self, points, emb):
        n = points.shape[2]
        x = F.relu(self.conv1(points))
        em = F.relu(self.e_conv1(emb))
        f1 = torch.cat([x, em], 1)
        f2 = torch.cat([F.relu(self.conv2(x)), F.relu(self.e_conv2(em))], 1)
        g = F.relu(self.conv6(F.relu(self.conv5(torch.cat([f1, f2], 1) if self.refine else f2))))
        g = g.mean(2, keepdim=True)
        if self.refine:
            return g.squeeze(2)
        return torch.cat([f1, f2, g.expand(-1, -1, n)], 1)


class PoseNet(nn.Module):
    def __init__(self, c, objects=OBJECTS, cnn=None):
        super().__init__()
        self.objects = objects
        # posekit's `centred_point_scale_m`: the geometry stream reads the
        # points centred on their mean, in units of this many metres.
        self.centred_scale = c.get("centred_point_scale_m")
        self.cnn = ColorStream(c) if cnn is None else cnn
        self.feat = PoseNetFeat(c)
        fused = 2 * c["w1"] + 2 * c["w2"] + c["gw"]
        h1, h2, h3 = c["heads"]
        for head, k in zip("rtc", (4, 3, 1)):
            for i, (cin, cout) in enumerate([(fused, h1), (h1, h2), (h2, h3), (h3, k * objects)]):
                setattr(self, f"conv{i + 1}_{head}", c1(cin, cout))

    def head(self, name, x):
        for i in range(1, 4):
            x = F.relu(getattr(self, f"conv{i}_{name}")(x))
        return getattr(self, f"conv4_{name}")(x)

    def forward(self, img, points, choose, obj):
        b, n, _ = points.shape
        emb = self.cnn(img)
        e = emb.shape[1]
        emb = emb.view(b, e, -1).gather(2, choose.view(b, 1, n).expand(b, e, n))
        geometry = points
        if self.centred_scale is not None:
            geometry = (points - points.mean(1, keepdim=True)) / self.centred_scale
        fused = self.feat(geometry.transpose(1, 2), emb)
        outs = []
        for name, k in zip("rtc", (4, 3, 1)):
            y = self.head(name, fused).view(b, self.objects, k, n)
            outs.append(y.gather(1, obj.view(b, 1, 1, 1).expand(b, 1, k, n)).view(b, k, n).transpose(1, 2))
        return outs[0], outs[1], torch.sigmoid(outs[2]).squeeze(2), emb


class Refiner(nn.Module):
    def __init__(self, c, objects=OBJECTS):
        super().__init__()
        self.objects = objects
        self.feat = PoseNetFeat(c, refine=True)
        r1, r2 = c["rheads"]
        for head, k in zip("rt", (4, 3)):
            for i, (cin, cout) in enumerate([(c["gw"], r1), (r1, r2), (r2, k * objects)]):
                setattr(self, f"conv{i + 1}_{head}", nn.Linear(cin, cout))

    def head(self, name, g):
        g = F.relu(getattr(self, f"conv1_{name}")(g))
        g = F.relu(getattr(self, f"conv2_{name}")(g))
        return getattr(self, f"conv3_{name}")(g)

    def forward(self, points, emb, obj):
        b = points.shape[0]
        g = self.feat(points.transpose(1, 2), emb)
        out = []
        for name, k in zip("rt", (4, 3)):
            y = self.head(name, g).view(b, self.objects, k)
            out.append(y.gather(1, obj.view(b, 1, 1).expand(b, 1, k)).view(b, k))
        return out[0], out[1]


# --- DenseFusion's released network ------------------------------------------
# Its own layout (the keys of the checkpoints its authors published: `cnn.model.
# module.*` from a DataParallel-wrapped PSPNet), written again from its
# description: a ResNet-18 without batch norm whose layer3 and layer4 keep
# stride 1 and dilate their second block by 2 and 4; a PSP module of 1x1
# convolutions without bias per bin, upsampled and concatenated before layer4
# itself, then a 1x1 bottleneck with bias and a ReLU; three upsamplings that
# double the size with aligned corners; a 1x1 to the embedding and a
# log-softmax; an unused classifier. posekit's `ColorStreamVariant::Released`.


class ReleasedBlock(nn.Module):
    def __init__(self, cin, planes, stride, dilation):
        super().__init__()
        self.conv1 = nn.Conv2d(cin, planes, 3, stride, dilation, dilation, bias=False)
        self.conv2 = nn.Conv2d(planes, planes, 3, 1, dilation, dilation, bias=False)
        self.downsample = (nn.Sequential(nn.Conv2d(cin, planes, 1, stride, bias=False))
                           if stride != 1 or cin != planes else None)

    def forward(self, x):
        short = x if self.downsample is None else self.downsample(x)
        return F.relu(self.conv2(F.relu(self.conv1(x))) + short)


class ReleasedResNet18(nn.Module):
    def __init__(self, in_ch=3):
        super().__init__()
        self.conv1 = nn.Conv2d(in_ch, 64, 7, 2, 3, bias=False)
        for i, (cin, planes, stride, dilation) in enumerate(
                [(64, 64, 1, 1), (64, 128, 2, 1), (128, 256, 1, 2), (256, 512, 1, 4)]):
            setattr(self, f"layer{i + 1}", nn.Sequential(ReleasedBlock(cin, planes, stride, 1),
                                                         ReleasedBlock(planes, planes, 1, dilation)))

    def forward(self, x):
        x = F.max_pool2d(F.relu(self.conv1(x)), 3, 2, 1)
        return self.layer4(self.layer3(self.layer2(self.layer1(x))))


class ReleasedPsp(nn.Module):
    def __init__(self, c, out, bins=(1, 2, 3, 6)):
        super().__init__()
        self.bins = bins
        self.stages = nn.ModuleList([nn.Sequential(nn.AdaptiveAvgPool2d(b), nn.Conv2d(c, c, 1, bias=False))
                                     for b in bins])
        self.bottleneck = nn.Conv2d(c * (len(bins) + 1), out, 1)

    def forward(self, x):
        h, w = x.shape[2:]
        maps = [F.interpolate(s(x), (h, w), mode="bilinear", align_corners=False) for s in self.stages]
        return F.relu(self.bottleneck(torch.cat(maps + [x], 1)))


class ReleasedUp(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Sequential(nn.Upsample(scale_factor=2, mode="bilinear", align_corners=True),
                                  nn.Conv2d(cin, cout, 3, padding=1), nn.PReLU())

    def forward(self, x):
        return self.conv(x)


class ReleasedPspNet(nn.Module):
    def __init__(self, c, classes=21):
        super().__init__()
        d1, d2, d3 = c["dec"]
        self.feats = ReleasedResNet18()
        self.psp = ReleasedPsp(512, c["psp"])
        self.drop_1 = nn.Dropout2d(c.get("psp_dropout", 0.3))
        self.up_1, self.up_2, self.up_3 = ReleasedUp(c["psp"], d1), ReleasedUp(d1, d2), ReleasedUp(d2, d3)
        self.drop_2 = nn.Dropout2d(c.get("decoder_dropout", 0.15))
        self.final = nn.Sequential(nn.Conv2d(d3, c["emb"], 1), nn.LogSoftmax(1))
        self.classifier = nn.Sequential(nn.Linear(256, 256), nn.ReLU(), nn.Linear(256, classes))

    def forward(self, x):
        p = self.drop_1(self.psp(self.feats(x)))
        p = self.drop_2(self.up_1(p))
        p = self.drop_2(self.up_2(p))
        return self.final(self.up_3(p))


class ReleasedStream(nn.Module):
    """`ModifiedResnet`: the PSPNet under `model.module` (DataParallel)."""

    def __init__(self, c):
        super().__init__()
        self.model = nn.Module()
        self.model.module = ReleasedPspNet(c)

    def forward(self, x):
        return self.model.module(x)


def released_posenet(c, objects):
    """DenseFusion's `PoseNet` in its own layout (the released checkpoints'
    keys): the stream above, the per-point fusion and the heads."""
    return PoseNet(dict(c, centred_point_scale_m=None), objects, cnn=ReleasedStream(c))


def quat_to_rot(q):
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1).view(*q.shape[:-1], 3, 3)


def df_loss(q, t, c, model_points, target, symmetric, w=0.015):
    b, p, _ = q.shape
    r = quat_to_rot(q)  # [B, P, 3, 3]
    pred = torch.einsum("bpij,bmj->bpmi", r, model_points) + t.unsqueeze(2)  # [B, P, M, 3]
    tgt = target.unsqueeze(1).expand_as(pred)
    d = []
    for i in range(b):
        if symmetric[i]:
            with torch.no_grad():
                idx = torch.cdist(pred[i], tgt[i]).argmin(2)  # [P, M]
            near = tgt[i].gather(1, idx.unsqueeze(2).expand(-1, -1, 3))
            d.append((pred[i] - near).norm(dim=2).mean(1))
        else:
            d.append((pred[i] - tgt[i]).norm(dim=2).mean(1))
    dist = torch.stack(d)
    return (dist * c - w * torch.log(c)).mean()


def main():
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    for name, c in CONFIGS.items():
        s, n, m = c["crop"], c["n"], c["m"]
        img = torch.randn(BATCH, 3, s, s)
        centre = torch.tensor([0.0, 0.0, 0.7])
        points = (torch.rand(BATCH, n, 3) - 0.5) * 0.1 + centre
        model_points = (torch.rand(BATCH, m, 3) - 0.5) * 0.1
        target = model_points + centre
        choose = (torch.arange(BATCH * n) * 7919 % (s * s)).view(BATCH, n)
        obj = torch.arange(BATCH) % OBJECTS
        symmetric = [i % 2 == 0 for i in range(BATCH)]
        group = f"densefusion_{name}_b{BATCH}_flex"
        est, ref = PoseNet(c), Refiner(c)
        est.eval()

        def forward():
            with torch.no_grad():
                q, t, conf, _ = est(img, points, choose, obj)
                best = conf.argmax(1)
                return (points + t)[torch.arange(BATCH), best]

        with torch.no_grad():
            q, t, conf, emb = est(img, points, choose, obj)
            best = conf.argmax(1)
            r0 = quat_to_rot(q[torch.arange(BATCH), best])
            t0 = (points + t)[torch.arange(BATCH), best]

        def refine():
            with torch.no_grad():
                framed = torch.einsum("bij,bni->bnj", r0, points - t0.unsqueeze(1))
                dq, dt = ref(framed, emb, obj)
                return torch.einsum("bij,bj->bi", r0, dt) + t0, r0 @ quat_to_rot(dq)

        for label, fn, module, args in [
            ("estimator_forward", forward, est, (img, points, choose, obj)),
            ("refiner_iteration", refine, None, ()),
        ]:
            r = measure_inference(f"{group}/{label}", fn, module, args, runs=10, warmup=2)
            if r is not None:
                print(f"densefusion {name} b{BATCH} {label}: median {r[0] * 1e3:.1f} ms "
                      f"(min {r[1] * 1e3:.1f}, max {r[2] * 1e3:.1f})")

        if not wanted(f"{group}/train_step"):
            continue
        train_net = PoseNet(c)
        train_net.train()
        optim = torch.optim.Adam(train_net.parameters(), lr=1e-4)

        def train_step():
            optim.zero_grad(set_to_none=True)
            q, t, conf, _ = train_net(img, points, choose, obj)
            df_loss(q, points + t, conf, model_points, target, symmetric).backward()
            optim.step()

        med, lo, hi = measure_ms(train_step, runs=10, warmup=2, key=f"{group}/train_step")
        print(f"densefusion {name} b{BATCH} train_step: median {med:.1f} ms (min {lo:.1f}, max {hi:.1f})")

if __name__ == "__main__":
    main()
