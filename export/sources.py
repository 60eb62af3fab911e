"""Frames for calibration and parity: synthetic oblique sequences (default), an image folder, or a bag."""
from __future__ import annotations

import math
from pathlib import Path
from typing import List, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError

PARITY_SEED, CALIB_SEED = 7, 11  # distinct from the evaluation set's seed (ascsw.data.cache)


def synthetic(seed: int, count: int, width: int = 640, height: int = 480) -> Tuple[List[np.ndarray], List[np.ndarray]]:
    """``count`` oblique frames from several sequences (a few consecutive frames of each)."""
    from ascsw.data.oblique import render_sequence

    sequences = max(4, math.ceil(count / 8))
    per = math.ceil(count / sequences)
    rgb, gt = [], []
    for s in range(sequences):
        for f in render_sequence(seed, s, frames=per, width=width, height=height):
            rgb.append(f.rgb)
            gt.append(f.mask > 0)
    return rgb[:count], gt[:count]


def _images_in(folder: Path) -> List[Path]:
    from ascsw.data.io import IMAGE_EXTS

    return sorted(p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS)


def from_folder(folder: Path, count: int, option: str) -> Tuple[List[np.ndarray], Optional[List[np.ndarray]]]:
    from ascsw.data.io import find_pairs, read_mask, read_rgb

    if not folder.is_dir():
        raise AscswError(f"{option} {folder}: no such folder")
    try:
        pairs = find_pairs(folder)
        paths, masks = [p for p, _ in pairs], [m for _, m in pairs]
    except AscswError:
        sub = next((folder / d for d in ("images", "rgb") if (folder / d).is_dir()), folder)
        paths, masks = _images_in(sub), None
    if not paths:
        raise AscswError(f"{option} {folder}: holds no images (.png, .jpg, .bmp)")
    idx = np.linspace(0, len(paths) - 1, min(count, len(paths))).round().astype(int)
    rgb = [read_rgb(paths[i]) for i in idx]
    sizes = sorted({im.shape[:2] for im in rgb})
    if len(sizes) > 1:
        raise AscswError(f"{option} {folder}: images of different sizes {sizes[:3]}; use frames of one camera")
    if min(sizes[0]) < 32:
        raise AscswError(f"{option} {folder}: images of {sizes[0][0]}x{sizes[0][1]} are too small to be camera frames")
    gt = [read_mask(masks[i]) for i in idx] if masks else None
    return rgb, gt


def from_bag(path: Path, count: int, option: str) -> Tuple[List[np.ndarray], None]:
    from ascsw.runtime.io.bags import read_colour_frames

    frames = read_colour_frames(path, limit=None)
    if not frames:
        raise AscswError(f"{option} {path}: the bag holds no colour images")
    idx = np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int)
    return [frames[i] for i in idx], None


def load_frames(source: Optional[str], count: int, seed: int, option: str, need: int = 1):
    """(frames, gt or None, description) from a source spec; at least ``need`` frames or an AscswError."""
    if source is None or source == "synthetic":
        rgb, gt = synthetic(seed, count)
        desc = f"synthetic oblique sequences (seed {seed})"
    else:
        path = Path(source)
        if path.suffix in (".bag", ".mcap", ".db3") or (path.is_dir() and (path / "metadata.yaml").is_file()):
            rgb, gt = from_bag(path, count, option)
        elif path.exists():
            rgb, gt = from_folder(path, count, option)
        else:
            raise AscswError(f"{option} {source}: no such file or folder; give an image folder, a bag, or 'synthetic'")
        desc = str(path)
    if len(rgb) < need:
        raise AscswError(f"{option} {source}: {len(rgb)} frames, at least {need} needed")
    return rgb, gt, desc
