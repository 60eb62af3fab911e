"""The PyTorch reference: the checkpoint's own preprocessing (in torch) and its unfused fp32 eager model."""
from __future__ import annotations

from typing import Any, Dict, List

import numpy as np


def config_metadata(config) -> Dict[str, Any]:
    return {"input_size": list(config.input_size), "mean": list(config.mean), "std": list(config.std),
            "colour_order": config.colour_order, "resize": config.resize, "classes": list(config.classes),
            "output": config.output, "cable_channel": config.cable_channel, "threshold": config.threshold,
            "sw": config.sw}


def reference_preprocess(rgb: np.ndarray, config) -> np.ndarray:
    """Independent of the runtime's OpenCV path: float bilinear resize in torch (align_corners=False)."""
    import torch
    import torch.nn.functional as F

    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1)[None].float() / 255.0
    if config.colour_order == "bgr":
        x = x.flip(1)
    if tuple(x.shape[-2:]) != tuple(config.input_size):
        x = F.interpolate(x, size=tuple(config.input_size), mode="bilinear", align_corners=False, antialias=False)
    mean = torch.tensor(config.mean).view(1, 3, 1, 1)
    std = torch.tensor(config.std).view(1, 3, 1, 1)
    return ((x - mean) / std).numpy().astype(np.float32)


def reference_logits(model, x: np.ndarray) -> np.ndarray:
    import torch

    with torch.no_grad():
        return np.concatenate([model(torch.from_numpy(x[i:i + 1])).numpy() for i in range(len(x))])


def preprocess_all(frames: List[np.ndarray], config) -> np.ndarray:
    return np.concatenate([reference_preprocess(f, config) for f in frames])
