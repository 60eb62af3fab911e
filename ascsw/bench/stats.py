"""Latency statistics as trtexec reports them (mean, median, p90, p95, p99), FPS from the median."""
from __future__ import annotations

from typing import Dict, Sequence

import numpy as np


def summarize_ms(samples: Sequence[float]) -> Dict[str, float]:
    a = np.asarray(samples, np.float64)
    if a.size == 0:
        return {}
    return {"mean": float(a.mean()), "median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "p95": float(np.percentile(a, 95)), "p99": float(np.percentile(a, 99)), "min": float(a.min()),
            "max": float(a.max()), "n": int(a.size)}


def fps(latency: Dict[str, float]) -> float:
    return 1000.0 / latency["median"] if latency.get("median") else 0.0
