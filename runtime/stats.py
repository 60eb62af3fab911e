"""Latency statistics as trtexec reports them (mean, median, p90, p95, p99), FPS from the median: one home for
the replay summary, the live node, bench and every benchmark."""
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


def percentiles(values: Sequence[float], qs: Sequence[int] = (50, 90, 99)) -> Dict[str, float]:
    """{"p50": ..., ...} of ``values`` (numpy's linear interpolation, as summarize_ms); empty for no values."""
    a = np.asarray(values, np.float64)
    if a.size == 0:
        return {}
    return {f"p{q}": float(np.percentile(a, q)) for q in qs}
