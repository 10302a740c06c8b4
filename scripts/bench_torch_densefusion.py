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

from benchutil import measure_ms

BATCH = 8
OBJECTS = 7

CONFIGS = {
    "cpu_tiny": dict(dilation=(False, False, True), psp=256, rrb=64, dec=(64, 32, 32), emb=16,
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
        self.down = None
        if stride != 1 or cin != planes:
            self.down = nn.Sequential(nn.Conv2d(cin, planes, 1, stride, bias=False), nn.BatchNorm2d(planes))

    def forward(self, x):
        idt = x if self.down is None else self.down(x)
        h = F.relu(self.bn1(self.conv1(x)))
        return F.relu(self.bn2(self.conv2(h)) + idt)


class ResNet18(nn.Module):
    def __init__(self, dilation):
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, 7, 2, 3, bias=False)
        self.bn1 = nn.BatchNorm2d(64)
        layers, cin, d = [], 64, 1
        for i, planes in enumerate([64, 128, 256, 512]):
            stride, prev = (1 if i == 0 else 2), d
            if i > 0 and dilation[i - 1]:
                d *= stride
                stride = 1
            layers.append(nn.Sequential(Block(cin, planes, stride, prev), Block(planes, planes, 1, d)))
            cin = planes
        self.layers = nn.ModuleList(layers)

    def forward(self, x):
        x = F.max_pool2d(F.relu(self.bn1(self.conv1(x))), 3, 2, 1)
        c2 = self.layers[0](x)
        c3 = self.layers[1](c2)
        c4 = self.layers[2](c3)
        return c3, c4, self.layers[3](c4)


def cbr(cin, cout, k):
    return nn.Sequential(nn.Conv2d(cin, cout, k, padding=k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU())


class Ppm(nn.Module):
    def __init__(self, cin, cout, bins=(1, 2, 3, 6)):
        super().__init__()
        self.bins = bins
        c = cin // len(bins)
        self.stages = nn.ModuleList([cbr(cin, c, 1) for _ in bins])
        self.bottleneck = cbr(cin + c * len(bins), cout, 3)

    def forward(self, x):
        h, w = x.shape[2:]
        maps = [x] + [F.interpolate(s(F.adaptive_avg_pool2d(x, b)), (h, w), mode="bilinear", align_corners=True)
                      for s, b in zip(self.stages, self.bins)]
        return self.bottleneck(torch.cat(maps, 1))


class Rrb(nn.Module):
    def __init__(self, cin, cout):
        super().__init__()
        self.conv1x1 = nn.Conv2d(cin, cout, 1)
        self.conv_bn_relu = cbr(cout, cout, 3)
        self.conv3x3 = nn.Conv2d(cout, cout, 3, padding=1)

    def forward(self, x):
        x = self.conv1x1(x)
        return F.relu(x + self.conv3x3(self.conv_bn_relu(x)))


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
        self.drop_1, self.drop_2 = nn.Dropout2d(0.3), nn.Dropout2d(0.15)
        self.final = nn.Conv2d(d3, c["emb"], 1)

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
        return F.log_softmax(self.final(self.up_3(x, (h, w))), 1)


def c1(i, o):
    return nn.Conv1d(i, o, 1)


class PoseNet(nn.Module):
    def __init__(self, c):
        super().__init__()
        self.cnn = ColorStream(c)
        w1, w2, gh, gw, e = c["w1"], c["w2"], c["gh"], c["gw"], c["emb"]
        self.conv1, self.e_conv1 = c1(3, w1), c1(e, w1)
        self.conv2, self.e_conv2 = c1(w1, w2), c1(w1, w2)
        self.conv5, self.conv6 = c1(2 * w2, gh), c1(gh, gw)
        fused = 2 * w1 + 2 * w2 + gw
        h1, h2, h3 = c["heads"]
        self.heads = nn.ModuleList([
            nn.Sequential(c1(fused, h1), nn.ReLU(), c1(h1, h2), nn.ReLU(), c1(h2, h3), nn.ReLU(), c1(h3, k * OBJECTS))
            for k in (4, 3, 1)])

    def forward(self, img, points, choose, obj):
        b, n, _ = points.shape
        emb = self.cnn(img)
        e = emb.shape[1]
        emb = emb.view(b, e, -1).gather(2, choose.view(b, 1, n).expand(b, e, n))
        x = F.relu(self.conv1(points.transpose(1, 2)))
        em = F.relu(self.e_conv1(emb))
        f1 = torch.cat([x, em], 1)
        x, em = F.relu(self.conv2(x)), F.relu(self.e_conv2(em))
        f2 = torch.cat([x, em], 1)
        g = F.relu(self.conv6(F.relu(self.conv5(f2)))).mean(2, keepdim=True).expand(-1, -1, n)
        fused = torch.cat([f1, f2, g], 1)
        outs = []
        for head, k in zip(self.heads, (4, 3, 1)):
            y = head(fused).view(b, OBJECTS, k, n)
            outs.append(y.gather(1, obj.view(b, 1, 1, 1).expand(b, 1, k, n)).view(b, k, n).transpose(1, 2))
        return outs[0], outs[1], torch.sigmoid(outs[2]).squeeze(2), emb


class Refiner(nn.Module):
    def __init__(self, c):
        super().__init__()
        w1, w2, gh, gw, e = c["w1"], c["w2"], c["gh"], c["gw"], c["emb"]
        self.conv1, self.e_conv1 = c1(3, w1), c1(e, w1)
        self.conv2, self.e_conv2 = c1(w1, w2), c1(w1, w2)
        self.conv5, self.conv6 = c1(2 * w1 + 2 * w2, gh), c1(gh, gw)
        r1, r2 = c["rheads"]
        self.r = nn.Sequential(nn.Linear(gw, r1), nn.ReLU(), nn.Linear(r1, r2), nn.ReLU(), nn.Linear(r2, 4 * OBJECTS))
        self.t = nn.Sequential(nn.Linear(gw, r1), nn.ReLU(), nn.Linear(r1, r2), nn.ReLU(), nn.Linear(r2, 3 * OBJECTS))

    def forward(self, points, emb, obj):
        b = points.shape[0]
        x = F.relu(self.conv1(points.transpose(1, 2)))
        em = F.relu(self.e_conv1(emb))
        f1 = torch.cat([x, em], 1)
        f2 = torch.cat([F.relu(self.conv2(x)), F.relu(self.e_conv2(em))], 1)
        g = F.relu(self.conv6(F.relu(self.conv5(torch.cat([f1, f2], 1))))).mean(2)
        r = self.r(g).view(b, OBJECTS, 4).gather(1, obj.view(b, 1, 1).expand(b, 1, 4)).view(b, 4)
        t = self.t(g).view(b, OBJECTS, 3).gather(1, obj.view(b, 1, 1).expand(b, 1, 3)).view(b, 3)
        return r, t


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

        train_net = PoseNet(c)
        train_net.train()
        optim = torch.optim.Adam(train_net.parameters(), lr=1e-4)

        def train_step():
            optim.zero_grad(set_to_none=True)
            q, t, conf, _ = train_net(img, points, choose, obj)
            df_loss(q, points + t, conf, model_points, target, symmetric).backward()
            optim.step()

        for label, fn in [("estimator_forward", forward), ("refiner_iteration", refine), ("train_step", train_step)]:
            med, lo, hi = measure_ms(fn, runs=10, warmup=2)
            print(f"densefusion {name} b{BATCH} {label}: median {med:.1f} ms (min {lo:.1f}, max {hi:.1f})")


if __name__ == "__main__":
    main()
