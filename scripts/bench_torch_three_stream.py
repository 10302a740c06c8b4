#!/usr/bin/env python3
"""PyTorch reference for `cargo bench -p posekit-train --bench three_stream`.

Requirements: Python 3.10+, torch 2.x (`pip install torch`).
The same networks and shapes as the Rust benchmark, written here layer for
layer after posekit's three-stream networks:

- the three-stream segmentation (crates/models/src/three_stream_seg.rs):
  RGB, depth and fused SegNet-style streams of 3x3 Conv-BN-ReLU stages with
  2x2 max-pooling with indices, CM modules (each stream gated by the other's
  CBAM-style 7x7 spatial attention) at every stage, CL modules (the
  low-level attention max-pooled onto the next stage) per stream, the fused
  stream started by a 1x1 Conv-BN-ReLU of the first stage and fed the
  guided RGB and depth features, max-unpooling decoders with additive skips,
  a 3x3 head over the three decoders; per-pixel cross-entropy;
- the CBAM pose network (crates/models/src/three_stream_pose.rs): two
  DenseFusion PSPNet streams (RGB; one-channel mask), CBAM on both
  embedding maps, DenseFusion's per-point fusion with a 1-D CBAM on the
  first geometry features, the mask features fused by a 1x1 conv,
  DenseFusion's heads, confidence-weighted loss and refiner.

Timed like the Rust benchmark: segmentation of one frame (eval, no_grad,
arg-max) at 160x128 (cpu_tiny), 320x256 (default) and 640x480 (full widths),
the training step of cpu_tiny (batch 8) and default (batch 2); pose of four
objects with two refiner iterations and the training step of batch 8 for
cpu_tiny and the paper's sizes. Prints the median and the spread of 10 runs
after 2 warm-ups, in milliseconds.

Usage: python3 scripts/bench_torch_three_stream.py [seg|pose]
"""
import sys

import torch
import torch.nn as nn
import torch.nn.functional as F

from bench_torch_densefusion import OBJECTS, PoseNet, Refiner, ResNet18, Up, c1, df_loss, quat_to_rot
from benchutil import measure_inference, measure_ms, wanted
from twin_blocks import ConvNormAct, Ppm

# --- segmentation -----------------------------------------------------------


class Gate(nn.Module):
    """CBAM spatial attention: sigmoid(conv7x7([mean_c; max_c]))."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(2, 1, 7, padding=3)

    def forward(self, x):
        return torch.sigmoid(self.conv(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)))


class CrossModal(nn.Module):
    def __init__(self):
        super().__init__()
        self.rgb_gate, self.depth_gate = Gate(), Gate()


class CrossLayer(nn.Module):
    def __init__(self):
        super().__init__()
        self.gate = Gate()


class Block(nn.Module):
    def __init__(self, cin, mid, out, count):
        super().__init__()
        self.layers = nn.ModuleList([ConvNormAct(cin if k == 0 else mid, out if k + 1 == count else mid)
                                     for k in range(count)])

    def forward(self, x):
        for layer in self.layers:
            x = layer(x)
        return x


def block(cin, mid, out, count):
    return Block(cin, mid, out, count)


class ThreeStreamSeg(nn.Module):
    def __init__(self, classes, widths, convs):
        super().__init__()
        s = len(widths)
        self.rgb_encoder = nn.ModuleList([block(3 if i == 0 else widths[i - 1], widths[i], widths[i], convs[i])
                                          for i in range(s)])
        self.depth_encoder = nn.ModuleList([block(1 if i == 0 else widths[i - 1], widths[i], widths[i], convs[i])
                                            for i in range(s)])
        self.fused_encoder = nn.ModuleList([block(widths[i - 1], widths[i], widths[i], convs[i])
                                            for i in range(1, s)])
        self.fusion = ConvNormAct(2 * widths[0], widths[0], 1)
        self.cross_modal = nn.ModuleList([CrossModal() for _ in range(s)])
        for name in ("rgb", "depth", "fused"):
            setattr(self, f"cross_layer_{name}", nn.ModuleList([CrossLayer() for _ in range(1, s)]))

        def decoder():
            return nn.ModuleList([block(widths[i], widths[i], widths[i] if i == 0 else widths[i - 1], convs[i])
                                  for i in reversed(range(s))])

        self.rgb_decoder, self.depth_decoder, self.fused_decoder = decoder(), decoder(), decoder()
        self.head = nn.Conv2d(3 * widths[0], classes, 3, padding=1)

    def forward(self, rgb, depth):
        r, d, f = rgb, depth, None
        prev, skips, pools = None, [], []
        cross_layer = (self.cross_layer_rgb, self.cross_layer_depth, self.cross_layer_fused)
        for s in range(len(self.rgb_encoder)):
            rs, ds = self.rgb_encoder[s](r), self.depth_encoder[s](d)
            fs = None if f is None else self.fused_encoder[s - 1](f)
            if prev is not None:
                low = [cross_layer[k][s - 1].gate(prev[k]) for k in range(3)]
                up = lambda a, x: x * F.interpolate(F.max_pool2d(a, 2, 2, ceil_mode=True), x.shape[2:], mode="nearest")
                rs, ds, fs = up(low[0], rs), up(low[1], ds), up(low[2], fs)
            cm = self.cross_modal[s]
            a_r, a_d = cm.rgb_gate(rs), cm.depth_gate(ds)
            rs, ds = F.relu(rs * a_d), F.relu(ds * a_r)
            fs = self.fusion(torch.cat([rs, ds], 1)) if fs is None else fs + rs + ds
            p = [F.max_pool2d(x, 2, 2, return_indices=True) for x in (rs, ds, fs)]
            r, d, f = p[0][0], p[1][0], p[2][0]
            prev = (rs, ds, fs)
            skips.append((rs, ds, fs))
            pools.append(p)
        outs = []
        n = len(self.rgb_encoder)
        for k, dec in enumerate((self.rgb_decoder, self.depth_decoder, self.fused_decoder)):
            x = pools[-1][k][0]
            for j, blk in enumerate(dec):
                s = n - 1 - j
                x = F.max_unpool2d(x, pools[s][k][1], 2, 2, output_size=skips[s][k].shape[2:])
                x = blk(x + skips[s][k])
            outs.append(x)
        return self.head(torch.cat(outs, 1))


SEG = {
    "cpu_tiny": dict(widths=[16, 32, 64, 64], convs=[1, 1, 2, 2], size=(160, 128), batch=8),
    "default": dict(widths=[64, 128, 256, 512, 512], convs=[2, 2, 3, 3, 3], size=(320, 256), batch=2),
    "paper": dict(widths=[64, 128, 256, 512, 512], convs=[2, 2, 3, 3, 3], size=(640, 480), batch=None),
}


def bench_seg():
    for name, c in SEG.items():
        w, h = c["size"]
        group = f"three_stream_seg_{name}_{w}x{h}_flex"
        key = f"{group}/segment_frame"
        if wanted(key, inference=True):
            net = ThreeStreamSeg(OBJECTS + 1, c["widths"], c["convs"]).eval()
            rgb, dep = torch.randn(1, 3, h, w), torch.randn(1, 1, h, w)

            def segment():
                with torch.no_grad():
                    return net(rgb, dep).argmax(1)

            r = measure_inference(key, segment, net, (rgb, dep), runs=10, warmup=2)
            print(f"three_stream_seg {name} {w}x{h} segment_frame: median {r[0] * 1e3:.1f} ms "
                  f"(min {r[1] * 1e3:.1f}, max {r[2] * 1e3:.1f})")
        b = c["batch"]
        key = f"{group}/train_step_b{b}"
        if b is None or not wanted(key):
            continue
        train = ThreeStreamSeg(OBJECTS + 1, c["widths"], c["convs"]).train()
        optim = torch.optim.Adam(train.parameters(), lr=1e-4)
        rgb, dep = torch.randn(b, 3, h, w), torch.randn(b, 1, h, w)
        labels = (torch.arange(b * h * w) // 97 % (OBJECTS + 1)).view(b, h, w)

        def step():
            optim.zero_grad(set_to_none=True)
            F.cross_entropy(train(rgb, dep), labels).backward()
            optim.step()

        med, lo, hi = measure_ms(step, runs=10, warmup=2, key=key)
        print(f"three_stream_seg {name} {w}x{h} train_step_b{b}: median {med:.1f} ms (min {lo:.1f}, max {hi:.1f})")

# --- pose -------------------------------------------------------------------


class Stream(nn.Module):
    """DenseFusion's PSPNet stream: ResNet-18, PPM, three upsamplings, log-softmax."""

    def __init__(self, c, psp, dec, in_ch):
        super().__init__()
        self.feats = ResNet18(c["dilation"])
        if in_ch != 3:
            self.feats.conv1 = nn.Conv2d(in_ch, 64, 7, 2, 3, bias=False)
        self.psp = Ppm(512, psp)
        d1, d2, d3 = dec
        self.up_1, self.up_2, self.up_3 = Up(psp, d1), Up(d1, d2), Up(d2, d3)
        self.drop_1 = nn.Dropout2d(c.get("psp_dropout", 0.3))
        self.drop_2 = nn.Dropout2d(c.get("decoder_dropout", 0.15))
        self.final_conv = nn.Conv2d(d3, c["emb"], 1)

    def forward(self, x):
        h, w = x.shape[2:]
        _, _, c5 = self.feats(x)
        fh, fw = c5.shape[2:]
        x = self.drop_1(self.psp(c5))
        x = self.drop_2(self.up_1(x, (2 * fh, 2 * fw)))
        x = self.drop_2(self.up_2(x, (4 * fh, 4 * fw)))
        return F.log_softmax(self.final_conv(self.up_3(x, (h, w))), 1)


class Cbam2d(nn.Module):
    def __init__(self, c, r):
        super().__init__()
        h = max(1, c // r)
        self.mlp1, self.mlp2 = nn.Conv2d(c, h, 1), nn.Conv2d(h, c, 1)
        self.spatial = nn.Conv2d(2, 1, 7, padding=3)

    def forward(self, x):
        mlp = lambda t: self.mlp2(F.relu(self.mlp1(t)))
        x = x * torch.sigmoid(mlp(x.mean((2, 3), keepdim=True)) + mlp(x.amax((2, 3), keepdim=True)))
        return x * torch.sigmoid(self.spatial(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)))


class PointCbam(nn.Module):
    def __init__(self, c, r):
        super().__init__()
        h = max(1, c // r)
        self.mlp1, self.mlp2 = c1(c, h), c1(h, c)
        self.point = c1(2, 1)

    def forward(self, x):
        mlp = lambda t: self.mlp2(F.relu(self.mlp1(t)))
        x = x * torch.sigmoid(mlp(x.mean(2, keepdim=True)) + mlp(x.amax(2, keepdim=True)))
        return x * torch.sigmoid(self.point(torch.cat([x.mean(1, keepdim=True), x.amax(1, keepdim=True)], 1)))


class CbamPoseNet(nn.Module):
    """posekit's CbamPoseNet: `base` is DenseFusion's estimator on the plain
    PSPNet stream, beside it the mask stream, the three CBAMs and the 1x1
    that fuses the mask embedding into the per-point features."""

    def __init__(self, c, objects=OBJECTS):
        super().__init__()
        e, w1, w2, gw, r = c["emb"], c["w1"], c["w2"], c["gw"], c["r"]
        self.base = PoseNet(dict(c, centred_point_scale_m=None), objects,
                            cnn=Stream(c, c["psp"], c["dec"], 3))
        self.mask_cnn = Stream(c, c["mpsp"], c["mdec"], 1)
        self.cbam_rgb, self.cbam_mask, self.cbam_points = Cbam2d(e, r), Cbam2d(e, r), PointCbam(w1, r)
        fused = 2 * w1 + 2 * w2 + gw
        self.mask_fuse = c1(fused + e, fused)

    def forward(self, img, mask, points, choose, obj):
        b, n, _ = points.shape
        base, feat = self.base, self.base.feat

        def gather(m):
            e = m.shape[1]
            return m.view(b, e, -1).gather(2, choose.view(b, 1, n).expand(b, e, n))

        emb = gather(self.cbam_rgb(base.cnn(img)))
        memb = gather(self.cbam_mask(self.mask_cnn(mask)))
        x = self.cbam_points(F.relu(feat.conv1(points.transpose(1, 2))))
        em = F.relu(feat.e_conv1(emb))
        f1 = torch.cat([x, em], 1)
        x, em = F.relu(feat.conv2(x)), F.relu(feat.e_conv2(em))
        f2 = torch.cat([x, em], 1)
        g = F.relu(feat.conv6(F.relu(feat.conv5(f2)))).mean(2, keepdim=True).expand(-1, -1, n)
        fused = F.relu(self.mask_fuse(torch.cat([f1, f2, g, memb], 1)))
        outs = []
        for name, k in zip("rtc", (4, 3, 1)):
            y = base.head(name, fused).view(b, base.objects, k, n)
            outs.append(y.gather(1, obj.view(b, 1, 1, 1).expand(b, 1, k, n)).view(b, k, n).transpose(1, 2))
        return outs[0], outs[1], torch.sigmoid(outs[2]).squeeze(2), emb


POSE = {
    "cpu_tiny": dict(dilation=(False, False, True), psp=256, dec=(64, 32, 32), mpsp=128, mdec=(32, 16, 16), emb=16,
                     w1=32, w2=64, gh=128, gw=256, heads=(160, 64, 32), rheads=(128, 32), r=4, crop=48, n=512, m=100),
    "paper": dict(dilation=(False, True, True), psp=1024, dec=(256, 64, 64), mpsp=1024, mdec=(256, 64, 64), emb=32,
                  w1=64, w2=128, gh=512, gw=1024, heads=(640, 256, 128), rheads=(512, 128), r=16, crop=80, n=2000,
                  m=500),
}


def inputs(c, b):
    s, n, m = c["crop"], c["n"], c["m"]
    centre = torch.tensor([0.0, 0.0, 0.7])
    img = torch.randn(b, 3, s, s)
    col = torch.arange(s).view(1, 1, 1, s).expand(b, 1, s, s)
    mask = ((col > s // 4) & (col < 3 * s // 4)).float()
    points = (torch.rand(b, n, 3) - 0.5) * 0.1 + centre
    model_points = (torch.rand(b, m, 3) - 0.5) * 0.1
    choose = (torch.arange(b * n) * 7919 % (s * s)).view(b, n)
    obj = torch.arange(b) % OBJECTS
    return img, mask, points, choose, obj, model_points, model_points + centre


def bench_pose():
    for name, c in POSE.items():
        group = f"three_stream_pose_{name}_flex"
        key = f"{group}/pose_4_objects_refined_x2"
        if wanted(key, inference=True):
            est, ref = CbamPoseNet(c).eval(), Refiner(c).eval()
            img, mask, points, choose, obj, _, _ = inputs(c, 4)

            def pose():
                with torch.no_grad():
                    q, t, conf, emb = est(img, mask, points, choose, obj)
                    best = conf.argmax(1)
                    idx = torch.arange(4)
                    r, tt = quat_to_rot(q[idx, best]), (points + t)[idx, best]
                    for _ in range(2):
                        framed = torch.einsum("bij,bni->bnj", r, points - tt.unsqueeze(1))
                        dq, dt = ref(framed, emb, obj)
                        tt = torch.einsum("bij,bj->bi", r, dt) + tt
                        r = r @ quat_to_rot(dq)
                    return tt

            # Estimator and two refiner passes: no single module to export.
            r = measure_inference(key, pose, runs=10, warmup=2)
            if r is not None:
                print(f"three_stream_pose {name} pose_4_objects_refined_x2: median {r[0] * 1e3:.1f} ms "
                      f"(min {r[1] * 1e3:.1f}, max {r[2] * 1e3:.1f})")
        key = f"{group}/train_step_b8"
        if not wanted(key):
            continue
        net = CbamPoseNet(c).train()
        optim = torch.optim.Adam(net.parameters(), lr=1e-4)
        img, mask, points, choose, obj, model_points, target = inputs(c, 8)
        symmetric = [i % 2 == 0 for i in range(8)]

        def step():
            optim.zero_grad(set_to_none=True)
            q, t, conf, _ = net(img, mask, points, choose, obj)
            df_loss(q, points + t, conf, model_points, target, symmetric).backward()
            optim.step()

        med, lo, hi = measure_ms(step, runs=10, warmup=2, key=key)
        print(f"three_stream_pose {name} train_step_b8: median {med:.1f} ms (min {lo:.1f}, max {hi:.1f})")

if __name__ == "__main__":
    torch.manual_seed(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    which = sys.argv[1:] or ["seg", "pose"]
    if "seg" in which:
        bench_seg()
    if "pose" in which:
        bench_pose()
