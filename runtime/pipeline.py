"""Pipeline: segmenter -> SW filter -> depth projector, with per-stage timings. Built once, called per frame.

:meth:`Pipeline.from_bundle` is the one way a pipeline is made, for applications and for ascsw-run,
ascsw-eval and ascsw-bench alike: the bundle's recommended SW setting with any overrides, and a projector from
a camera_info (or given outright).
"""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any, Dict, Optional, Sequence, Union

import numpy as np

from ascsw.runtime.contract import PAPER_SW, SWSettings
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


def sw_settings(recommended: Optional[SWSettings], sw: Union[bool, Dict[str, Any], SWSettings] = True) -> Optional[SWSettings]:
    """The SW setting to run: None for off; the recommended one (the paper's when there is none) for True;
    the recommended one with the given keys replaced for a dict; a SWSettings as it is."""
    if sw is False or sw is None:
        return None
    if isinstance(sw, SWSettings):
        return sw
    base = recommended if recommended is not None else PAPER_SW
    if sw is True:
        return base
    return base.replace(**sw)


class Pipeline:
    def __init__(self, segmenter: Segmenter, sw: Optional[SlidingWindowFilter] = None,
                 projector: Optional[DepthProjector] = None):
        self.segmenter, self.sw, self.projector = segmenter, sw, projector

    @classmethod
    def from_bundle(cls, path: Union[str, Path], precision: str = "auto", backend: str = "auto",
                    providers: Optional[Sequence[str]] = None, threads: Optional[int] = None,
                    expect_sha256: Optional[str] = None, sw: Union[bool, Dict[str, Any], SWSettings] = True,
                    projector: Optional[DepthProjector] = None, camera_info: Any = None, spin: bool = False,
                    inference_precision: str = "auto", **projector_options: Any) -> "Pipeline":
        """``sw``: True for the bundle's recommended settings (the paper's when it has none), a dict of
        overrides on top of them (e.g. ``{"window": 25}``), a SWSettings, or False.
        ``expect_sha256``: the manifest's sha256 this application was configured with; anything else is refused.
        ``backend`` / ``inference_precision``: see Segmenter (auto: OpenVINO on a CPU when installed).
        Give a projector, or a camera_info (CameraInfo message or dict with K) and projector options."""
        seg = Segmenter(path, precision=precision, providers=providers, threads=threads, spin=spin,
                        expect_sha256=expect_sha256, backend=backend, inference_precision=inference_precision)
        chosen = sw_settings(seg.metadata.sw, sw)
        filt = SlidingWindowFilter(**chosen.filter_options()) if chosen is not None else None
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
        points = None
        if self.projector is not None and depth is not None:
            # SW's kept pixels are the filtered mask's: the projector need not scan the frame for them again
            points = self.projector.project(filtered, depth, self.sw.kept_pixels if self.sw is not None else None)
        t3 = time.perf_counter()
        timings.update(sw=(t2 - t1) * 1e3, projection=(t3 - t2) * 1e3, total=(t3 - t0) * 1e3)
        return PipelineResult(mask, filtered, points, timings, stamp)
