"""Architectures of the public models with published Jetson TensorRT latencies, for their per-node graph costs.

Only the graph's shapes matter for the estimator (FLOPs and bytes per node), so these are written from the
models' published configurations with random weights; nothing is downloaded and no third-party model package
is needed. Each builder's FLOPs are checked against the figure its authors publish (make_reference_graphs.py).

* YOLOv8 n/s/m/l/x (ultralytics' yolov8.yaml: Conv-BN-SiLU, C2f, SPPF, a decoupled Detect head with DFL),
  published 8.7 / 28.6 / 78.9 / 165.2 / 257.8 GFLOPs at 640x640.
* YOLOX-S with LeakyReLU (the Hailo model zoo's yolox_s_leaky, which Idein benchmarked): Focus stem,
  CSPDarknet (depth 0.33, width 0.50), SPP, PAFPN, decoupled head; 26.8 GFLOPs at 640x640. With SiLU and 4
  classes: the YOLOX-s NetsPresso timed.

Networks like ours (depthwise-heavy), as the sources that timed them built them:

* MobileNetV3 small / large (torchvision's configuration, which NetsPresso's checkpoints come from):
  2.54M / 5.48M parameters and 0.06 / 0.22 GMACs at 224x224 with 1000 classes.
* MixNet s / m / l as NetsPresso Trainer builds them (config/model/mixnet/*.yaml, backbones/experimental/
  mixnet.py): mixed depthwise kernels 3x3 to 11x11 as a channel split, one convolution per kernel size and a
  concat; grouped pointwise convolutions the same way; SE on the expanded channels; 4.13M / 5.01M / 7.33M
  parameters, 0.256 / 0.360 / 0.565 GMACs (NetsPresso lists 0.51 / 0.71 / 1.16 GFLOPs).
* EfficientViT B1-B3 (mit-han-lab/efficientvit, efficientvit/models): MBConv stages with 3x3 depthwise, then
  EfficientViT blocks (lightweight multi-scale linear attention: 1x1 qkv, a 5x5 depthwise + grouped 1x1
  aggregation, ReLU linear attention as two small matmuls, 1x1 projection; then an MBConv). Classification
  (B1 9.1M / 0.52 GMACs, B2 24M / 1.6G, B3 49M / 4.0G at 224x224) and segmentation heads (Cityscapes, ADE20K).

Dense references from the same source as the depthwise ones: ResNet-18 / 34 / 50 (torchvision's, 11.69M /
21.80M / 25.56M parameters, 1.82 / 3.67 / 4.11 GMACs).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Callable, Dict, Optional, Tuple

import torch
from torch import nn


def divisible(v: float, d: int = 8) -> int:
    return int(math.ceil(v / d) * d)


ACTIVATIONS = {"silu": nn.SiLU, "swish": nn.SiLU, "leaky": lambda: nn.LeakyReLU(0.1), "relu": nn.ReLU,
               "relu6": nn.ReLU6, "hswish": nn.Hardswish, "hsigmoid": nn.Hardsigmoid, "sigmoid": nn.Sigmoid}


def activation(name):
    return nn.Identity() if name is None else ACTIVATIONS[name]()


class Conv(nn.Sequential):
    """Conv-BN-activation as a Sequential, so that ascsw.export.fuse folds the BN as it does for our models."""

    def __init__(self, c1, c2, k=1, s=1, act="silu", groups=1):
        super().__init__(nn.Conv2d(c1, c2, k, s, k // 2, groups=groups, bias=False), nn.BatchNorm2d(c2),
                         activation(act))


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
    """YOLOX-S (depth 0.33, width 0.50), LeakyReLU (Hailo's variant) or SiLU (the original), 80 classes or fewer."""

    def __init__(self, act="leaky", classes=80):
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
        self.cls_preds = nn.ModuleList(nn.Conv2d(hw, classes, 1) for _ in range(3))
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




# --- MobileNetV3 (torchvision's configuration) -------------------------------------------------------------

def make_divisible(v: float, d: int = 8) -> int:
    """torchvision's channel rounding: the nearest multiple of d, never more than 10% below v."""
    new = max(d, int(v + d / 2) // d * d)
    return new + d if new < 0.9 * v else new


class SqueezeExcite(nn.Module):
    """Global average pool, 1x1 reduce + activation, 1x1 expand + gate, scale the input."""

    def __init__(self, c, squeeze, act="relu", gate="hsigmoid"):
        super().__init__()
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc1, self.fc2 = nn.Conv2d(c, squeeze, 1), nn.Conv2d(squeeze, c, 1)
        self.act, self.gate = activation(act), activation(gate)

    def forward(self, x):
        return x * self.gate(self.fc2(self.act(self.fc1(self.pool(x)))))


class MobileNetV3Block(nn.Module):
    def __init__(self, c1, k, expanded, c2, se, act, stride):
        super().__init__()
        layers = [] if expanded == c1 else [Conv(c1, expanded, 1, act=act)]
        layers.append(Conv(expanded, expanded, k, stride, act=act, groups=expanded))
        if se:
            layers.append(SqueezeExcite(expanded, make_divisible(expanded // 4)))
        layers.append(Conv(expanded, c2, 1, act=None))
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and c1 == c2

    def forward(self, x):
        y = self.block(x)
        return x + y if self.residual else y


# (input, kernel, expanded, output, SE, activation, stride), torchvision's _mobilenet_v3_conf
MOBILENETV3 = {
    "small": ([(16, 3, 16, 16, True, "relu", 2), (16, 3, 72, 24, False, "relu", 2), (24, 3, 88, 24, False, "relu", 1),
               (24, 5, 96, 40, True, "hswish", 2), (40, 5, 240, 40, True, "hswish", 1),
               (40, 5, 240, 40, True, "hswish", 1), (40, 5, 120, 48, True, "hswish", 1),
               (48, 5, 144, 48, True, "hswish", 1), (48, 5, 288, 96, True, "hswish", 2),
               (96, 5, 576, 96, True, "hswish", 1), (96, 5, 576, 96, True, "hswish", 1)], 1024),
    "large": ([(16, 3, 16, 16, False, "relu", 1), (16, 3, 64, 24, False, "relu", 2), (24, 3, 72, 24, False, "relu", 1),
               (24, 5, 72, 40, True, "relu", 2), (40, 5, 120, 40, True, "relu", 1), (40, 5, 120, 40, True, "relu", 1),
               (40, 3, 240, 80, False, "hswish", 2), (80, 3, 200, 80, False, "hswish", 1),
               (80, 3, 184, 80, False, "hswish", 1), (80, 3, 184, 80, False, "hswish", 1),
               (80, 3, 480, 112, True, "hswish", 1), (112, 3, 672, 112, True, "hswish", 1),
               (112, 5, 672, 160, True, "hswish", 2), (160, 5, 960, 160, True, "hswish", 1),
               (160, 5, 960, 160, True, "hswish", 1)], 1280),
}


class MobileNetV3(nn.Module):
    def __init__(self, size: str, classes: int = 1000):
        super().__init__()
        blocks, last = MOBILENETV3[size]
        layers = [Conv(3, 16, 3, 2, act="hswish")] + [MobileNetV3Block(*b) for b in blocks]
        final = 6 * blocks[-1][3]
        layers.append(Conv(blocks[-1][3], final, 1, act="hswish"))
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.classifier = nn.Sequential(nn.Linear(final, last), nn.Hardswish(), nn.Linear(last, classes))

    def forward(self, x):
        return self.classifier(torch.flatten(self.pool(self.features(x)), 1))


# --- MixNet (NetsPresso Trainer's build) ---------------------------------------------------------------------

class ChannelSplitConv(nn.Module):
    """One convolution per equal channel chunk, then a concat: NetsPresso's MDConv (a depthwise kernel size per
    chunk) and GPConv (grouped 1x1) export as Split -> several Conv -> Concat."""

    def __init__(self, c1, c2, kernels, stride=1, depthwise=False):
        super().__init__()
        n = len(kernels)
        assert c1 % n == 0 and c2 % n == 0, (c1, c2, kernels)
        a, b = c1 // n, c2 // n
        self.convs = nn.ModuleList(nn.Conv2d(a, b, k, stride, k // 2, groups=a if depthwise else 1, bias=False)
                                   for k in kernels)

    def forward(self, x):
        if len(self.convs) == 1:
            return self.convs[0](x)
        return torch.cat([conv(part) for conv, part in zip(self.convs, torch.chunk(x, len(self.convs), 1))], 1)


class MixBlock(nn.Module):
    def __init__(self, c1, c2, expand, kernels, exp_groups, poi_groups, stride, act, se_reduction):
        super().__init__()
        hidden = c1 * expand
        layers = []
        if expand != 1:
            layers += [ChannelSplitConv(c1, hidden, [1] * exp_groups), nn.BatchNorm2d(hidden), activation(act)]
        layers += [ChannelSplitConv(hidden, hidden, kernels, stride, depthwise=True), nn.BatchNorm2d(hidden),
                   activation(act)]
        if se_reduction:
            layers.append(SqueezeExcite(hidden, max(1, int(c1 / se_reduction)), act=act, gate="sigmoid"))
        layers += [ChannelSplitConv(hidden, c2, [1] * poi_groups), nn.BatchNorm2d(c2)]
        self.block = nn.Sequential(*layers)
        self.residual = stride == 1 and c1 == c2

    def forward(self, x):
        y = self.block(x)
        return x + y if self.residual else y


# per block group: (expand, out, repeats, kernel sizes, expansion groups, pointwise groups, stride, act, SE reduction)
# from NetsPresso Trainer's config/model/mixnet/mixnet-{s,m}-classification.yaml; l = m at width 1.3
MIXNET = {
    "s": (16, [(1, 16, 1, [3], 1, 1, 1, "relu", None), (6, 24, 1, [3], 2, 2, 2, "relu", None),
               (3, 24, 1, [3], 2, 2, 1, "relu", None), (6, 40, 1, [3, 5, 7], 1, 1, 2, "swish", 2),
               (6, 40, 3, [3, 5], 2, 2, 1, "swish", 2), (6, 80, 1, [3, 5, 7], 1, 2, 2, "swish", 4),
               (6, 80, 2, [3, 5], 1, 2, 1, "swish", 4), (6, 120, 1, [3, 5, 7], 2, 2, 1, "swish", 2),
               (3, 120, 2, [3, 5, 7, 9], 2, 2, 1, "swish", 2), (6, 200, 1, [3, 5, 7, 9, 11], 1, 1, 2, "swish", 2),
               (6, 200, 2, [3, 5, 7, 9], 1, 2, 1, "swish", 2)]),
    "m": (24, [(1, 24, 1, [3], 1, 1, 1, "relu", None), (6, 32, 1, [3, 5, 7], 2, 2, 2, "relu", None),
               (3, 32, 1, [3], 2, 2, 1, "relu", None), (6, 40, 1, [3, 5, 7, 9], 1, 1, 2, "swish", 2),
               (6, 40, 3, [3, 5], 2, 2, 1, "swish", 2), (6, 80, 1, [3, 5, 7], 1, 1, 2, "swish", 4),
               (6, 80, 3, [3, 5, 7, 9], 2, 2, 1, "swish", 4), (6, 120, 1, [3], 1, 1, 1, "swish", 2),
               (3, 120, 3, [3, 5, 7, 9], 2, 2, 1, "swish", 2), (6, 200, 1, [3, 5, 7, 9], 1, 1, 2, "swish", 2),
               (6, 200, 3, [3, 5, 7, 9], 1, 2, 1, "swish", 2)]),
}


class MixNet(nn.Module):
    def __init__(self, size: str, classes: int = 1000):
        super().__init__()
        stem, groups = MIXNET["m" if size == "l" else size]
        width = 1.3 if size == "l" else 1.0

        def ch(c):
            return c if width == 1.0 else make_divisible(c * width)

        layers, c1 = [Conv(3, ch(stem), 3, 2, act="relu")], ch(stem)
        for expand, c2, repeats, kernels, eg, pg, stride, act, se in groups:
            for i in range(repeats):
                layers.append(MixBlock(c1, ch(c2), expand, kernels, eg, pg, stride if i == 0 else 1, act, se))
                c1 = ch(c2)
        layers.append(Conv(c1, 1536, 1, act="relu"))
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(1536, classes)

    def forward(self, x):
        return self.fc(torch.flatten(self.pool(self.features(x)), 1))


# --- ResNet (torchvision's) -----------------------------------------------------------------------------------

class BasicBlock(nn.Module):
    expansion = 1

    def __init__(self, c1, c, stride):
        super().__init__()
        self.body = nn.Sequential(Conv(c1, c, 3, stride, act="relu"), Conv(c, c, 3, act=None))
        self.down = Conv(c1, c, 1, stride, act=None) if stride != 1 or c1 != c else None

    def forward(self, x):
        return torch.relu(self.body(x) + (x if self.down is None else self.down(x)))


class BottleneckBlock(nn.Module):
    expansion = 4

    def __init__(self, c1, c, stride):
        super().__init__()
        self.body = nn.Sequential(Conv(c1, c, 1, act="relu"), Conv(c, c, 3, stride, act="relu"),
                                  Conv(c, 4 * c, 1, act=None))
        self.down = Conv(c1, 4 * c, 1, stride, act=None) if stride != 1 or c1 != 4 * c else None

    def forward(self, x):
        return torch.relu(self.body(x) + (x if self.down is None else self.down(x)))


RESNETS = {18: (BasicBlock, (2, 2, 2, 2)), 34: (BasicBlock, (3, 4, 6, 3)), 50: (BottleneckBlock, (3, 4, 6, 3))}


class ResNet(nn.Module):
    def __init__(self, depth: int, classes: int = 1000):
        super().__init__()
        block, repeats = RESNETS[depth]
        layers, c1 = [Conv(3, 64, 7, 2, act="relu"), nn.MaxPool2d(3, 2, 1)], 64
        for i, (c, n) in enumerate(zip((64, 128, 256, 512), repeats)):
            for j in range(n):
                layers.append(block(c1, c, 2 if (j == 0 and i > 0) else 1))
                c1 = c * block.expansion
        self.features = nn.Sequential(*layers)
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Linear(c1, classes)

    def forward(self, x):
        return self.fc(torch.flatten(self.pool(self.features(x)), 1))


# --- EfficientViT B series (mit-han-lab/efficientvit) ----------------------------------------------------------

class ConvLayer(nn.Sequential):
    """EfficientViT's ConvLayer: conv (bias where it has no norm), optional BN, optional activation."""

    def __init__(self, c1, c2, k=1, s=1, groups=1, bias=False, norm=True, act=None):
        layers = [nn.Conv2d(c1, c2, k, s, k // 2, groups=groups, bias=bias)]
        layers += [nn.BatchNorm2d(c2)] if norm else []
        layers += [activation(act)] if act else []
        super().__init__(*layers)


class MBConvEV(nn.Sequential):
    """Inverted residual (1x1 expand, depthwise, 1x1 project); ``fewer_norm``: biases instead of the first BNs."""

    def __init__(self, c1, c2, stride=1, expand=4, fewer_norm=False, act="hswish"):
        mid = round(c1 * expand)
        super().__init__(ConvLayer(c1, mid, 1, bias=fewer_norm, norm=not fewer_norm, act=act),
                         ConvLayer(mid, mid, 3, stride, groups=mid, bias=fewer_norm, norm=not fewer_norm, act=act),
                         ConvLayer(mid, c2, 1))


class DSConvEV(nn.Sequential):
    def __init__(self, c1, c2, stride=1, act="hswish"):
        super().__init__(ConvLayer(c1, c1, 3, stride, groups=c1, act=act), ConvLayer(c1, c2, 1))


class Residual(nn.Module):
    def __init__(self, main, shortcut=True):
        super().__init__()
        self.main, self.shortcut = main, shortcut

    def forward(self, x):
        return self.main(x) + x if self.shortcut else self.main(x)


class LiteMLA(nn.Module):
    """Lightweight multi-scale ReLU linear attention (one 5x5 aggregation scale, as in the B series)."""

    def __init__(self, c, dim, scale=5, eps=1e-15):
        super().__init__()
        heads = c // dim
        total = heads * dim
        self.dim, self.eps = dim, eps
        self.qkv = ConvLayer(c, 3 * total, 1, norm=False)
        self.aggreg = nn.Sequential(nn.Conv2d(3 * total, 3 * total, scale, 1, scale // 2, groups=3 * total, bias=False),
                                    nn.Conv2d(3 * total, 3 * total, 1, groups=3 * heads, bias=False))
        self.proj = ConvLayer(2 * total, c, 1)

    def forward(self, x):
        qkv = self.qkv(x)
        qkv = torch.cat([qkv, self.aggreg(qkv)], 1)
        b, _, h, w = qkv.shape
        qkv = qkv.reshape(b, -1, 3 * self.dim, h * w)
        q, k, v = torch.relu(qkv[:, :, :self.dim]), torch.relu(qkv[:, :, self.dim:2 * self.dim]), qkv[:, :, 2 * self.dim:]
        v = nn.functional.pad(v, (0, 0, 0, 1), value=1.0)
        out = torch.matmul(torch.matmul(v, k.transpose(-1, -2)), q)
        out = out[:, :, :-1] / (out[:, :, -1:] + self.eps)
        return self.proj(out.reshape(b, -1, h, w))


EFFICIENTVIT_B = {0: ([8, 16, 32, 64, 128], [1, 2, 2, 2, 2], 16), 1: ([16, 32, 64, 128, 256], [1, 2, 3, 3, 4], 16),
                  2: ([24, 48, 96, 192, 384], [1, 3, 4, 4, 6], 32), 3: ([32, 64, 128, 256, 512], [1, 4, 6, 6, 9], 32)}
EFFICIENTVIT_CLS_HEAD = {0: (1024, 1280), 1: (1536, 1600), 2: (2304, 2560), 3: (2304, 2560)}
EFFICIENTVIT_SEG_HEAD = {0: (32, 1), 1: (64, 3), 2: (96, 3), 3: (128, 3)}  # head width, depth


class EfficientViTBackbone(nn.Module):
    def __init__(self, variant: int):
        super().__init__()
        widths, depths, dim = EFFICIENTVIT_B[variant]
        stem = [ConvLayer(3, widths[0], 3, 2, act="hswish")]
        stem += [Residual(DSConvEV(widths[0], widths[0])) for _ in range(depths[0])]
        self.stages = nn.ModuleList([nn.Sequential(*stem)])
        c1 = widths[0]
        for w, d in zip(widths[1:3], depths[1:3]):
            self.stages.append(nn.Sequential(*(Residual(MBConvEV(c1 if i == 0 else w, w, 2 if i == 0 else 1),
                                                        shortcut=i > 0) for i in range(d))))
            c1 = w
        for w, d in zip(widths[3:], depths[3:]):
            blocks = [Residual(MBConvEV(c1, w, 2, fewer_norm=True), shortcut=False)]
            for _ in range(d):
                blocks += [Residual(LiteMLA(w, dim)), Residual(MBConvEV(w, w, fewer_norm=True))]
            self.stages.append(nn.Sequential(*blocks))
            c1 = w
        self.widths = widths

    def forward(self, x):
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        return feats


class EfficientViTCls(nn.Module):
    def __init__(self, variant: int, classes: int = 1000):
        super().__init__()
        self.backbone = EfficientViTBackbone(variant)
        w0, w1 = EFFICIENTVIT_CLS_HEAD[variant]
        self.head = ConvLayer(self.backbone.widths[-1], w0, 1, act="hswish")
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc1, self.norm, self.fc2 = nn.Linear(w0, w1, bias=False), nn.LayerNorm(w1), nn.Linear(w1, classes)

    def forward(self, x):
        y = torch.flatten(self.pool(self.head(self.backbone(x)[-1])), 1)
        return self.fc2(nn.functional.hardswish(self.norm(self.fc1(y))))


class EfficientViTSeg(nn.Module):
    """Backbone, then the SegHead: stride 32 / 16 / 8 features to the head width (1x1 + BN, bicubic upsampling to
    stride 8), summed, MBConv blocks, (a 1x1 expansion on Cityscapes), the 1x1 classifier at stride 8."""

    def __init__(self, variant: int, dataset: str):
        super().__init__()
        self.backbone = EfficientViTBackbone(variant)
        width, depth = EFFICIENTVIT_SEG_HEAD[variant]
        ws = self.backbone.widths
        self.inputs = nn.ModuleList(ConvLayer(c, width, 1) for c in (ws[4], ws[3], ws[2]))
        self.middle = nn.Sequential(*(Residual(MBConvEV(width, width)) for _ in range(depth)))
        classes, final = (19, 4) if dataset == "cityscapes" else (150, None)
        out = [ConvLayer(width, width * final, 1, act="hswish")] if final else []
        self.out = nn.Sequential(*out, ConvLayer(width * (final or 1), classes, 1, bias=True, norm=False))

    def forward(self, x):
        feats = self.backbone(x)
        y = 0
        for f, conv, factor in zip((feats[4], feats[3], feats[2]), self.inputs, (4, 2, 1)):
            z = conv(f)
            y = y + (nn.functional.interpolate(z, scale_factor=factor, mode="bicubic") if factor > 1 else z)
        return self.out(self.middle(y))


# --- the registry ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Reference:
    """A model with a published latency: how to build it with ``classes`` outputs, the input and classes its
    source timed, and its published size (``gflops``: 2 x MACs, and/or millions of parameters) at
    ``published_classes``, which the built graph is checked against within ``tolerance`` (parameters: within
    ``params_tolerance``, the published figure's rounding)."""

    build: Callable[[int], nn.Module]
    size: Tuple[int, int]
    classes: int
    gflops: Optional[float] = None
    params_m: Optional[float] = None
    published_classes: int = 1000
    tolerance: float = 0.01  # FLOPs: counting conventions and rounding differ between sources
    params_tolerance: float = 0.01
    where: str = ""


def _yolov8(scale):
    return Reference(lambda classes: YOLOv8(scale), (640, 640), 80, gflops={"n": 8.7, "s": 28.6, "m": 78.9,
                     "l": 165.2, "x": 257.8}[scale], published_classes=80, where="ultralytics yolov8.yaml")


REFERENCES: Dict[str, Reference] = {f"yolov8{s}": _yolov8(s) for s in YOLOV8_SCALES}
REFERENCES.update({
    "yolox_s_leaky": Reference(lambda classes: YOLOXS("leaky", classes), (640, 640), 80, gflops=26.8,
                               published_classes=80, where="Hailo model zoo yolox_s_leaky"),
    "yolox_s_4cls": Reference(lambda classes: YOLOXS("silu", classes), (640, 640), 4, gflops=26.81,
                              published_classes=80, where="NetsPresso Trainer benchmarks.md (YOLOX-s, 26.81G)"),
    # torchvision lists 0.06 / 0.22 GMACs (rounded: the tolerance is the rounding)
    "mobilenetv3_small": Reference(lambda classes: MobileNetV3("small", classes), (224, 224), 3, gflops=0.12,
                                   params_m=2.54, tolerance=0.09, where="torchvision model card, NetsPresso benchmarks.md"),
    "mobilenetv3_large": Reference(lambda classes: MobileNetV3("large", classes), (224, 224), 3, gflops=0.44,
                                   params_m=5.48, tolerance=0.03, where="torchvision model card, NetsPresso benchmarks.md"),
    "resnet18": Reference(lambda classes: ResNet(18, classes), (224, 224), 3, gflops=3.64, params_m=11.69,
                          where="torchvision / NetsPresso benchmarks.md"),
    "resnet34": Reference(lambda classes: ResNet(34, classes), (224, 224), 3, gflops=7.34, params_m=21.80,
                          where="torchvision / NetsPresso benchmarks.md"),
    "resnet50": Reference(lambda classes: ResNet(50, classes), (224, 224), 3, gflops=8.22, params_m=25.56,
                          where="torchvision / NetsPresso benchmarks.md"),
})
# NetsPresso's FLOPs for MixNet run 2-7% above 2 x the convolutions' and linear layers' MACs (its counter
# includes more than those); the parameter counts match to 0.1%
for _s, (_g, _p) in {"s": (0.51, 4.13), "m": (0.71, 5.01), "l": (1.16, 7.33)}.items():
    REFERENCES[f"mixnet_{_s}"] = Reference(lambda classes, s=_s: MixNet(s, classes), (224, 224), 3, gflops=_g,
                                           params_m=_p, tolerance=0.08, where="NetsPresso benchmarks.md")
for _v, (_macs, _p) in {1: (0.52, 9.1), 2: (1.6, 24.0), 3: (4.0, 49.0)}.items():
    for _r in (224, 256, 288):
        REFERENCES[f"efficientvit_b{_v}_r{_r}"] = Reference(
            lambda classes, v=_v: EfficientViTCls(v, classes), (_r, _r), 1000,
            gflops=2 * _macs * (_r / 224) ** 2 if _r == 224 else None, params_m=_p if _r == 224 else None,
            tolerance=0.05, params_tolerance=0.03,
            where="mit-han-lab/efficientvit applications/efficientvit_cls/README.md")
for (_v, _d), (_macs, _p) in {(0, "cityscapes"): (4.4, 0.7), (1, "cityscapes"): (25, 4.8),
                              (2, "cityscapes"): (74, 15), (3, "cityscapes"): (179, 40),
                              (1, "ade20k"): (3.1, 4.8), (2, "ade20k"): (9.1, 15), (3, "ade20k"): (22, 39)}.items():
    REFERENCES[f"efficientvit_seg_b{_v}_{_d}"] = Reference(
        lambda classes, v=_v, d=_d: EfficientViTSeg(v, d), (1024, 2048) if _d == "cityscapes" else (512, 512),
        19 if _d == "cityscapes" else 150, gflops=2 * _macs, params_m=_p,
        published_classes=19 if _d == "cityscapes" else 150, tolerance=0.08, params_tolerance=0.05,
        where="mit-han-lab/efficientvit applications/efficientvit_seg/README.md")

MODELS = {name: (lambda r=r: r.build(r.classes)) for name, r in REFERENCES.items()}
