"""Training images: cables seen from above (the manipulator view), with pixel-exact masks."""
from __future__ import annotations

from typing import Tuple

import cv2
import numpy as np

from ascsw.data.cables import CABLE_COLOURS, draw_cable, random_curve
from ascsw.data.textures import FLOORS, floor_texture, smooth_noise


def draw_hard_negative(rng: np.random.Generator, img: np.ndarray) -> str:
    """A line-like structure that is not a cable: a flat straight band (tape, threshold, board edge), a soft
    straight shadow, or a straight edge between two floor tones. Straight, flat-shaded and unshadowed,
    where cables are curved, cylinder-shaded and cast a shadow."""
    size = img.shape[0]
    kind = ("band", "shadow", "edge")[int(rng.integers(3))]
    angle = rng.uniform(0, np.pi)
    centre = rng.uniform(0.2, 0.8, 2) * size
    d = np.array([np.cos(angle), np.sin(angle)])
    ys, xs = np.mgrid[0:size, 0:size].astype(np.float32)
    dist = (xs - centre[0]) * -d[1] + (ys - centre[1]) * d[0]  # signed distance to the line
    if kind == "band":
        half = rng.uniform(3, 16)
        colour = np.clip(rng.uniform(0, 1, 3).astype(np.float32) * rng.uniform(0.3, 1.0), 0, 1)
        on = np.abs(dist) < half
        img[on] = colour * (1 + 0.04 * rng.standard_normal((int(on.sum()), 1))).astype(np.float32)
    elif kind == "shadow":
        width = rng.uniform(2, 8)
        img *= (1 - rng.uniform(0.3, 0.6) * np.exp(-(dist / width) ** 2))[..., None]
    else:
        img[dist > 0] *= np.float32(rng.uniform(0.4, 1.6))
    return kind


def topdown_sample(seed: int, index: int, size: int = 256, hard_negatives: float = 0.0) -> Tuple[np.ndarray, np.ndarray]:
    """(rgb uint8 HxWx3, mask uint8 HxW in {0, 255}); a pure function of its arguments.

    ``hard_negatives``: probability that an image also carries one or two non-cable line structures.
    """
    rng = np.random.default_rng([seed, index, 1])
    kind = list(FLOORS)[int(rng.integers(len(FLOORS)))]
    img = floor_texture(rng, kind, (size, size), px_per_cm=rng.uniform(2.0, 8.0))
    mask = np.zeros((size, size), np.uint8)
    if hard_negatives > 0:
        neg_rng = np.random.default_rng([seed, index, 4])  # separate stream: the cables stay as they were
        if neg_rng.random() < hard_negatives:
            for _ in range(int(neg_rng.integers(1, 3))):
                draw_hard_negative(neg_rng, img)
        img = np.clip(img, 0, 1)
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
