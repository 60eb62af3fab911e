"""Frames and rotations: camera optical frame (x right, y down, z forward), robot base (X fwd, Y left, Z up)."""
from __future__ import annotations

import numpy as np

# optical axes expressed in the base frame, as columns
OPTICAL_TO_BODY = np.array([[0, 0, 1], [-1, 0, 0], [0, -1, 0]], np.float64)


def optical_to_base_rotation(yaw: float, pitch_down: float) -> np.ndarray:
    """Rotation taking optical-frame vectors to a base frame, camera yawed and pitched down (radians)."""
    cp, sp, cy, sy = np.cos(pitch_down), np.sin(pitch_down), np.cos(yaw), np.sin(yaw)
    r_pitch = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    r_yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return r_yaw @ r_pitch @ OPTICAL_TO_BODY


def extrinsic_from_height_pitch(height_m: float, pitch_down_deg: float) -> np.ndarray:
    """4x4 optical -> base transform for a camera ``height_m`` above the floor, pitched down."""
    t = np.eye(4)
    t[:3, :3] = optical_to_base_rotation(0.0, np.deg2rad(pitch_down_deg))
    t[2, 3] = height_m
    return t
