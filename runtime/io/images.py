"""Images in and out: sensor_msgs/Image and CompressedImage payloads and image files -> numpy (RGB uint8 colour,
depth uint16 mm or float32 m), and checked PNG writes.

Field data are not trusted: zero or negative sizes, a step shorter than a row, a buffer shorter than the
image, a compressed payload OpenCV cannot decode each end in one AscswError naming the topic or file, which
replay counts against that frame and goes on. Every encoded image (a file, a CompressedImage) is sized from its
own header before OpenCV sees it, and refused above MAX_IMAGE_PIXELS: a 2.6 MB PNG can claim 30000 x 30000
pixels, which OpenCV would allocate (11.6 GB) before finding anything wrong. OpenCV picks the decoder by the
bytes, not the file name, so only formats whose header is read here are decoded (PNG, JPEG, BMP: what cameras,
image_transport and the image folders use); anything else is refused by name.
"""
from __future__ import annotations

import struct
from pathlib import Path
from typing import Any, Optional, Tuple, Union

import cv2
import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.limits import MAX_ENCODED_IMAGE_BYTES, MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE

COLOUR_CHANNELS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}
DEPTH_DTYPES = {"16UC1": np.uint16, "mono16": np.uint16, "32FC1": np.float32}
COLOUR_ENCODINGS = tuple(COLOUR_CHANNELS)
DEPTH_ENCODINGS = tuple(DEPTH_DTYPES)
MAX_SIDE = MAX_IMAGE_SIDE
DECODED_FORMATS = "PNG, JPEG or BMP"
# JPEG start-of-frame markers (baseline, extended, progressive, lossless, arithmetic): they carry the size
_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def check_size(width: int, height: int, what: str) -> None:
    """The one pixel rule, for raw and encoded images alike."""
    if width <= 0 or height <= 0:
        raise AscswError(f"{what}: image of {width}x{height} pixels: width and height must be positive")
    if width > MAX_IMAGE_SIDE or height > MAX_IMAGE_SIDE or width * height > MAX_IMAGE_PIXELS:
        raise AscswError(f"{what}: image of {width}x{height} pixels, more than the {MAX_IMAGE_PIXELS} pixels (sides "
                         f"up to {MAX_IMAGE_SIDE}) a camera frame may have; refused without decoding it")


def _jpeg_size(b: bytes) -> Optional[Tuple[int, int]]:
    i = 2
    while i + 4 <= len(b):
        if b[i] != 0xFF:
            return None
        marker = b[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker in (0x01,) or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        if marker in (0xD9, 0xDA):  # end of image, or a scan before any frame header: no size to read
            return None
        (length,) = struct.unpack(">H", b[i + 2:i + 4])
        if marker in _JPEG_SOF:
            if i + 9 > len(b):
                return None
            height, width = struct.unpack(">HH", b[i + 5:i + 9])
            return width, height
        i += 2 + length
    return None


def encoded_size(data: Union[bytes, np.ndarray]) -> Tuple[str, int, int]:
    """(format, width, height) read from an encoded image's header, without decoding it; AscswError-free: an
    unknown or unreadable header gives ('', 0, 0)."""
    b = data.tobytes() if isinstance(data, np.ndarray) else bytes(data)
    if b[:8] == b"\x89PNG\r\n\x1a\n" and len(b) >= 24 and b[12:16] == b"IHDR":
        width, height = struct.unpack(">II", b[16:24])
        return "PNG", width, height
    if b[:3] == b"\xff\xd8\xff":
        size = _jpeg_size(b[:1 << 20] if len(b) > 1 << 20 else b)
        return ("JPEG",) + size if size else ("JPEG", 0, 0)
    if b[:2] == b"BM" and len(b) >= 26:
        (header,) = struct.unpack("<I", b[14:18])
        if header == 12:  # OS/2 BITMAPCOREHEADER: 16-bit sizes
            width, height = struct.unpack("<hh", b[18:22])
        else:
            width, height = struct.unpack("<ii", b[18:26])
        return "BMP", width, abs(height)  # a negative height is a top-down bitmap
    return "", 0, 0


def decode_encoded(data: Union[bytes, np.ndarray], what: str, flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """Decode an encoded image after sizing it from its header; one AscswError naming ``what`` otherwise."""
    buf = data if isinstance(data, np.ndarray) else np.frombuffer(data, np.uint8)
    if buf.size > MAX_ENCODED_IMAGE_BYTES:
        raise AscswError(f"{what}: {buf.size} bytes of encoded image, more than the {MAX_ENCODED_IMAGE_BYTES} a camera "
                         "frame may have")
    fmt, width, height = encoded_size(buf[:1 << 20])
    if not fmt:
        raise AscswError(f"{what}: not a {DECODED_FORMATS} image (the only formats decoded: their size is read "
                         "before decoding)")
    if width == 0 and height == 0 and fmt == "JPEG":
        raise AscswError(f"{what}: a JPEG whose frame header (and so its size) cannot be read; the file is damaged")
    check_size(width, height, what)
    try:
        img = cv2.imdecode(buf, flags)
    except cv2.error:  # e.g. out of memory
        img = None
    if img is None or img.size == 0:
        raise AscswError(f"{what}: cannot decode the {fmt} image")
    return img


def read_image_file(path: Union[Path, str], flags: int = cv2.IMREAD_UNCHANGED) -> np.ndarray:
    """An image file decoded through :func:`decode_encoded` (cv2.imread has no size check)."""
    from ascsw.runtime.documents import read_limited

    p = Path(path)
    data = read_limited(p, MAX_ENCODED_IMAGE_BYTES, "image", "it is not a camera frame")
    return decode_encoded(data, str(p), flags)


LABEL_RULE = "a label mask is cable where its value is nonzero (8- or 16-bit, one channel or colour)"


def label_mask(img: np.ndarray, what: str) -> np.ndarray:
    """The one rule for label masks from every source (a folder's mask/ files, a bag's label topic): a pixel is
    cable where its value is nonzero, read unchanged, so 0/1, 0/255 and 16-bit 0/1000 masks all mean what they
    say; a colour (or palette) mask is cable where any channel is nonzero. Masks the rule cannot read with one
    meaning are refused, naming ``what``: an alpha channel (is a transparent pixel background, or is the alpha
    the label?) and anything but 8- or 16-bit integers."""
    if img.dtype not in (np.uint8, np.uint16, np.int8, np.int16):
        raise AscswError(f"{what}: a label mask of {img.dtype} values; {LABEL_RULE}: save it as an 8- or 16-bit "
                         "image")
    if img.ndim == 2:
        return img != 0
    if img.ndim == 3 and img.shape[2] == 3:
        return (img != 0).any(axis=2)
    channels = img.shape[2] if img.ndim == 3 else img.ndim
    raise AscswError(f"{what}: a label mask with {channels} channels{' (an alpha channel)' if channels in (2, 4) else ''}; "
                     f"{LABEL_RULE}: save it without alpha, 0 where there is no cable")


def _label_image(data: Union[bytes, np.ndarray], what: str) -> np.ndarray:
    """An encoded label image decoded unchanged; lossy formats refused (JPEG noise around every edge would read
    as cable under the nonzero rule)."""
    buf = data if isinstance(data, np.ndarray) else np.frombuffer(data, np.uint8)
    if encoded_size(buf[:1 << 20])[0] == "JPEG":
        raise AscswError(f"{what}: a JPEG label mask; {LABEL_RULE}, and JPEG's compression noise would turn into "
                         "cable pixels: save the mask as PNG")
    return decode_encoded(buf, what, cv2.IMREAD_UNCHANGED)


def read_label_file(path: Union[Path, str]) -> np.ndarray:
    """A label mask file (PNG or BMP) as a bool mask, by :func:`label_mask`'s rule; sized before decoding."""
    from ascsw.runtime.documents import read_limited

    p = Path(path)
    img = _label_image(read_limited(p, MAX_ENCODED_IMAGE_BYTES, "image", "it is not a label mask"), str(p))
    return label_mask(img, str(p))


def decode_label(msg: Any, topic: str) -> np.ndarray:
    """A label topic's Image or CompressedImage as a bool mask, by :func:`label_mask`'s rule."""
    if hasattr(msg, "format") and not hasattr(msg, "encoding"):
        buf = _buffer(msg)
        if not buf.size:
            raise AscswError(f"{topic}: cannot decode a label: no data")
        return label_mask(_label_image(buf, f"{topic}: CompressedImage ({str(msg.format)!r})"), topic)
    enc = str(getattr(msg, "encoding", ""))
    if enc in ("rgba8", "bgra8"):  # the colour decoder drops alpha; for a label its meaning is unclear
        raise AscswError(f"{topic}: label masks in {enc} (an alpha channel); {LABEL_RULE}: publish mono8 or mono16")
    if enc == "32FC1":
        raise AscswError(f"{topic}: label masks in 32FC1; {LABEL_RULE}: publish mono8 or mono16")
    img = _decode(msg, topic)
    if enc == "mono8":
        img = img[..., 0]  # the colour decoder repeats mono8 into three channels
    return label_mask(img, topic)


def write_png(path: Union[Path, str], image: np.ndarray) -> None:
    """Encode and write a PNG, every failure raised: cv2.imwrite returns False (and libpng prints one line) on a
    full disk, which lost 38 of 40 overlays without a word. OSError (ENOSPC and friends) propagates."""
    ok, buf = cv2.imencode(".png", image)
    if not ok:
        raise AscswError(f"cannot encode {path} as PNG ({image.dtype} {image.shape})")
    with open(path, "wb") as f:
        f.write(buf.tobytes())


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
    check_size(w, h, topic)
    if step < w * bytes_per_pixel:
        raise AscswError(f"{topic}: step {step} is shorter than a row of {w} pixels ({w * bytes_per_pixel} bytes)")
    return h, w, step


def decode_image(msg: Any, topic: str = "", expect: Optional[str] = None) -> np.ndarray:
    """RGB uint8 (H, W, 3) for colour encodings; uint16 or float32 (H, W) for depth encodings. ``expect``
    "colour" or "depth": what the topic must carry; a depth topic holding a colour image (or the reverse) is
    refused here, naming the topic, rather than failing later as a shape error in the projector."""
    img = _decode(msg, topic)
    if expect == "depth" and (img.ndim != 2 or img.dtype == np.uint8):
        raise AscswError(f"{topic}: holds {_what(msg)}, not depth; an aligned depth topic carries "
                         f"{', '.join(DEPTH_ENCODINGS)} or compressedDepth")
    if expect == "colour" and img.ndim != 3:
        raise AscswError(f"{topic}: holds {_what(msg)}, not colour; a colour topic carries "
                         f"{', '.join(COLOUR_ENCODINGS)} or a compressed colour image")
    return img


def _what(msg: Any) -> str:
    enc = getattr(msg, "encoding", None)
    return f"{enc} images" if enc is not None else f"CompressedImage ({getattr(msg, 'format', '?')})"


def _decode(msg: Any, topic: str) -> np.ndarray:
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
    if not buf.size:
        raise AscswError(f"{topic}: cannot decode {what}: no data")
    return decode_encoded(buf, f"{topic}: {what}")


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
