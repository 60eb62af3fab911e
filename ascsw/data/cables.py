"""Cables as smooth random curves, drawn with shading, a highlight and a soft shadow, with exact masks.

The mask is exactly the set of pixels the cable's polyline covers at its drawn thickness (no antialiasing),
and the image takes the cable's colour on exactly those pixels, so mask and image agree pixel for pixel.
"""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import cv2
import numpy as np

CABLE_COLOURS = {
    "black": (0.05, 0.05, 0.06),
    "white": (0.93, 0.93, 0.91),
    "red": (0.78, 0.1, 0.08),
    "yellow": (0.95, 0.8, 0.12),
}


def random_curve(rng: np.random.Generator, start: Tuple[float, float], length: float, step: float,
                 curviness: float = 0.08, loop_chance: float = 0.2) -> np.ndarray:
    """A smooth random path: heading follows smoothed noise; sometimes a tight loop makes it cross itself."""
    n = max(8, int(length / step))
    turn = rng.standard_normal(n) * curviness
    turn = np.convolve(turn, np.ones(9) / 9, mode="same") * 3
    if rng.random() < loop_chance:  # a loop: ~2*pi of extra turning packed into a short stretch
        at, span = int(rng.integers(n // 4, max(n // 4 + 1, 3 * n // 4))), int(rng.integers(12, 30))
        turn[at:at + span] += rng.choice([-1, 1]) * 2 * np.pi / span
    heading = rng.uniform(0, 2 * np.pi) + np.cumsum(turn)
    steps = np.stack([np.cos(heading), np.sin(heading)], 1) * step
    return np.asarray(start, np.float64) + np.cumsum(steps, 0)


def draw_cable(img: np.ndarray, mask: np.ndarray, points: np.ndarray, width: float, colour: Sequence[float],
               rng: np.random.Generator, shadow: Optional[Tuple[float, float]] = (0.6, 0.6),
               shadow_strength: float = 0.45) -> None:
    """Draw one cable in place: soft shadow on the floor, shaded body, specular highlight; mark ``mask``."""
    h, w = mask.shape
    thick = max(1, int(round(width)))
    pad = int(thick * 3 + 4)
    x0, y0 = np.floor(points.min(0)).astype(int) - pad
    x1, y1 = np.ceil(points.max(0)).astype(int) + pad
    x0, y0, x1, y1 = max(0, x0), max(0, y0), min(w, x1), min(h, y1)
    if x1 <= x0 or y1 <= y0:
        return
    local = np.round((points - (x0, y0)) * 16).astype(np.int32).reshape(-1, 1, 2)
    body = np.zeros((y1 - y0, x1 - x0), np.uint8)
    cv2.polylines(body, [local], False, 255, thickness=thick, lineType=cv2.LINE_8, shift=4)
    on = body > 0
    if not on.any():
        return
    crop = img[y0:y1, x0:x1]
    if shadow is not None:
        dx, dy = shadow[0] * thick, shadow[1] * thick
        moved = cv2.warpAffine(body, np.float32([[1, 0, dx], [0, 1, dy]]), body.shape[::-1])
        soft = cv2.GaussianBlur(moved.astype(np.float32) / 255, (0, 0), max(0.8, 0.6 * thick))
        crop *= (1 - shadow_strength * soft)[..., None]
    centre = np.full_like(body, 255)
    cv2.polylines(centre, [local], False, 0, thickness=1, lineType=cv2.LINE_8, shift=4)
    dist = cv2.distanceTransform(centre, cv2.DIST_L2, 3)
    r = np.clip(dist / max(0.5, thick / 2), 0, 1)
    normal = np.sqrt(1 - r ** 2)  # cylinder: facing the camera at the centre, grazing at the edges
    base = np.clip(np.asarray(colour, np.float32) + rng.uniform(-0.05, 0.05, 3), 0, 1)
    shaded = base * (0.45 + 0.55 * normal[..., None]) + 0.3 * (normal ** 10)[..., None]
    crop[on] = np.clip(shaded[on], 0, 1)
    mask[y0:y1, x0:x1] |= on.astype(mask.dtype)
