"""Augmentations for top-down training (numpy/OpenCV): crops, flips, rotations, colour, blur, perspective.

The perspective warp squashes the image along one axis as a tilted camera would, and the aspect stretch
mimics the 640x480 -> 224x224 resize the runtime applies; both narrow the cross-view gap without showing
the network a single oblique test frame. ``zoom_out`` does the same for scale: a mobile camera sees a cable
from metres away, a few pixels wide after the resize to 224, where a close top-down crop shows it 5-30 pixels
wide; zooming out (the image reflected beyond its border, masks alike) shows the network cables that thin.
"""
from __future__ import annotations

from typing import Tuple

import cv2
import numpy as np


def augment(rng: np.random.Generator, rgb: np.ndarray, mask: np.ndarray, size: Tuple[int, int],
            zoom_out: float = 1.0):
    """One augmented (image in [0, 1], mask) pair at ``size``; with ``zoom_out`` > 1, half the samples show a
    region up to ``zoom_out`` times the image's side (1.0 draws exactly what it drew before the option)."""
    h, w = mask.shape
    out_h, out_w = size
    # random crop of 40-100% of the side, aspect jittered, resized to the network size
    scale = rng.uniform(0.4, 1.0)
    aspect = np.exp(rng.uniform(-0.35, 0.35))
    ch, cw = int(min(h, h * scale * aspect)), int(min(w, w * scale / aspect))
    y0, x0 = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
    if zoom_out > 1.0 and rng.random() < 0.5:
        # shrink by area averaging, as a camera integrates (point sampling breaks thin cables into dashes), masks
        # by coverage >= 0.5 as the oblique labels are made; then show a region the original's size around the
        # shrunk image, whose reflection fills the rest
        grow = rng.uniform(1.0, zoom_out)
        small = (max(1, round(w / grow)), max(1, round(h / grow)))
        rgb = cv2.resize(rgb, small, interpolation=cv2.INTER_AREA)
        mask = cv2.resize(mask.astype(np.float32), small, interpolation=cv2.INTER_AREA) >= 0.5
        ch, cw = max(1, int(h * aspect)), max(1, int(w / aspect))
        h, w = mask.shape
        y0 = int(rng.integers(min(0, h - ch), max(0, h - ch) + 1))
        x0 = int(rng.integers(min(0, w - cw), max(0, w - cw) + 1))
    src = np.float32([[x0, y0], [x0 + cw, y0], [x0 + cw, y0 + ch], [x0, y0 + ch]])
    dst = np.float32([[0, 0], [out_w, 0], [out_w, out_h], [0, out_h]])
    if rng.random() < 0.5:  # keystone: the far edge shrinks as under a tilted camera
        k = rng.uniform(0.0, 0.35) * out_w
        dst[:2, 0] += (k, -k)
    m = cv2.getPerspectiveTransform(src, dst)
    rgb = cv2.warpPerspective(rgb, m, (out_w, out_h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    mask = cv2.warpPerspective(mask.astype(np.uint8), m, (out_w, out_h), flags=cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_REFLECT)
    if rng.random() < 0.5:
        rgb, mask = rgb[:, ::-1], mask[:, ::-1]
    if rng.random() < 0.5:
        rgb, mask = rgb[::-1], mask[::-1]
    if out_h == out_w and rng.random() < 0.5:
        k = int(rng.integers(1, 4))
        rgb, mask = np.rot90(rgb, k), np.rot90(mask, k)
    img = rgb.astype(np.float32) / 255
    img = img * rng.uniform(0.6, 1.3) + rng.uniform(-0.1, 0.1)  # exposure
    grey = img.mean(axis=2, keepdims=True)
    img = grey + (img - grey) * rng.uniform(0.6, 1.3)  # saturation
    if rng.random() < 0.3:
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.5))
    img = img + rng.normal(0, rng.uniform(0, 0.03), img.shape).astype(np.float32)
    return np.clip(img, 0, 1).astype(np.float32), np.ascontiguousarray(mask > 0)
