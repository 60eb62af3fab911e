"""MobileNetV2 encoder in torchvision's module layout, with output stride 16 or 8.

Module names follow torchvision (`features.{i}.0/1` for the stem, `features.{i}.conv.{j}` for inverted
residuals) so that a torchvision ImageNet state_dict loads strictly after dropping `features.18.*` and
`classifier.*`, which this encoder never builds (they are unused by the segmentation head and must not
reach the exported graph). Dilation follows the VainF DeepLabV3+ port: once the running stride reaches the
output stride, later stages keep stride 1 and dilate their depthwise convs instead.
"""
from __future__ import annotations

from typing import List, Sequence, Tuple

import torch
from torch import nn

# (expansion t, channels c, repeats n, stride s) from the MobileNetV2 paper / torchvision.
INVERTED_RESIDUAL_SETTING: Tuple[Tuple[int, int, int, int], ...] = (
    (1, 16, 1, 1), (6, 24, 2, 2), (6, 32, 3, 2), (6, 64, 4, 2), (6, 96, 3, 1), (6, 160, 3, 2), (6, 320, 1, 1),
)
LOW_LEVEL_END = 4  # features[0:4] -> 24 channels at stride 4
HIGH_LEVEL_END = 18  # features[4:18] -> 320 channels; features.18 (320->1280) is torchvision's classifier stem


def make_divisible(value: float, divisor: int = 8) -> int:
    """torchvision's channel rounding, so width multipliers give the same shapes as torchvision."""
    new = max(divisor, int(value + divisor / 2) // divisor * divisor)
    if new < 0.9 * value:
        new += divisor
    return new


class ConvBNReLU6(nn.Sequential):
    """Conv-BN-ReLU6 as torchvision's Conv2dNormActivation (children 0, 1, 2)."""

    def __init__(self, cin: int, cout: int, kernel: int = 3, stride: int = 1, groups: int = 1, dilation: int = 1):
        padding = (kernel - 1) // 2 * dilation
        super().__init__(
            nn.Conv2d(cin, cout, kernel, stride, padding, dilation=dilation, groups=groups, bias=False),
            nn.BatchNorm2d(cout),
            nn.ReLU6(inplace=True),
        )


class InvertedResidual(nn.Module):
    """torchvision's block: optional 1x1 expansion, depthwise 3x3 (dilated at low output stride), 1x1 linear."""

    def __init__(self, cin: int, cout: int, stride: int, expand_ratio: int, dilation: int = 1):
        super().__init__()
        hidden = int(round(cin * expand_ratio))
        self.use_res_connect = stride == 1 and cin == cout
        layers: List[nn.Module] = []
        if expand_ratio != 1:
            layers.append(ConvBNReLU6(cin, hidden, kernel=1))
        layers += [
            ConvBNReLU6(hidden, hidden, stride=stride, groups=hidden, dilation=dilation),
            nn.Conv2d(hidden, cout, 1, bias=False),
            nn.BatchNorm2d(cout),
        ]
        self.conv = nn.Sequential(*layers)
        self.out_channels = cout

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.conv(x) if self.use_res_connect else self.conv(x)


class MobileNetV2Encoder(nn.Module):
    """`features[0:18]` of torchvision's MobileNetV2; returns (low-level stride-4, high-level) features."""

    def __init__(self, width_mult: float = 1.0, output_stride: int = 16,
                 setting: Sequence[Tuple[int, int, int, int]] = INVERTED_RESIDUAL_SETTING):
        super().__init__()
        if output_stride not in (8, 16):
            raise ValueError(f"output_stride must be 8 or 16, got {output_stride}")
        cin = make_divisible(32 * width_mult)
        features: List[nn.Module] = [ConvBNReLU6(3, cin, stride=2)]
        current_stride, dilation = 2, 1
        for t, c, n, s in setting:
            cout = make_divisible(c * width_mult)
            previous_dilation = dilation
            if current_stride == output_stride:
                stride, dilation = 1, dilation * s
            else:
                stride, current_stride = s, current_stride * s
            for i in range(n):
                if i == 0:
                    features.append(InvertedResidual(cin, cout, stride, t, previous_dilation))
                else:
                    features.append(InvertedResidual(cin, cout, 1, t, dilation))
                cin = cout
        self.features = nn.Sequential(*features)
        self.low_level_channels = features[LOW_LEVEL_END - 1].out_channels
        self.high_level_channels = cin
        self.output_stride = output_stride

    def forward(self, x: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        low = self.features[:LOW_LEVEL_END](x)
        high = self.features[LOW_LEVEL_END:HIGH_LEVEL_END](low)
        return low, high
