"""sensor_msgs/Image and CompressedImage payloads -> numpy (RGB uint8 colour, depth uint16 mm or float32 m).

Field data are not trusted: zero or negative sizes, a step shorter than a row, a buffer shorter than the
image, a compressed payload OpenCV cannot decode each end in one AscswError naming the topic, which replay
counts against that frame and goes on.
"""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ascsw.errors import AscswError

COLOUR_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}
DEPTH_DTYPES = {"16UC1": np.uint16, "mono16": np.uint16, "32FC1": np.float32}
COLOUR_ENCODINGS = tuple(COLOUR_CHANNELS)
DEPTH_ENCODINGS = tuple(DEPTH_DTYPES)
MAX_SIDE = 1 << 15  # larger than any camera; a header claiming more is corrupt


def _buffer(msg: Any) -> np.ndarray:
    data = msg.data
    if isinstance(data, np.ndarray):
        return data.view(np.uint8).ravel() if data.dtype != np.uint8 else data.ravel()
    return np.frombuffer(bytes(data), np.uint8)


def _geometry(msg: Any, topic: str, bytes_per_pixel: int):
    try:
        h, w, step = int(msg.height), int(msg.width), int(msg.step)
    except (TypeError, ValueError):
        raise AscswError(f"{topic}: image height, width or step is not a number") from None
    if not (0 < h <= MAX_SIDE and 0 < w <= MAX_SIDE):
        raise AscswError(f"{topic}: image of {w}x{h} pixels: width and height must be positive")
    if step < w * bytes_per_pixel:
        raise AscswError(f"{topic}: step {step} is shorter than a row of {w} pixels ({w * bytes_per_pixel} bytes)")
    return h, w, step


def decode_image(msg: Any, topic: str = "") -> np.ndarray:
    """RGB uint8 (H, W, 3) for colour encodings; uint16 or float32 (H, W) for depth encodings."""
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        return decode_compressed(msg, topic)
    enc = str(getattr(msg, "encoding", ""))
    if enc in COLOUR_CHANNELS:
        c = COLOUR_CHANNELS[enc]
        h, w, step = _geometry(msg, topic, c)
        buf = _buffer(msg)
        if len(buf) < step * h:
            raise AscswError(f"{topic}: image data holds {len(buf)} bytes, {step * h} expected ({w}x{h} {enc})")
        img = buf[: step * h].reshape(h, step)[:, : w * c].reshape(h, w, c)
        if enc == "rgb8":
            return img
        if enc == "bgr8":
            return img[..., ::-1]
        if enc == "mono8":
            return np.repeat(img, 3, axis=2)
        return img[..., :3] if enc == "rgba8" else img[..., 2::-1]
    if enc in DEPTH_DTYPES:
        dtype = np.dtype(DEPTH_DTYPES[enc]).newbyteorder(">" if getattr(msg, "is_bigendian", 0) else "<")
        h, w, step = _geometry(msg, topic, dtype.itemsize)
        buf = _buffer(msg)
        if len(buf) < step * h:
            raise AscswError(f"{topic}: depth data holds {len(buf)} bytes, {step * h} expected ({w}x{h} {enc})")
        rows = buf[: step * h].reshape(h, step)[:, : w * dtype.itemsize]
        # native byte order (the usual little-endian case) needs no copy beyond the row gather
        return np.ascontiguousarray(rows).view(dtype).reshape(h, w).astype(dtype.newbyteorder("="), copy=False)
    raise AscswError(f"{topic}: unsupported image encoding {enc!r}; supported: "
                     f"{', '.join(COLOUR_ENCODINGS + DEPTH_ENCODINGS)} and sensor_msgs/CompressedImage")


def _imdecode(buf: np.ndarray, what: str, topic: str) -> np.ndarray:
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED) if buf.size else None
    except cv2.error:
        img = None
    if img is None or img.size == 0:
        raise AscswError(f"{topic}: cannot decode {what}")
    return img


def decode_compressed(msg: Any, topic: str = "") -> np.ndarray:
    buf = _buffer(msg)
    fmt = str(msg.format)
    if "compressedDepth" in fmt:
        img = _imdecode(buf[12:], f"compressedDepth image ({fmt})", topic)  # the transport's 12-byte header
        if img.ndim != 2:
            raise AscswError(f"{topic}: compressedDepth image ({fmt}) is not single-channel")
        return img
    img = _imdecode(buf, f"CompressedImage ({fmt!r})", topic)
    if img.ndim == 2:
        return img if img.dtype != np.uint8 else np.repeat(img[..., None], 3, axis=2)
    if img.dtype != np.uint8:
        raise AscswError(f"{topic}: CompressedImage ({fmt!r}) holds {img.dtype} colour, not 8-bit")
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)
