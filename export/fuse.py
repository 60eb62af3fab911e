"""Fold BatchNorm into the convolution before it (eval mode), checked numerically.

BN after a bias-free conv is an affine map per output channel, so it folds exactly into the conv's weight
and a new bias; the exported graph then has no BatchNormalization nodes for a backend to get wrong.
"""
from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from ascsw.models.heads import AtrousStripConv


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """A copy of ``model`` with every Conv2d -> BatchNorm2d pair folded (the BN becomes Identity)."""
    fused = copy.deepcopy(model).eval()
    for module in fused.modules():
        if isinstance(module, nn.Sequential):
            children = list(module.named_children())
            for (name_a, a), (name_b, b) in zip(children, children[1:]):
                if isinstance(a, nn.Conv2d) and isinstance(b, nn.BatchNorm2d):
                    setattr(module, name_a, fuse_conv_bn_eval(a, b))
                    setattr(module, name_b, nn.Identity())
        elif isinstance(module, AtrousStripConv) and isinstance(module.bn, nn.BatchNorm2d):
            module.vertical = fuse_conv_bn_eval(module.vertical, module.bn)
            module.bn = nn.Identity()
    return fused


def count_batchnorm(model: nn.Module) -> int:
    return sum(isinstance(m, nn.BatchNorm2d) for m in model.modules())


@torch.no_grad()
def check_folding(original: nn.Module, fused: nn.Module, x: torch.Tensor) -> float:
    """Largest absolute logit difference between the model and its folded copy on ``x``."""
    return float((original.eval()(x) - fused(x)).abs().max())
