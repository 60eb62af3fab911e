"""Pinhole camera on a mobile robot: optical frame (x right, y down, z forward) to world (X fwd, Y left, Z up)."""
from __future__ import annotations

import dataclasses
from typing import Dict

import numpy as np

from ascsw.runtime.geometry import OPTICAL_TO_BODY, optical_to_base_rotation  # noqa: F401  (one definition)


@dataclasses.dataclass
class Intrinsics:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def to_dict(self) -> Dict[str, float]:
        return dataclasses.asdict(self)

    def scaled(self, s: float) -> "Intrinsics":
        """The same camera sampled s times more densely (pixel centres kept consistent)."""
        return Intrinsics(self.fx * s, self.fy * s, (self.cx + 0.5) * s - 0.5, (self.cy + 0.5) * s - 0.5,
                          int(self.width * s), int(self.height * s))


def rotation(yaw: float, pitch_down: float) -> np.ndarray:
    """Camera-optical -> world rotation for a camera yawed by ``yaw`` and pitched down by ``pitch_down`` (rad)."""
    return optical_to_base_rotation(yaw, pitch_down)


def pixel_rays(k: Intrinsics) -> np.ndarray:
    """(H, W, 3) optical-frame directions with z = 1, so a hit at ray parameter t has depth Z = t."""
    u = (np.arange(k.width, dtype=np.float64) - k.cx) / k.fx
    v = (np.arange(k.height, dtype=np.float64) - k.cy) / k.fy
    rays = np.empty((k.height, k.width, 3))
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays
