"""Blocks the PyTorch twins (scripts/bench_torch_*.py) and the fixture
scripts share, written as posekit's modules are and with their field names,
so that a twin's state dict holds posekit's parameter paths."""
import torch
import torch.nn as nn
import torch.nn.functional as F


class ConvNormAct(nn.Module):
    """posekit_nn::blocks::ConvNormAct: a convolution with "same" padding
    (a bias only without batch norm, unless `bias` says), an optional batch
    norm, then a ReLU, or a leaky ReLU of `slope`."""

    def __init__(self, cin, cout, k=3, stride=1, bn=True, bias=None, slope=None):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride, k // 2, bias=(not bn) if bias is None else bias)
        self.bn = nn.BatchNorm2d(cout) if bn else None
        self.slope = slope

    def forward(self, x):
        x = self.conv(x)
        if self.bn is not None:
            x = self.bn(x)
        if self.slope is None:
            return F.relu(x, inplace=True)
        return F.leaky_relu(x, self.slope, inplace=True)


class Ppm(nn.Module):
    """PSPNet's pyramid pooling (posekit_nn::blocks::Ppm): per bin an average
    pool, a 1x1 Conv-BN-ReLU to `cin / len(bins)` channels and a bilinear
    resize (aligned corners) back; the input and the bins concatenated into a
    3x3 Conv-BN-ReLU."""

    def __init__(self, cin, cout, bins=(1, 2, 3, 6)):
        super().__init__()
        self.bins = bins
        c = cin // len(bins)
        self.stages = nn.ModuleList([ConvNormAct(cin, c, 1) for _ in bins])
        self.bottleneck = ConvNormAct(cin + c * len(bins), cout, 3)

    def forward(self, x):
        h, w = x.shape[2:]
        maps = [x] + [F.interpolate(s(F.adaptive_avg_pool2d(x, b)), (h, w), mode="bilinear",
                                    align_corners=True) for s, b in zip(self.stages, self.bins)]
        return self.bottleneck(torch.cat(maps, 1))


class Rrb(nn.Module):
    """The refinement residual block (posekit_nn::blocks::Rrb): a 1x1
    convolution, then `relu(x + conv3x3(ConvNormAct(x)))`."""

    def __init__(self, cin, cout):
        super().__init__()
        self.conv1x1 = nn.Conv2d(cin, cout, 1)
        self.conv_bn_relu = ConvNormAct(cout, cout, 3)
        self.conv3x3 = nn.Conv2d(cout, cout, 3, padding=1)

    def forward(self, x):
        x = self.conv1x1(x)
        return F.relu(x + self.conv3x3(self.conv_bn_relu(x)))
