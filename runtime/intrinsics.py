"""A sensor_msgs/CameraInfo (or a dict of its fields) -> the pinhole intrinsics of the image it describes.

One rule for every camera_info the runtime reads (bags, image folders, the live node):

- **K** must be a camera matrix: K[3] = K[6] = K[7] = 0 and K[8] = 1 (a K scaled by anything else is not
  one), and no skew (K[1] = 0): the projector's rays are x = (u - cx) / fx, y = (v - cy) / fy.
- **Binning and ROI** are applied as ROS image_geometry does (ros-perception/vision_opencv,
  image_geometry/cameramodels.py PinholeCameraModel.from_camera_info and pinhole_camera_model.cpp
  reducedResolution): binning 0 means 1, an all-zero ROI means the full image, fx /= binning_x,
  cx = (cx - roi.x_offset) / binning_x (y alike), and the image is the ROI's size divided by the binning.
- **D** must have the length of its distortion_model (plumb_bob 5, rational_polynomial 8, equidistant 4; an
  empty D means none). The projector assumes a rectified image (realsense2_camera's aligned depth is, with
  plumb_bob and an all-zero D): non-zero distortion is said once, in ``notes``, not silently ignored.
- width/height 0 means "not given": ``image_size`` is None (the projector then takes the first frame's size).
"""
from __future__ import annotations

from typing import Any, List, NamedTuple, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError

K_NAMES = ("fx", "skew", "cx", "0", "fy", "cy", "0", "0", "1")
DISTORTION_LENGTHS = {"plumb_bob": (5,), "rational_polynomial": (8,), "equidistant": (4,)}


class Intrinsics(NamedTuple):
    fx: float
    fy: float
    cx: float
    cy: float
    image_size: Optional[Tuple[int, int]]  # (height, width) of the image they describe; None: not given
    notes: Tuple[str, ...]  # what the projector leaves out (distortion), said once per run


def field(info: Any, *names: str) -> Any:
    """A CameraInfo field by its ROS 2 or ROS 1 name (``k`` / ``K``), from a message or a dict."""
    for name in names:
        v = info.get(name) if isinstance(info, dict) else getattr(info, name, None)
        if v is not None:
            return v
    return None


def _count(v: Any) -> Optional[int]:
    """A non-negative integer field (a size, an offset, a binning), or None when it is not one."""
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
        return None
    return int(v)


def intrinsics_from_camera_info(info: Any) -> Intrinsics:
    """The intrinsics of the image ``info`` describes; AscswError naming the field when it is not usable."""
    k = field(info, "k", "K")
    if k is None or not hasattr(k, "__len__") or len(k) != 9:
        raise AscswError("camera_info has no 3x3 intrinsic matrix K (9 values)")
    try:
        k = [float(v) for v in k]
    except (TypeError, ValueError):
        raise AscswError(f"camera_info K must hold 9 numbers, got {list(k)!r}") from None
    bad = [f"K[{i}] ({name}) = {v}" for i, (name, v) in enumerate(zip(K_NAMES, k)) if not np.isfinite(v)]
    if bad:
        raise AscswError(f"camera_info K must hold finite numbers: {', '.join(bad)}")
    if k[3] != 0 or k[6] != 0 or k[7] != 0 or abs(k[8] - 1.0) > 1e-9:
        raise AscswError(f"camera_info K is not a camera matrix [fx 0 cx; 0 fy cy; 0 0 1]: K[3], K[6], K[7] must be 0 "
                         f"and K[8] 1, got {k}")
    if k[1] != 0:
        raise AscswError(f"camera_info K has skew K[1] = {k[1]:g}: the projector supports none (K[1] must be 0)")
    height, width = _count(field(info, "height")), _count(field(info, "width"))
    size = (height, width) if height and width else None  # 0 x 0: "not given"
    bx, by = (_count(field(info, n)) for n in ("binning_x", "binning_y"))
    if bx is None and field(info, "binning_x") is not None or by is None and field(info, "binning_y") is not None:
        raise AscswError("camera_info binning_x/binning_y must be whole numbers >= 0")
    bx, by = max(1, bx or 0), max(1, by or 0)
    fx, fy, cx, cy = k[0], k[4], k[2], k[5]
    roi = field(info, "roi")
    x0 = y0 = 0
    if roi is not None:
        x0, y0, rw, rh = (_count(field(roi, n)) for n in ("x_offset", "y_offset", "width", "height"))
        if None in (x0, y0, rw, rh):
            raise AscswError("camera_info roi x_offset, y_offset, width and height must be whole numbers >= 0")
        if rw and rh:
            if size is not None and (x0 + rw > size[1] or y0 + rh > size[0]):
                raise AscswError(f"camera_info roi {rw}x{rh} at ({x0}, {y0}) does not fit the {size[1]}x{size[0]} "
                                 "image it is a region of")
            size = (rh, rw)
        elif x0 or y0 or rw or rh:
            raise AscswError(f"camera_info roi has an offset ({x0}, {y0}) but no size {rw}x{rh}")
    if size is not None:
        size = (size[0] // by, size[1] // bx)
        if 0 in size:
            raise AscswError(f"camera_info binning {bx}x{by} leaves no pixel of the image")
    intr = (fx / bx, fy / by, (cx - x0) / bx, (cy - y0) / by)
    return Intrinsics(*intr, image_size=size, notes=_distortion_notes(info))


def _distortion_notes(info: Any) -> Tuple[str, ...]:
    model = str(field(info, "distortion_model") or "")
    d = field(info, "d", "D")
    try:
        d = [] if d is None else [float(v) for v in d]
    except (TypeError, ValueError):
        raise AscswError("camera_info D must hold numbers") from None
    if not d:
        return ()
    lengths = DISTORTION_LENGTHS.get(model)
    if lengths is not None and len(d) not in lengths:
        raise AscswError(f"camera_info D has {len(d)} values but its distortion_model {model} needs "
                         f"{' or '.join(map(str, lengths))}")
    if not all(np.isfinite(d)):
        raise AscswError(f"camera_info D must hold finite numbers, got {d}")
    if not any(d):
        return ()
    notes: List[str] = [f"the camera_info has non-zero distortion ({model or 'no distortion_model'}, D = "
                        f"{', '.join(f'{v:g}' for v in d)}): the projector assumes a rectified image and ignores it, "
                        "so points far from the image centre are off by the distortion; record the rectified "
                        "(aligned_depth_to_color) image and its camera_info"]
    return tuple(notes)


def info_key(info: Any) -> Tuple:
    """What a camera_info says about its image (K, size, binning, ROI, D), to tell a changed one from a repeat."""
    roi = field(info, "roi")
    roi_fields = tuple(field(roi, n) for n in ("x_offset", "y_offset", "width", "height")) if roi is not None else ()
    return (tuple(float(v) for v in field(info, "k", "K")), field(info, "height"), field(info, "width"),
            field(info, "binning_x"), field(info, "binning_y"), roi_fields,
            str(field(info, "distortion_model") or ""), tuple(float(v) for v in (field(info, "d", "D") or ())))
