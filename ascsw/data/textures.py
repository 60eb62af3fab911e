"""Floor and wall textures: ten floor families, as the paper's ten backgrounds.

Every texture is a float32 RGB image in [0, 1], a deterministic function of the generator it is given.
Tiles and planks carry grout lines and seams on purpose: they are the line-like structures a cable
detector must learn to ignore.
"""
from __future__ import annotations

from typing import Callable, Dict, Tuple

import cv2
import numpy as np

Rng = np.random.Generator


def smooth_noise(rng: Rng, h: int, w: int, scale: float) -> np.ndarray:
    """Band-limited noise in [-1, 1] with features about ``scale`` pixels wide."""
    small = rng.standard_normal((max(2, int(h / scale) + 2), max(2, int(w / scale) + 2))).astype(np.float32)
    big = cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC)
    return big / (np.abs(big).max() + 1e-6)


def _tint(base: np.ndarray, colour) -> np.ndarray:
    return np.clip(base[..., None] * np.asarray(colour, np.float32), 0, 1)


def _jitter(rng: Rng, colour, amount: float = 0.06) -> np.ndarray:
    return np.clip(np.asarray(colour, np.float32) + rng.uniform(-amount, amount, 3), 0, 1)


def plain(colour) -> Callable[[Rng, int, int, float], np.ndarray]:
    def make(rng: Rng, h: int, w: int, px_per_cm: float) -> np.ndarray:
        c = _jitter(rng, colour)
        grain = 1 + 0.05 * smooth_noise(rng, h, w, 2 * px_per_cm) + 0.03 * smooth_noise(rng, h, w, 40 * px_per_cm)
        return _tint(grain, c)
    return make


def tiles(colour, grout) -> Callable[[Rng, int, int, float], np.ndarray]:
    def make(rng: Rng, h: int, w: int, px_per_cm: float) -> np.ndarray:
        img = plain(colour)(rng, h, w, px_per_cm)
        size = int(rng.uniform(20, 60) * px_per_cm)
        line = max(1, int(rng.uniform(0.2, 0.6) * px_per_cm))
        off = rng.integers(0, size, 2)
        g = _jitter(rng, grout, 0.04)
        ys, xs = np.arange(h)[:, None], np.arange(w)[None, :]
        on = (((ys + off[0]) % size) < line) | (((xs + off[1]) % size) < line)
        img[on] = g
        return img
    return make


def wood(colour) -> Callable[[Rng, int, int, float], np.ndarray]:
    def make(rng: Rng, h: int, w: int, px_per_cm: float) -> np.ndarray:
        c = _jitter(rng, colour)
        plank = int(rng.uniform(8, 20) * px_per_cm)
        ys = np.arange(h, dtype=np.float32)[:, None]
        grain = np.sin(ys / max(1.0, 0.15 * px_per_cm) + 6 * smooth_noise(rng, h, w, 30 * px_per_cm))
        shade = 1 + 0.08 * grain + 0.06 * smooth_noise(rng, h, w, 50 * px_per_cm)
        per_plank = rng.uniform(0.85, 1.1, h // plank + 2).astype(np.float32)
        shade *= per_plank[(np.arange(h) // plank)][:, None]
        img = _tint(shade, c)
        img[(np.arange(h) % plank) < max(1, int(0.15 * px_per_cm))] *= 0.55  # seams between planks
        return img
    return make


def carpet(colour) -> Callable[[Rng, int, int, float], np.ndarray]:
    def make(rng: Rng, h: int, w: int, px_per_cm: float) -> np.ndarray:
        c = _jitter(rng, colour)
        fibre = rng.standard_normal((h, w)).astype(np.float32)
        fibre = cv2.GaussianBlur(fibre, (0, 0), 0.6)
        shade = 1 + 0.12 * fibre + 0.08 * smooth_noise(rng, h, w, 10 * px_per_cm)
        return _tint(shade, c)
    return make


FLOORS: Dict[str, Callable[[Rng, int, int, float], np.ndarray]] = {
    "white_tiles": tiles((0.86, 0.86, 0.84), (0.62, 0.62, 0.6)),
    "grey_tiles": tiles((0.55, 0.56, 0.57), (0.35, 0.35, 0.35)),
    "light_wood": wood((0.78, 0.6, 0.4)),
    "dark_wood": wood((0.42, 0.27, 0.16)),
    "grey_carpet": carpet((0.45, 0.45, 0.48)),
    "blue_carpet": carpet((0.22, 0.28, 0.45)),
    "black_floor": plain((0.09, 0.09, 0.1)),
    "white_floor": plain((0.9, 0.9, 0.88)),
    "yellow_floor": plain((0.85, 0.72, 0.25)),
    "concrete": carpet((0.6, 0.58, 0.55)),
}


def floor_texture(rng: Rng, kind: str, shape: Tuple[int, int], px_per_cm: float) -> np.ndarray:
    return FLOORS[kind](rng, shape[0], shape[1], px_per_cm).astype(np.float32)
