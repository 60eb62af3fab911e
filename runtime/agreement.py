"""How far two masks agree, the one measure shared by parity (export, `--verify` on a robot) and evaluation."""
from __future__ import annotations

import numpy as np


def iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """IoU of two boolean masks (or stacks of them); 1 when both are empty."""
    union = np.logical_or(pred, gt).sum()
    return float(np.logical_and(pred, gt).sum() / union) if union else 1.0
