"""Context heads on the 320-channel high-level feature: ASPP, ASCSPP, CA, DAPPM, SPASPP (MODEL.md).

All convolutions are bias-free and followed by BatchNorm except CA's 1x1, as in the paper's reconstruction.
Every head maps `in_channels` to `out_channels` (256) at the same spatial size.
"""
from __future__ import annotations

from typing import List, Sequence

import torch
import torch.nn.functional as F
from torch import nn


def conv_bn_relu(cin: int, cout: int, kernel: int = 1, dilation: int = 1) -> nn.Sequential:
    padding = (kernel - 1) // 2 * dilation
    return nn.Sequential(
        nn.Conv2d(cin, cout, kernel, padding=padding, dilation=dilation, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


def bn_relu_conv(cin: int, cout: int, kernel: int = 1) -> nn.Sequential:
    """DDRNet's pre-activation order (BN-ReLU-Conv)."""
    return nn.Sequential(
        nn.BatchNorm2d(cin), nn.ReLU(inplace=True),
        nn.Conv2d(cin, cout, kernel, padding=(kernel - 1) // 2, bias=False),
    )


class ImagePooling(nn.Module):
    """Global context branch: average pool, 1x1 conv-BN-ReLU, upsample back (align_corners=False)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.project = conv_bn_relu(cin, cout, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.project(self.pool(x))
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)


class AtrousStripConv(nn.Module):
    """ASConv: a horizontal then a vertical depthwise strip, both dilated by the branch's rate.

    s = BN(dw_{L x 1, dil (r,1)}(dw_{1 x L, dil (1,r)}(u))); the block returns ReLU(u + s). The strips see a
    line of L taps spaced r apart, an anisotropic receptive field that suits thin elongated cables at the
    cost of 2L multiply-adds per channel and pixel. L = 21 follows SegNeXt's longest strip.
    """

    def __init__(self, channels: int, rate: int, length: int = 21):
        super().__init__()
        if length % 2 != 1:
            raise ValueError(f"strip length must be odd, got {length}")
        half = length // 2
        self.horizontal = nn.Conv2d(channels, channels, (1, length), padding=(0, half * rate),
                                    dilation=(1, rate), groups=channels, bias=False)
        self.vertical = nn.Conv2d(channels, channels, (length, 1), padding=(half * rate, 0),
                                  dilation=(rate, 1), groups=channels, bias=False)
        self.bn = nn.BatchNorm2d(channels)

    def forward(self, u: torch.Tensor) -> torch.Tensor:
        return F.relu(u + self.bn(self.vertical(self.horizontal(u))))


class ASPP(nn.Module):
    """DeepLabV3+'s ASPP; with ``strip_length`` set, every dilated branch gains an atrous strip conv (ASCSPP)."""

    def __init__(self, cin: int, cout: int = 256, rates: Sequence[int] = (6, 12, 18), strip_length: int = 0):
        super().__init__()
        self.branches = nn.ModuleList([conv_bn_relu(cin, cout, 1)])
        for r in rates:
            branch: List[nn.Module] = [conv_bn_relu(cin, cout, 3, dilation=r)]
            if strip_length:
                branch.append(AtrousStripConv(cout, r, strip_length))
            self.branches.append(nn.Sequential(*branch))
        self.pooling = ImagePooling(cin, cout)
        self.project = nn.Sequential(
            nn.Conv2d(cout * (len(rates) + 2), cout, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
            nn.Dropout(0.1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.project(torch.cat([b(x) for b in self.branches] + [self.pooling(x)], dim=1))


class ChannelAttention(nn.Module):
    """SE with its FC-ReLU-FC replaced by one 1x1 conv (with bias): y * sigmoid(conv(avgpool(y)))."""

    def __init__(self, channels: int = 256):
        super().__init__()
        self.pool = nn.AdaptiveAvgPool2d(1)
        self.fc = nn.Conv2d(channels, channels, 1, bias=True)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        return y * torch.sigmoid(self.fc(self.pool(y)))


class DAPPM(nn.Module):
    """DDRNet's Deep Aggregation Pyramid Pooling Module, with hierarchical residual fusion."""

    def __init__(self, cin: int, cout: int = 256, branch: int = 128):
        super().__init__()
        self.scale0 = bn_relu_conv(cin, branch)
        self.pools = nn.ModuleList([
            nn.AvgPool2d(5, 2, 2), nn.AvgPool2d(9, 4, 4), nn.AvgPool2d(17, 8, 8), nn.AdaptiveAvgPool2d(1),
        ])
        self.scales = nn.ModuleList([bn_relu_conv(cin, branch) for _ in range(4)])
        self.process = nn.ModuleList([bn_relu_conv(branch, branch, 3) for _ in range(4)])
        self.compression = bn_relu_conv(branch * 5, cout)
        self.shortcut = bn_relu_conv(cin, cout)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        size = x.shape[-2:]
        outs = [self.scale0(x)]
        for pool, scale, process in zip(self.pools, self.scales, self.process):
            up = F.interpolate(scale(pool(x)), size=size, mode="bilinear", align_corners=False)
            outs.append(process(up + outs[-1]))
        return self.compression(torch.cat(outs, dim=1)) + self.shortcut(x)


class SPASPP(nn.Module):
    """DSNet's serial-parallel ASPP: dilated 3x3 convs in series, every intermediate kept, plus pooling."""

    def __init__(self, cin: int, cout: int = 256, rates: Sequence[int] = (6, 12, 18, 24)):
        super().__init__()
        chain: List[nn.Module] = []
        for i, r in enumerate(rates):
            chain.append(conv_bn_relu(cin if i == 0 else cout, cout, 3, dilation=r))
        self.chain = nn.ModuleList(chain)
        self.pooling = ImagePooling(cin, cout)
        self.fuse = conv_bn_relu(cout * (len(rates) + 1), cout, 1)
        self.shortcut = conv_bn_relu(cin, cout, 1)
        self.out = conv_bn_relu(cout, cout, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        feats, y = [], x
        for conv in self.chain:
            y = conv(y)
            feats.append(y)
        fused = self.fuse(torch.cat(feats + [self.pooling(x)], dim=1)) + self.shortcut(x)
        return self.out(fused)
