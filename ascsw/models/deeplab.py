"""DeepLabV3+ on MobileNetV2 and ASCNet: encoder, context head, optional CA, decoder.

The variants differ only in the head (ASPP, ASCSPP, DAPPM, SPASPP) and whether channel attention follows
it, which is exactly what the paper's Table IV ablates.
"""
from __future__ import annotations

from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from ascsw.models.heads import ASPP, DAPPM, SPASPP, ChannelAttention, conv_bn_relu
from ascsw.models.mobilenetv2 import MobileNetV2Encoder

HEADS = ("aspp", "ascspp", "dappm", "spaspp")


def build_head(kind: str, cin: int, cout: int, output_stride: int, strip_length: int) -> nn.Module:
    scale = 16 // output_stride  # rates double at output stride 8
    if kind == "aspp":
        return ASPP(cin, cout, rates=[r * scale for r in (6, 12, 18)])
    if kind == "ascspp":
        return ASPP(cin, cout, rates=[r * scale for r in (6, 12, 18)], strip_length=strip_length)
    if kind == "dappm":
        return DAPPM(cin, cout)
    if kind == "spaspp":
        return SPASPP(cin, cout, rates=[r * scale for r in (6, 12, 18, 24)])
    raise ValueError(f"unknown head {kind!r}; available: {', '.join(HEADS)}")


class DeepLabV3PlusDecoder(nn.Module):
    """Low-level 1x1 to 48 channels, head output upsampled to stride 4, 3x3 fuse, 1x1 classifier."""

    def __init__(self, low_channels: int, head_channels: int, num_classes: int, low_out: int = 48,
                 channels: int = 256):
        super().__init__()
        self.low_project = conv_bn_relu(low_channels, low_out, 1)
        self.fuse = conv_bn_relu(low_out + head_channels, channels, 3)
        self.classifier = nn.Conv2d(channels, num_classes, 1, bias=True)

    def forward(self, low: torch.Tensor, high: torch.Tensor) -> torch.Tensor:
        low = self.low_project(low)
        high = F.interpolate(high, size=low.shape[-2:], mode="bilinear", align_corners=False)
        return self.classifier(self.fuse(torch.cat([low, high], dim=1)))


MAX_WIDTH_MULT, MAX_HEAD_CHANNELS, MAX_STRIP_LENGTH = 4.0, 2048, 255


def _check_bounded(option: str, value: Any, low: float, high: float, integer: bool = True) -> None:
    """``value`` an integer (or, not ``integer``, a number above ``low``) from ``low`` to ``high``."""
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not low <= value <= high or (
            not integer and value == low):
        wanted = f"an integer in [{low}, {high}]" if integer else f"a number in ({low}, {high}]"
        raise ValueError(f"{option} must be {wanted}, got {value!r}")


class SegmentationModel(nn.Module):
    """Encoder -> head -> (CA) -> decoder -> logits at the input's size (bilinear x4)."""

    def __init__(self, head: str = "ascspp", ca: bool = True, num_classes: int = 2, width_mult: float = 1.0,
                 output_stride: int = 16, strip_length: int = 21, head_channels: int = 256):
        super().__init__()
        if num_classes not in (1, 2):
            raise ValueError(f"num_classes must be 1 (sigmoid) or 2 (background, cable), got {num_classes}")
        # bounds on what sizes the weights: a checkpoint's config comes from a file (width_mult 1000 asked for 6 GB
        # in one layer); the paper's network is width 1, 256 head channels, strips of 21
        _check_bounded("width_mult", width_mult, 0, MAX_WIDTH_MULT, integer=False)
        _check_bounded("head_channels", head_channels, 1, MAX_HEAD_CHANNELS)
        _check_bounded("strip_length", strip_length, 0, MAX_STRIP_LENGTH)  # 0: no strips
        self.backbone = MobileNetV2Encoder(width_mult, output_stride)
        self.head = build_head(head, self.backbone.high_level_channels, head_channels, output_stride, strip_length)
        self.ca = ChannelAttention(head_channels) if ca else nn.Identity()
        self.decoder = DeepLabV3PlusDecoder(self.backbone.low_level_channels, head_channels, num_classes)
        self.num_classes = num_classes

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not torch.jit.is_tracing() and (x.dim() != 4 or x.shape[1] != 3):
            raise ValueError(f"expected a batch of RGB images shaped (N, 3, H, W), got {tuple(x.shape)}; "
                             "add a batch dimension with x[None] or convert grey images to 3 channels")
        low, high = self.backbone(x)
        y = self.decoder(low, self.ca(self.head(high)))
        return F.interpolate(y, size=x.shape[-2:], mode="bilinear", align_corners=False)
