"""The frame types and the Source interface every input implements (folders, videos, bags, labelled bags).

A Source yields frames in temporal order. A frame that could not be decoded still comes out, with ``rgb``
None and ``error`` saying why, so that the consumer counts it instead of losing it; a depth (or label) that
could not be decoded leaves the colour frame usable and says why in ``depth_error`` (``label_error``).
"""
from __future__ import annotations

import abc
import dataclasses
from pathlib import Path
from typing import Any, Dict, Iterator, List, NamedTuple, Optional, Tuple

import numpy as np


@dataclasses.dataclass
class CameraFrame:
    index: int
    stamp: float  # colour header stamp, seconds
    stamp_ns: Tuple[int, int]  # (sec, nanosec) as in the header
    log_time: int  # recording timestamp of the colour message, ns
    frame_id: str
    rgb: Optional[np.ndarray]  # RGB uint8 (H, W, 3); None when it could not be decoded
    depth: Optional[np.ndarray] = None  # uint16 mm or float32 m, aligned to colour; None when absent or unpaired
    error: Optional[str] = None  # why the colour image is unusable
    depth_error: Optional[str] = None  # why the paired depth is unusable
    label: Optional[np.ndarray] = None  # a labelled recording's mask, bool (images.label_mask: nonzero = cable)
    label_error: Optional[str] = None
    camera_info: Optional[Any] = None  # the camera_info paired with this frame (bags that carry one per frame)


class LabelledFrame(NamedTuple):
    """A frame of a labelled sequence (evaluation): image, ground truth (None when unlabelled), depth."""

    rgb: np.ndarray
    label: Optional[np.ndarray]
    depth: Optional[np.ndarray]


def synthetic_stamp(index: int, fps: float) -> Tuple[float, Tuple[int, int], int]:
    """(seconds, (sec, nanosec), log time ns) of frame ``index`` at ``fps``, for inputs without stamps."""
    t = index / fps
    sec = int(t)
    return t, (sec, int(round((t - sec) * 1e9))), int(round(t * 1e9))


class Source(abc.ABC):
    """A recording to replay. ``count`` is what the container says it holds (None when it does not say)."""

    path: Path
    count: Optional[int] = None
    has_depth: bool = False
    depth_refused: bool = False  # the input has depth the source would not pair (not aligned to colour)

    def __init__(self) -> None:
        self.stats: Dict[str, int] = {"unpaired": 0}
        self.notes: List[str] = []  # what the source decided about its input (a depth it refused), for the summary

    @abc.abstractmethod
    def frames(self) -> Iterator[CameraFrame]:
        """Frames in temporal order."""

    def camera_info(self) -> Optional[Any]:
        """A CameraInfo message or a dict with K, when the recording carries one."""
        return None

    def describe(self) -> Dict[str, Any]:
        return {}

    def close(self) -> None:
        pass

    def __enter__(self) -> "Source":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
