"""Parameter and MAC counts, in the paper's conventions (MODEL.md).

The paper's "FLOPs" are 2 x multiply-accumulates of Conv and Linear layers; its parameter totals include
torchvision's unused `features.18` (320->1280 conv + BN) and `classifier` (Linear 1280->1000), so both the
parameters we build ("used") and the paper's count are reported.
"""
from __future__ import annotations

from collections import OrderedDict
from typing import Dict, Tuple

import torch
from torch import nn

from ascsw.models.mobilenetv2 import make_divisible


def conv_macs(module: nn.Conv2d, output: torch.Tensor) -> int:
    kh, kw = module.kernel_size
    return int(output.numel() // output.shape[0]) * (module.in_channels // module.groups) * kh * kw


def count_macs(model: nn.Module, input_size: Tuple[int, int]) -> Dict[str, int]:
    """MACs per leaf Conv2d/Linear module for one (1, 3, H, W) forward pass."""
    macs: Dict[str, int] = OrderedDict()
    hooks = []
    for name, module in model.named_modules():
        if isinstance(module, nn.Conv2d):
            hooks.append(module.register_forward_hook(
                lambda m, i, o, name=name: macs.__setitem__(name, macs.get(name, 0) + conv_macs(m, o))))
        elif isinstance(module, nn.Linear):
            hooks.append(module.register_forward_hook(
                lambda m, i, o, name=name: macs.__setitem__(name, macs.get(name, 0) + m.in_features * m.out_features)))
    try:
        with torch.no_grad():
            model.eval()(torch.zeros(1, 3, *input_size))
    finally:
        for h in hooks:
            h.remove()
    return macs


def unused_torchvision_params(width_mult: float = 1.0, high_channels: int = 320, num_classes: int = 1000) -> int:
    """Parameters of torchvision's `features.18` + `classifier`, which the paper's totals include."""
    last = make_divisible(1280 * max(1.0, width_mult))
    return high_channels * last + 2 * last + last * num_classes + num_classes


def module_group(name: str) -> str:
    """Coarse breakdown key: backbone stage (low / high level), head branch, CA, decoder part."""
    parts = name.split(".")
    if parts[0] == "backbone" and len(parts) > 2:
        return "backbone.low_level" if int(parts[2]) < 4 else "backbone.high_level"
    return ".".join(parts[:3]) if parts[0] == "head" else ".".join(parts[:2])


def summarize(model: nn.Module, input_size: Tuple[int, int]) -> Dict[str, object]:
    macs = count_macs(model, input_size)
    params_used = sum(p.numel() for p in model.parameters())
    width = getattr(model, "config", None)
    wm = width.options.get("width_mult", 1.0) if width is not None else 1.0
    high = model.backbone.high_level_channels
    groups: Dict[str, Dict[str, int]] = OrderedDict()
    for name, module in model.named_modules():
        if isinstance(module, (nn.Conv2d, nn.Linear, nn.BatchNorm2d)):
            g = groups.setdefault(module_group(name), {"params": 0, "macs": 0})
            g["params"] += sum(p.numel() for p in module.parameters(recurse=False))
            g["macs"] += macs.get(name, 0)
    total = sum(macs.values())
    return {
        "input_size": list(input_size),
        "params_used": params_used,
        "params_paper": params_used + unused_torchvision_params(wm, high),
        "macs": total,
        "flops": 2 * total,
        "breakdown": groups,
    }
