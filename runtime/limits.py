"""Every limit on untrusted input and on numbers that create resources, in one place.

Each kind of input is bounded where it enters, by one rule:
* images (files, compressed and raw messages, video frames) are sized from their header before any pixel is
  decoded, and refused above ``MAX_IMAGE_PIXELS`` (ascsw.runtime.io.images);
* bags: an mcap chunk or record is sized from what it declares before it is read or inflated, and refused above
  ``MAX_BAG_CHUNK_BYTES``; a chunk is inflated through a bounded decompressor (ascsw.runtime.io.mcap_chunks);
* JSON and TOML documents are refused above a size for their kind and above ``MAX_DOCUMENT_DEPTH`` levels of
  nesting, before the parser recurses (ascsw.runtime.documents);
* numbers that make threads, processes, seconds of work or frames are bounded above and below, NaN and inf
  refused (:func:`check_count`, :func:`check_seconds`; the CLIs check every such option before any work).

The caps are far above what a camera, a bundle or a robot produces, and far below what exhausts a robot's memory.
"""
from __future__ import annotations

import math
import os
from typing import Any, Optional

from ascsw.errors import AscswError

MAX_IMAGE_PIXELS = 1 << 25  # 33.5 Mpx (8192 x 4096): 4x a 4K camera; at most 268 MB decoded (16-bit RGBA)
MAX_IMAGE_SIDE = 1 << 15  # 32768 px: larger than any camera; a header claiming more is corrupt
MAX_ENCODED_IMAGE_BYTES = 256 << 20  # an image file larger than this is not a camera frame
# a bag's chunk once inflated, and any one record of it: rosbag2 writes chunks of ~1-4 MiB, a larger message alone
# in its own; the largest raw image the decoders take (MAX_IMAGE_PIXELS x 4 bytes, 134 MB) fits with room
MAX_BAG_CHUNK_BYTES = 256 << 20
MAX_NETWORK_SIDE = 4096  # a network input side: 4096 x 4096 is ~2 TFLOPs a frame for ASCNet, far past any use

MAX_DOCUMENT_DEPTH = 64  # ascsw's own documents nest at most 8 levels; Python's parsers recurse per level
MAX_MANIFEST_BYTES = 64 << 20  # manifest.json with a large graph's per-node costs is ~1 MB
MAX_BUNDLE_FILES = 10000  # files a manifest lists: ~10 (a model saved with a weight file per tensor: a few hundred)
MAX_JSON_BYTES = 256 << 20  # a corpus result, a report, an evaluation's JSON: ~1-50 MB
# sequence.json: intrinsics and, per frame, a stamp and a pose (ascsw-data writes ~0.45 kB a frame): 32 MiB is
# ~70,000 frames, 40 minutes at 30 fps; parsing one takes ~4-8x its size in memory
MAX_SEQUENCE_JSON_BYTES = 32 << 20
MAX_METADATA_BYTES = 4 << 20  # metadata embedded in an artifact or a checkpoint: a few kB
MAX_TOML_BYTES = 1 << 20  # a device profile: ~5 kB
MAX_REFERENCE_BYTES = 1 << 30  # a bundle's parity reference (.npz) decoded: 16 frames at 640x480 are ~30 MB

MAX_SECONDS = 7 * 24 * 3600.0  # a duration or timeout of more than a week is a typo


def cores() -> int:
    return max(1, os.cpu_count() or 1)


def max_threads() -> int:
    """Inference threads beyond 4 per core only cost memory (onnxruntime: 3 GB at 100,000 and no progress)."""
    return max(16, 4 * cores())


def max_workers() -> int:
    """Worker processes each load a model: more than 2 per core only cost memory."""
    return max(8, 2 * cores())


def _is_int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def check_count(value: Any, what: str, low: int, high: int, why: str = "") -> int:
    """An integer in [low, high], or one AscswError naming ``what`` and the range."""
    if not _is_int(value) or not low <= value <= high:
        raise AscswError(f"{what} {value!r} is out of range: give an integer from {low} to {high}"
                         + (f" ({why})" if why else ""))
    return int(value)


def check_threads(threads: Optional[int], what: str = "threads") -> Optional[int]:
    """None (the backend's default) or a thread count in 1..max_threads()."""
    if threads is None:
        return None
    return check_count(threads, what, 1, max_threads(),
                       f"4 per core, but never below 16; this machine has {cores()} cores")


def check_number(value: Any, what: str, low: float, high: float, low_open: bool = False, unit: str = "",
                 off: Optional[float] = None) -> float:
    """A finite number in [low, high] ((low, high] with ``low_open``); ``off`` is one more accepted value that
    means "disabled" (e.g. 0 for --voxel)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok and off is not None and value == off:
        return float(value)
    if ok:
        ok = (low < value if low_open else low <= value) and value <= high
    if not ok:
        bracket = "(" if low_open else "["
        extra = f", or {off:g} for off" if off is not None else ""
        raise AscswError(f"{what} {value!r} is out of range: give a finite number in {bracket}{low:g}, {high:g}]"
                         f"{(' ' + unit) if unit else ''}{extra}")
    return float(value)


def check_seconds(value: Any, what: str, high: float = MAX_SECONDS) -> float:
    """A positive, finite duration of at most ``high`` seconds."""
    return check_number(value, what, 0.0, high, low_open=True, unit="seconds")
