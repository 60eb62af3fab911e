"""Pinhole camera on a mobile robot: optical frame (x right, y down, z forward) to world (X fwd, Y left, Z up)."""
from __future__ import annotations

import dataclasses
from typing import Dict

import numpy as np

# optical axes expressed in the robot's (X forward, Y left, Z up) frame, as columns
OPTICAL_TO_BODY = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], np.float64)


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
    cp, sp, cy, sy = np.cos(pitch_down), np.sin(pitch_down), np.cos(yaw), np.sin(yaw)
    r_pitch = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    r_yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return r_yaw @ r_pitch @ OPTICAL_TO_BODY


def pixel_rays(k: Intrinsics) -> np.ndarray:
    """(H, W, 3) optical-frame directions with z = 1, so a hit at ray parameter t has depth Z = t."""
    u = (np.arange(k.width, dtype=np.float64) - k.cx) / k.fx
    v = (np.arange(k.height, dtype=np.float64) - k.cy) / k.fy
    rays = np.empty((k.height, k.width, 3))
    rays[..., 0] = u[None, :]
    rays[..., 1] = v[:, None]
    rays[..., 2] = 1.0
    return rays
