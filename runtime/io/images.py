"""sensor_msgs/Image and CompressedImage payloads -> numpy (RGB uint8 colour, depth uint16 mm or float32 m)."""
from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from ascsw.errors import AscswError

COLOUR_ENCODINGS = ("rgb8", "bgr8", "mono8", "rgba8", "bgra8")
DEPTH_ENCODINGS = ("16UC1", "mono16", "32FC1")


def _buffer(msg: Any) -> np.ndarray:
    data = msg.data
    return data if isinstance(data, np.ndarray) else np.frombuffer(bytes(data), np.uint8)


def decode_image(msg: Any, topic: str = "") -> np.ndarray:
    """RGB uint8 (H, W, 3) for colour encodings; uint16 or float32 (H, W) for depth encodings."""
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        return decode_compressed(msg, topic)
    enc, h, w, step = msg.encoding, int(msg.height), int(msg.width), int(msg.step)
    buf = _buffer(msg)
    channels = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}
    if enc in channels:
        c = channels[enc]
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
    if enc in ("16UC1", "mono16", "32FC1"):
        dtype = np.dtype(np.uint16 if enc != "32FC1" else np.float32)
        dtype = dtype.newbyteorder(">" if getattr(msg, "is_bigendian", 0) else "<")
        if len(buf) < step * h:
            raise AscswError(f"{topic}: depth data holds {len(buf)} bytes, {step * h} expected ({w}x{h} {enc})")
        rows = buf[: step * h].reshape(h, step)[:, : w * dtype.itemsize]
        return np.ascontiguousarray(rows).view(dtype).reshape(h, w).astype(dtype.newbyteorder("="))
    raise AscswError(f"{topic}: unsupported image encoding {enc!r}; supported: "
                     f"{', '.join(COLOUR_ENCODINGS + DEPTH_ENCODINGS)} and sensor_msgs/CompressedImage")


def decode_compressed(msg: Any, topic: str = "") -> np.ndarray:
    buf = _buffer(msg)
    fmt = str(msg.format)
    if "compressedDepth" in fmt:
        buf = buf[12:]  # compressed_depth_image_transport's header (format + depth quantisation)
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
        if img is None:
            raise AscswError(f"{topic}: cannot decode compressedDepth image ({fmt})")
        return img
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise AscswError(f"{topic}: cannot decode CompressedImage ({fmt!r})")
    if img.ndim == 2:
        return img if img.dtype != np.uint8 else np.repeat(img[..., None], 3, axis=2)
    return cv2.cvtColor(img, cv2.COLOR_BGRA2RGB if img.shape[2] == 4 else cv2.COLOR_BGR2RGB)


def encode_image_fields(img: np.ndarray):
    """(height, width, encoding, step, data) for a mono8 / rgb8 / 16UC1 / 32FC1 array."""
    if img.dtype == np.uint8 and img.ndim == 2:
        return img.shape[0], img.shape[1], "mono8", img.shape[1], np.ascontiguousarray(img).ravel()
    if img.dtype == np.uint8 and img.ndim == 3:
        return img.shape[0], img.shape[1], "rgb8", img.shape[1] * 3, np.ascontiguousarray(img).ravel()
    if img.dtype == np.uint16:
        return img.shape[0], img.shape[1], "16UC1", img.shape[1] * 2, np.ascontiguousarray(img).view(np.uint8).ravel()
    if img.dtype == np.float32:
        return img.shape[0], img.shape[1], "32FC1", img.shape[1] * 4, np.ascontiguousarray(img).view(np.uint8).ravel()
    raise AscswError(f"cannot encode a {img.dtype} image of shape {img.shape}")
