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
    mean = torch.tensor(config.mean).view(1, 3, 1, 1)
    std = torch.tensor(config.std).view(1, 3, 1, 1)
    h, w = (int(v) for v in config.input_size)
    if config.resize == "letterbox":
        # aspect kept, centred, padded with the mean colour (0 after normalising); the box is recomputed
        # here rather than imported from the runtime, so that the two implementations check each other
        fh, fw = x.shape[-2:]
        scale = min(h / fh, w / fw)
        nh, nw = max(1, int(round(fh * scale))), max(1, int(round(fw * scale)))
        if (nh, nw) != (fh, fw):
            x = F.interpolate(x, size=(nh, nw), mode="bilinear", align_corners=False, antialias=False)
        out = torch.zeros(1, 3, h, w)
        top, left = (h - nh) // 2, (w - nw) // 2
        out[:, :, top:top + nh, left:left + nw] = (x - mean) / std
        return out.numpy().astype(np.float32)
    if tuple(x.shape[-2:]) != (h, w):
        x = F.interpolate(x, size=(h, w), mode="bilinear", align_corners=False, antialias=False)
    return ((x - mean) / std).numpy().astype(np.float32)


def reference_logits(model, x: np.ndarray) -> np.ndarray:
    import torch

    with torch.no_grad():
        return np.concatenate([model(torch.from_numpy(x[i:i + 1])).numpy() for i in range(len(x))])


def preprocess_all(frames: List[np.ndarray], config) -> np.ndarray:
    return np.concatenate([reference_preprocess(f, config) for f in frames])
