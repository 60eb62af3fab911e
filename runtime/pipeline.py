"""Pipeline: segmenter -> SW filter -> depth projector, with per-stage timings. Built once, called per frame."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Union

import numpy as np

from ascsw.runtime.filter import SlidingWindowFilter
from ascsw.runtime.projector import DepthProjector
from ascsw.runtime.segmenter import Segmenter

STAGES = ("preprocess", "inference", "resize_back", "sw", "projection", "total")


@dataclasses.dataclass
class PipelineResult:
    mask: np.ndarray  # raw network mask, uint8 {0, 255} at camera resolution
    filtered_mask: np.ndarray  # after SW (the raw mask when SW is off)
    points: Optional[np.ndarray]  # (N, 3) float32, None without depth or projector
    timings: Dict[str, float]  # milliseconds per stage
    stamp: Optional[float] = None


PAPER_SW = {"kernel": (1, 1), "window": 55, "tolerance": 10}


def sw_parameters(metadata: Dict[str, Any]) -> Dict[str, Any]:
    """The bundle's recommended SW parameters (tuned on validation sequences at export), else the paper's."""
    rec = metadata.get("sw") or {}
    params = {k: rec[k] for k in ("kernel", "window", "tolerance", "match_distance", "morph", "connectivity")
              if k in rec}
    if "kernel" in params:
        params["kernel"] = tuple(params["kernel"])
    return params or dict(PAPER_SW)


def recommended_filter(metadata: Dict[str, Any]) -> SlidingWindowFilter:
    return SlidingWindowFilter(**sw_parameters(metadata))


class Pipeline:
    def __init__(self, segmenter: Segmenter, sw: Optional[SlidingWindowFilter] = None,
                 projector: Optional[DepthProjector] = None):
        self.segmenter, self.sw, self.projector = segmenter, sw, projector

    @classmethod
    def from_bundle(cls, path: Union[str, Path], precision: str = "auto", providers: Optional[Sequence[str]] = None,
                    threads: Optional[int] = None, sw: Union[bool, Dict[str, Any]] = True,
                    projector: Optional[DepthProjector] = None, camera_info: Any = None,
                    **projector_options: Any) -> "Pipeline":
        """``sw``: True for the bundle's recommended settings (the paper's when it has none), a dict of
        SlidingWindowFilter options, or False.
        Give a projector, or a camera_info (CameraInfo message or dict with K) and projector options."""
        seg = Segmenter(path, precision=precision, providers=providers, threads=threads)
        filt = SlidingWindowFilter(**sw) if isinstance(sw, dict) else (recommended_filter(seg.metadata) if sw else None)
        if projector is None and camera_info is not None:
            projector = DepthProjector.from_camera_info(camera_info, **projector_options)
        return cls(seg, filt, projector)

    def reset(self) -> None:
        if self.sw is not None:
            self.sw.reset()

    def process(self, rgb: np.ndarray, depth: Optional[np.ndarray] = None, stamp: Optional[float] = None) -> PipelineResult:
        t0 = time.perf_counter()
        mask, timings = self.segmenter.segment_timed(rgb)
        t1 = time.perf_counter()
        filtered = self.sw.update(mask) if self.sw is not None else mask
        t2 = time.perf_counter()
        points = self.projector.project(filtered, depth) if (self.projector is not None and depth is not None) else None
        t3 = time.perf_counter()
        timings.update(sw=(t2 - t1) * 1e3, projection=(t3 - t2) * 1e3, total=(t3 - t0) * 1e3)
        return PipelineResult(mask, filtered, points, timings, stamp)
