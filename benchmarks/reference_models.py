"""Architectures of the public models with published Jetson TensorRT latencies, for their per-node graph costs.

Only the graph's shapes matter for the estimator (FLOPs and bytes per node), so these are written from the
models' published configurations with random weights; nothing is downloaded and no third-party model package
is needed. Each builder's FLOPs are checked against the figure its authors publish (make_reference_graphs.py).

* YOLOv8 n/s/m/l/x (ultralytics' yolov8.yaml: Conv-BN-SiLU, C2f, SPPF, a decoupled Detect head with DFL),
  published 8.7 / 28.6 / 78.9 / 165.2 / 257.8 GFLOPs at 640x640.
* YOLOX-S with LeakyReLU (the Hailo model zoo's yolox_s_leaky, which Idein benchmarked): Focus stem,
  CSPDarknet (depth 0.33, width 0.50), SPP, PAFPN, decoupled head; 26.8 GFLOPs at 640x640.
"""
from __future__ import annotations

import math

import torch
from torch import nn


def divisible(v: float, d: int = 8) -> int:
    return int(math.ceil(v / d) * d)


class Conv(nn.Sequential):
    """Conv-BN-activation as a Sequential, so that ascsw.export.fuse folds the BN as it does for our models."""

    def __init__(self, c1, c2, k=1, s=1, act="silu"):
        super().__init__(nn.Conv2d(c1, c2, k, s, k // 2, bias=False), nn.BatchNorm2d(c2),
                         nn.SiLU() if act == "silu" else nn.LeakyReLU(0.1))


class Bottleneck(nn.Module):
    def __init__(self, c, shortcut=True, e=1.0, act="silu", k=3):
        super().__init__()
        h = int(c * e)
        self.cv1, self.cv2 = Conv(c, h, 1 if k == 1 else 3, act=act), Conv(h, c, 3, act=act)
        self.add = shortcut

    def forward(self, x):
        y = self.cv2(self.cv1(x))
        return x + y if self.add else y


class C2f(nn.Module):
    def __init__(self, c1, c2, n=1, shortcut=False):
        super().__init__()
        self.c = int(c2 * 0.5)
        self.cv1, self.cv2 = Conv(c1, 2 * self.c, 1), Conv((2 + n) * self.c, c2, 1)
        self.m = nn.ModuleList(Bottleneck(self.c, shortcut) for _ in range(n))

    def forward(self, x):
        y = list(self.cv1(x).chunk(2, 1))
        for m in self.m:
            y.append(m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class SPPF(nn.Module):
    def __init__(self, c1, c2, k=5):
        super().__init__()
        h = c1 // 2
        self.cv1, self.cv2 = Conv(c1, h, 1), Conv(h * 4, c2, 1)
        self.m = nn.MaxPool2d(k, 1, k // 2)

    def forward(self, x):
        y = [self.cv1(x)]
        for _ in range(3):
            y.append(self.m(y[-1]))
        return self.cv2(torch.cat(y, 1))


class Detect(nn.Module):
    def __init__(self, ch, nc=80, reg_max=16):
        super().__init__()
        c2, c3 = max(16, ch[0] // 4, reg_max * 4), max(ch[0], min(nc, 100))
        self.box = nn.ModuleList(nn.Sequential(Conv(x, c2, 3), Conv(c2, c2, 3), nn.Conv2d(c2, 4 * reg_max, 1)) for x in ch)
        self.cls = nn.ModuleList(nn.Sequential(Conv(x, c3, 3), Conv(c3, c3, 3), nn.Conv2d(c3, nc, 1)) for x in ch)
        self.dfl = nn.Conv2d(reg_max, 1, 1, bias=False)
        self.reg_max, self.nc = reg_max, nc

    def forward(self, feats):
        out = torch.cat([torch.cat((b(f), c(f)), 1).flatten(2) for f, b, c in zip(feats, self.box, self.cls)], 2)
        box, cls = out.split((4 * self.reg_max, self.nc), 1)
        n = box.shape[-1]
        dist = self.dfl(box.view(1, 4, self.reg_max, n).transpose(2, 1).softmax(1)).view(1, 4, n)
        return torch.cat((dist, cls.sigmoid()), 1)


YOLOV8_SCALES = {"n": (0.33, 0.25, 1024), "s": (0.33, 0.50, 1024), "m": (0.67, 0.75, 768), "l": (1.0, 1.0, 512),
                 "x": (1.0, 1.25, 512)}


class YOLOv8(nn.Module):
    def __init__(self, scale: str):
        super().__init__()
        depth, width, cap = YOLOV8_SCALES[scale]

        def ch(c):
            return divisible(min(c, cap) * width)

        def rep(n):
            return max(round(n * depth), 1)

        c64, c128, c256, c512, c1024 = ch(64), ch(128), ch(256), ch(512), ch(1024)
        self.b0, self.b1 = Conv(3, c64, 3, 2), Conv(c64, c128, 3, 2)
        self.b2 = C2f(c128, c128, rep(3), True)
        self.b3, self.b4 = Conv(c128, c256, 3, 2), C2f(c256, c256, rep(6), True)
        self.b5, self.b6 = Conv(c256, c512, 3, 2), C2f(c512, c512, rep(6), True)
        self.b7, self.b8 = Conv(c512, c1024, 3, 2), C2f(c1024, c1024, rep(3), True)
        self.b9 = SPPF(c1024, c1024, 5)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        self.h12 = C2f(c1024 + c512, c512, rep(3))
        self.h15 = C2f(c512 + c256, c256, rep(3))
        self.h16, self.h18 = Conv(c256, c256, 3, 2), C2f(c256 + c512, c512, rep(3))
        self.h19, self.h21 = Conv(c512, c512, 3, 2), C2f(c512 + c1024, c1024, rep(3))
        self.detect = Detect((c256, c512, c1024))

    def forward(self, x):
        p3 = self.b4(self.b3(self.b2(self.b1(self.b0(x)))))
        p4 = self.b6(self.b5(p3))
        p5 = self.b9(self.b8(self.b7(p4)))
        h12 = self.h12(torch.cat((self.up(p5), p4), 1))
        h15 = self.h15(torch.cat((self.up(h12), p3), 1))
        h18 = self.h18(torch.cat((self.h16(h15), h12), 1))
        h21 = self.h21(torch.cat((self.h19(h18), p5), 1))
        return self.detect([h15, h18, h21])


class CSPLayer(nn.Module):
    def __init__(self, c1, c2, n=1, shortcut=True, act="leaky"):
        super().__init__()
        h = int(c2 * 0.5)
        self.cv1, self.cv2, self.cv3 = Conv(c1, h, 1, act=act), Conv(c1, h, 1, act=act), Conv(2 * h, c2, 1, act=act)
        self.m = nn.Sequential(*(Bottleneck(h, shortcut, 1.0, act, k=1) for _ in range(n)))

    def forward(self, x):
        return self.cv3(torch.cat((self.m(self.cv1(x)), self.cv2(x)), 1))


class YOLOXS(nn.Module):
    """YOLOX-S (depth 0.33, width 0.50) with LeakyReLU activations, 80 classes."""

    def __init__(self, act="leaky"):
        super().__init__()
        w = [32, 64, 128, 256, 512]
        self.stem = Conv(12, w[0], 3, act=act)  # Focus: space-to-depth, then a 3x3 conv
        self.dark2 = nn.Sequential(Conv(w[0], w[1], 3, 2, act), CSPLayer(w[1], w[1], 1, act=act))
        self.dark3 = nn.Sequential(Conv(w[1], w[2], 3, 2, act), CSPLayer(w[2], w[2], 3, act=act))
        self.dark4 = nn.Sequential(Conv(w[2], w[3], 3, 2, act), CSPLayer(w[3], w[3], 3, act=act))
        self.dark5_conv = Conv(w[3], w[4], 3, 2, act)
        self.spp_cv1, self.spp_cv2 = Conv(w[4], w[3], 1, act=act), Conv(w[3] * 4, w[4], 1, act=act)
        self.pools = nn.ModuleList(nn.MaxPool2d(k, 1, k // 2) for k in (5, 9, 13))
        self.dark5_csp = CSPLayer(w[4], w[4], 1, False, act)
        self.lateral0, self.c3_p4 = Conv(w[4], w[3], 1, act=act), CSPLayer(w[4], w[3], 1, False, act)
        self.reduce1, self.c3_p3 = Conv(w[3], w[2], 1, act=act), CSPLayer(w[3], w[2], 1, False, act)
        self.bu2, self.c3_n3 = Conv(w[2], w[2], 3, 2, act), CSPLayer(w[3], w[3], 1, False, act)
        self.bu1, self.c3_n4 = Conv(w[3], w[3], 3, 2, act), CSPLayer(w[4], w[4], 1, False, act)
        self.up = nn.Upsample(scale_factor=2, mode="nearest")
        hw = 128
        self.stems = nn.ModuleList(Conv(c, hw, 1, act=act) for c in (w[2], w[3], w[4]))
        self.cls_convs = nn.ModuleList(nn.Sequential(Conv(hw, hw, 3, act=act), Conv(hw, hw, 3, act=act)) for _ in range(3))
        self.reg_convs = nn.ModuleList(nn.Sequential(Conv(hw, hw, 3, act=act), Conv(hw, hw, 3, act=act)) for _ in range(3))
        self.cls_preds = nn.ModuleList(nn.Conv2d(hw, 80, 1) for _ in range(3))
        self.reg_preds = nn.ModuleList(nn.Conv2d(hw, 4, 1) for _ in range(3))
        self.obj_preds = nn.ModuleList(nn.Conv2d(hw, 1, 1) for _ in range(3))

    def forward(self, x):
        x = torch.cat((x[..., ::2, ::2], x[..., 1::2, ::2], x[..., ::2, 1::2], x[..., 1::2, 1::2]), 1)
        c3 = self.dark3(self.dark2(self.stem(x)))
        c4 = self.dark4(c3)
        s = self.spp_cv1(self.dark5_conv(c4))
        c5 = self.dark5_csp(self.spp_cv2(torch.cat([s] + [p(s) for p in self.pools], 1)))
        f0 = self.lateral0(c5)
        f1 = self.reduce1(self.c3_p4(torch.cat((self.up(f0), c4), 1)))
        p3 = self.c3_p3(torch.cat((self.up(f1), c3), 1))
        p4 = self.c3_n3(torch.cat((self.bu2(p3), f1), 1))
        p5 = self.c3_n4(torch.cat((self.bu1(p4), f0), 1))
        outs = []
        for i, f in enumerate((p3, p4, p5)):
            f = self.stems[i](f)
            c, r = self.cls_convs[i](f), self.reg_convs[i](f)
            outs.append(torch.cat((self.reg_preds[i](r), self.obj_preds[i](r).sigmoid(),
                                   self.cls_preds[i](c).sigmoid()), 1).flatten(2))
        return torch.cat(outs, 2)


MODELS = {f"yolov8{s}": (lambda s=s: YOLOv8(s)) for s in YOLOV8_SCALES}
MODELS["yolox_s_leaky"] = YOLOXS
PUBLISHED_GFLOPS = {"yolov8n": 8.7, "yolov8s": 28.6, "yolov8m": 78.9, "yolov8l": 165.2, "yolov8x": 257.8,
                    "yolox_s_leaky": 26.8}
