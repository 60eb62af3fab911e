"""Training images: cables seen from above (the manipulator view), with pixel-exact masks."""
from __future__ import annotations

from typing import Tuple

import cv2
import numpy as np

from ascsw.data.cables import CABLE_COLOURS, draw_cable, random_curve
from ascsw.data.textures import FLOORS, floor_texture, smooth_noise


def topdown_sample(seed: int, index: int, size: int = 256) -> Tuple[np.ndarray, np.ndarray]:
    """(rgb uint8 HxWx3, mask uint8 HxW in {0, 255}); a pure function of (seed, index, size)."""
    rng = np.random.default_rng([seed, index, 1])
    kind = list(FLOORS)[int(rng.integers(len(FLOORS)))]
    img = floor_texture(rng, kind, (size, size), px_per_cm=rng.uniform(2.0, 8.0))
    mask = np.zeros((size, size), np.uint8)
    n_cables = 0 if rng.random() < 0.05 else int(rng.integers(1, 5))
    light = rng.uniform(-1, 1, 2)
    light /= np.linalg.norm(light) + 1e-9
    for _ in range(n_cables):
        colour = CABLE_COLOURS[list(CABLE_COLOURS)[int(rng.integers(len(CABLE_COLOURS)))]]
        start = rng.uniform(-0.1, 1.1, 2) * size
        pts = random_curve(rng, start, length=rng.uniform(0.6, 2.5) * size, step=2.0,
                           curviness=rng.uniform(0.02, 0.12))
        draw_cable(img, mask, pts, width=rng.uniform(2, 12), colour=colour, rng=rng,
                   shadow=tuple(light * rng.uniform(0.3, 1.0)), shadow_strength=rng.uniform(0.2, 0.6))
    # uneven lighting and sensor noise, so brightness alone cannot separate cable from floor
    img *= (1 + 0.2 * smooth_noise(rng, size, size, size / 2))[..., None]
    img += rng.normal(0, rng.uniform(0.005, 0.03), img.shape).astype(np.float32)
    rgb = (np.clip(img, 0, 1) * 255 + 0.5).astype(np.uint8)
    if rng.random() < 0.3:
        rgb = cv2.GaussianBlur(rgb, (0, 0), rng.uniform(0.4, 1.0))
    return rgb, np.where(mask > 0, 255, 0).astype(np.uint8)
