"""DepthProjector: cable-mask pixels + aligned depth -> obstacle points for the costmap.

Pinhole back-projection of the mask's valid pixels (x = (u - cx) z / fx, y = (v - cy) z / fy) in the
camera's optical frame (x right, y down, z forward), or in the base frame given a 4x4 extrinsic (or height
and pitch); an optional voxel grid keeps one centroid per voxel; an optional constant z turns the points
into a marking layer for nav2 (DEVICES.md: a 5-10 mm cable cannot be found by height, so mark its pixels).
Colour, depth and intrinsics must agree (:meth:`DepthProjector.geometry_error`): depth is projected on the grid
the intrinsics describe, and a mask of another size is resized to it only when that grid is known.
Work is proportional to the number of mask pixels, not the frame size.
"""
from __future__ import annotations

import functools
from typing import Any, Callable, NamedTuple, Optional, Tuple

import cv2
import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime import compiled
from ascsw.runtime.contract import finite
from ascsw.runtime.geometry import extrinsic_from_height_pitch

DEPTH_DTYPES = (np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))

MIN_FOCAL_PX, MAX_FOCAL_PX = 1.0, 1e6  # pixels: below a pixel or beyond a 1000 mm lens on 1 um pixels
# metres: no depth camera measures a kilometre; beyond, float32 depths near their limit (inf, 1e38) would pass the
# range check and overflow the voxel grid's integer cells
MAX_RANGE_M = 1000.0


class DepthProjector:
    def __init__(self, fx: float, fy: float, cx: float, cy: float, depth_scale: float = 0.001,
                 z_range: Tuple[float, float] = (0.1, 10.0), voxel_size: float = 0.02,
                 extrinsic: Optional[np.ndarray] = None, height: Optional[float] = None,
                 pitch_deg: Optional[float] = None, constant_z: Optional[float] = None,
                 resize_mask: str = "nearest", image_size: Optional[Tuple[int, int]] = None):
        """``image_size``: (height, width) of the image the intrinsics describe (camera_info's height and width).
        Depth is projected only on that grid; without it, only on a depth image the size of the mask, since
        intrinsics of one grid put every point of another in the wrong place."""
        for name, v in (("fx", fx), ("fy", fy), ("cx", cx), ("cy", cy), ("depth_scale", depth_scale),
                        ("voxel_size", voxel_size), ("height", height), ("pitch_deg", pitch_deg),
                        ("constant_z", constant_z)):
            if v is not None and not finite(v):
                raise AscswError(f"{name} must be a finite number, got {v!r}")
        if not (MIN_FOCAL_PX <= fx <= MAX_FOCAL_PX and MIN_FOCAL_PX <= fy <= MAX_FOCAL_PX):
            # a focal length below a pixel, or beyond any lens on any sensor, is a broken camera_info: x = (u - cx)
            # * z / fx would overflow to inf/NaN points in the costmap
            raise AscswError(f"focal lengths must be {MIN_FOCAL_PX:g} to {MAX_FOCAL_PX:g} pixels, got fx={fx}, "
                             f"fy={fy}; check the camera_info (K) or --intrinsics")
        if depth_scale <= 0 or voxel_size < 0:
            raise AscswError(f"depth_scale must be > 0 and voxel_size >= 0, got {depth_scale} and {voxel_size}")
        if (len(z_range) != 2 or not all(finite(v) for v in z_range) or not 0 <= z_range[0] < z_range[1]
                or z_range[1] > MAX_RANGE_M):
            raise AscswError(f"z_range must be (near, far) metres with 0 <= near < far <= {MAX_RANGE_M:g}, got "
                             f"{z_range!r}")
        if resize_mask not in ("nearest", "refuse"):
            raise AscswError("resize_mask must be 'nearest' or 'refuse'")
        if image_size is not None:
            if len(image_size) != 2 or not all(isinstance(v, (int, np.integer)) and v > 0 for v in image_size):
                raise AscswError(f"image_size must be (height, width) in pixels, got {image_size!r}")
            image_size = (int(image_size[0]), int(image_size[1]))
            if not (0 <= cx <= image_size[1] and 0 <= cy <= image_size[0]):
                raise AscswError(f"the principal point ({cx}, {cy}) lies outside the {image_size[1]}x{image_size[0]} "
                                 "image the intrinsics are given for; the camera_info is inconsistent")
        if extrinsic is None and height is not None:
            extrinsic = extrinsic_from_height_pitch(height, pitch_deg or 0.0)
        if extrinsic is not None:
            extrinsic = np.asarray(extrinsic, np.float64)
            if extrinsic.shape != (4, 4) or not np.isfinite(extrinsic).all():
                raise AscswError(f"extrinsic must be a 4x4 matrix of finite numbers, got shape {extrinsic.shape}")
        if constant_z is not None and extrinsic is None:
            raise AscswError("constant_z is a height in the base frame: give an extrinsic (or height and pitch)")
        self.fx, self.fy, self.cx, self.cy = float(fx), float(fy), float(cx), float(cy)
        self.depth_scale, self.z_range, self.voxel_size = float(depth_scale), tuple(map(float, z_range)), float(voxel_size)
        self.extrinsic, self.constant_z, self.resize_mask = extrinsic, constant_z, resize_mask
        self.image_size: Optional[Tuple[int, int]] = image_size
        # intrinsics without a size (camera_info width/height 0, --intrinsics) are for the size of the first frame
        # they are used with: a camera that changes mode later would otherwise be projected with the old K
        self.assumed_size: Optional[Tuple[int, int]] = None
        self.notes: Tuple[str, ...] = ()
        self._rays: Optional[Tuple[Tuple[int, int], np.ndarray, np.ndarray]] = None
        # the same points from two compiled calls where numba is installed (runtime/projection_compiled.py); loaded
        # here, not at the first frame, so that its compilation never stalls a live one
        self._compiled = compiled_projection()

    @classmethod
    def from_camera_info(cls, info: Any, **kwargs: Any) -> "DepthProjector":
        """From a sensor_msgs/CameraInfo (ROS 1 `K` or ROS 2 `k`), as a message object or a dict, by the one rule
        for camera_info (ascsw.runtime.intrinsics: K a camera matrix, binning and ROI applied as image_geometry
        does, D of its model's length); what the projector leaves out (distortion) is in ``notes``."""
        from ascsw.runtime.intrinsics import intrinsics_from_camera_info

        intr = intrinsics_from_camera_info(info)
        if "image_size" not in kwargs:
            kwargs["image_size"] = intr.image_size
        projector = cls(fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy, **kwargs)
        projector.notes = intr.notes
        return projector

    def with_camera_info(self, info: Any) -> "DepthProjector":
        """A projector with this one's options and the intrinsics of ``info`` (a camera_info that changed)."""
        return DepthProjector.from_camera_info(
            info, depth_scale=self.depth_scale, z_range=self.z_range, voxel_size=self.voxel_size,
            extrinsic=self.extrinsic, constant_z=self.constant_z, resize_mask=self.resize_mask)

    def geometry_error(self, depth_hw: Tuple[int, int], mask_hw: Tuple[int, int]) -> Optional[str]:
        """Why a depth image of ``depth_hw`` cannot be projected with these intrinsics for a mask of ``mask_hw``
        (None when it can): the one rule for colour, depth and intrinsics agreeing. Intrinsics without a size
        are taken, at the first depth they accept, as for that size (``assumed_size``); a later depth of another
        size is refused."""
        depth_hw, mask_hw = tuple(depth_hw[:2]), tuple(mask_hw[:2])
        if mask_hw != depth_hw and self.resize_mask == "refuse":
            return (f"mask {mask_hw} and depth {depth_hw} differ in size; align depth to colour or allow "
                    "resize_mask='nearest'")
        if self.image_size is not None:
            if depth_hw != self.image_size:
                return (f"depth is {depth_hw[1]}x{depth_hw[0]} but the intrinsics are for {self.image_size[1]}x"
                        f"{self.image_size[0]}: points would land in the wrong place; the camera_info must describe "
                        "the depth image")
            if mask_hw != depth_hw and abs(mask_hw[1] * depth_hw[0] - mask_hw[0] * depth_hw[1]) > 0.01 * mask_hw[1] * depth_hw[0]:
                return (f"colour {mask_hw[1]}x{mask_hw[0]} and depth {depth_hw[1]}x{depth_hw[0]} differ in aspect ratio; "
                        "depth must be aligned to colour (aligned_depth_to_color)")
        elif mask_hw != depth_hw:
            return (f"colour {mask_hw[1]}x{mask_hw[0]} and depth {depth_hw[1]}x{depth_hw[0]} differ in size and the "
                    "intrinsics do not say which image they describe (no camera_info width/height): points would "
                    "land in the wrong place; align depth to colour, or give a camera_info with its size")
        elif self.assumed_size is not None and depth_hw != self.assumed_size:
            return (f"depth is {depth_hw[1]}x{depth_hw[0]} but the intrinsics carry no image size (camera_info "
                    f"width/height 0, or --intrinsics) and were taken as for the first frame's {self.assumed_size[1]}x"
                    f"{self.assumed_size[0]}: the camera changed mode, points would land in the wrong place; give a "
                    "camera_info with its width/height for each mode")
        if not (0 <= self.cx <= depth_hw[1] and 0 <= self.cy <= depth_hw[0]):
            return (f"the principal point ({self.cx:g}, {self.cy:g}) lies outside the {depth_hw[1]}x{depth_hw[0]} depth "
                    "image: the intrinsics are for another resolution")
        if self.image_size is None and self.assumed_size is None:
            self.assumed_size = depth_hw  # the first frame these size-less intrinsics are used with
        return None

    def _ray_tables(self, shape: Tuple[int, int]):
        if self._rays is None or self._rays[0] != shape:
            h, w = shape
            self._rays = (shape, ((np.arange(w) - self.cx) / self.fx).astype(np.float32),
                          ((np.arange(h) - self.cy) / self.fy).astype(np.float32))
        return self._rays[1], self._rays[2]

    def project(self, mask: np.ndarray, depth: np.ndarray, pixels: Optional[np.ndarray] = None) -> np.ndarray:
        """(N, 3) float32 points of the valid mask pixels (voxel centroids when voxel_size > 0).

        ``pixels``: the mask's nonzero pixels as ascending flat (row-major) indices, when the caller has them
        already (:attr:`SlidingWindowFilter.kept_pixels` of the mask SW just returned): it saves two passes over
        the frame. Used only where the mask is the depth's size; otherwise the resized mask is scanned."""
        if not isinstance(depth, np.ndarray) or depth.ndim != 2 or 0 in depth.shape:
            raise AscswError(f"depth must be a non-empty 2-D image, got shape {getattr(depth, 'shape', type(depth))}")
        if depth.dtype not in DEPTH_DTYPES:
            raise AscswError(f"depth dtype {depth.dtype} unsupported: use uint16 (with depth_scale) or float32 metres")
        if not isinstance(mask, np.ndarray) or mask.ndim != 2 or 0 in mask.shape:
            raise AscswError(f"the mask must be a non-empty 2-D image, got shape {getattr(mask, 'shape', type(mask))}")
        problem = self.geometry_error(depth.shape, mask.shape)
        if problem is not None:
            raise AscswError(problem)
        if mask.shape != depth.shape:
            mask = cv2.resize(mask.astype(np.uint8), (depth.shape[1], depth.shape[0]), interpolation=cv2.INTER_NEAREST)
            pixels = None
        if pixels is not None:  # the compiled path checks the bounds in its own pass over them
            flat = _checked_pixels(pixels, depth.size, bounds=self._compiled is None)
        else:
            flat = np.flatnonzero(mask if mask.dtype == np.bool_ else mask != 0)  # bool scans ~15x faster than uint8
        if flat.size == 0:
            return np.zeros((0, 3), np.float32)
        xr, yr = self._ray_tables(depth.shape)
        if self._compiled is not None:
            pts = self._compiled.camera_points(depth, flat, self.depth_scale, self.z_range, xr, yr)
            if pts is None:  # an index outside the depth: the numpy path's message
                _checked_pixels(flat, depth.size)
        else:
            raw = depth.ravel()[flat]
            if depth.dtype == np.uint16:
                z = raw.astype(np.float32) * np.float32(self.depth_scale)
            else:
                z = raw.astype(np.float32)
            valid = (z >= self.z_range[0]) & (z <= self.z_range[1])  # NaN compares False: invalid
            flat, z = flat[valid], z[valid]
            v, u = np.divmod(flat, depth.shape[1])
            pts = np.empty((len(z), 3), np.float32)
            pts[:, 0] = xr[u] * z
            pts[:, 1] = yr[v] * z
            pts[:, 2] = z
        if self.extrinsic is not None:
            r, t = self.extrinsic[:3, :3].astype(np.float32), self.extrinsic[:3, 3].astype(np.float32)
            pts = pts @ r.T + t
        if self.constant_z is not None:
            pts[:, 2] = self.constant_z
        if self.voxel_size > 0 and len(pts):
            voxels = self._compiled.voxel_centroids if self._compiled is not None else voxel_centroids
            pts = voxels(pts, self.voxel_size, planar=self.constant_z is not None)
        return pts


def _checked_pixels(pixels: np.ndarray, size: int, bounds: bool = True) -> np.ndarray:
    """A caller's ``pixels`` as flat indices into an image of ``size`` pixels, or one clear error; with ``bounds``
    False, only their type and shape (the compiled path checks the bounds as it reads)."""
    pixels = np.asarray(pixels)
    if pixels.ndim != 1 or not (np.issubdtype(pixels.dtype, np.integer) or pixels.size == 0):
        raise AscswError(f"pixels must be a 1-D array of flat integer indices, got {pixels.dtype} of shape "
                         f"{pixels.shape}")
    if bounds and pixels.size and (int(pixels.min()) < 0 or int(pixels.max()) >= size):
        raise AscswError(f"pixels index {int(pixels.min())}..{int(pixels.max())} outside the depth image's {size} "
                         "pixels: pass the indices of the mask given with them (SlidingWindowFilter.kept_pixels)")
    return pixels


class CompiledProjection(NamedTuple):
    camera_points: Callable[..., np.ndarray]
    voxel_centroids: Callable[[np.ndarray, float, bool], np.ndarray]


def compiled_projection() -> Optional[CompiledProjection]:
    """runtime.projection_compiled's functions where numba is installed (the ``fast-sw`` extra), else None: the same
    points, ~0.5 ms less per default-model frame. ``ASCSW_SW_COMPILED=0`` turns it off (runtime/compiled.py)."""
    return _load_projection() if compiled.allowed() else None


@functools.lru_cache(maxsize=None)
def _load_projection() -> Optional[CompiledProjection]:
    def load():
        from ascsw.runtime.projection_compiled import camera_points_compiled, voxel_centroids_compiled, warm_up

        warm_up()
        return CompiledProjection(camera_points_compiled, voxel_centroids_compiled)

    return compiled.load_or_warn(load, "projection", "numpy's (the same points, slower)", stacklevel=4)


def voxel_centroids(points: np.ndarray, size: float, planar: bool = False) -> np.ndarray:
    """One point per occupied voxel, at the centroid of the points inside it (voxels in the order of their key)."""
    if len(points) == 0:
        return np.zeros((0, 3), np.float32)
    # per axis as 1-D arrays: reductions over an (N, 3) array's columns are several times slower
    cells = [np.floor(points[:, axis] / np.float32(size)).astype(np.int64) for axis in range(3)]
    if planar:
        cells[2] = np.zeros_like(cells[2])
    cells = [c - c.min() for c in cells]
    span = [int(c.max()) + 1 for c in cells]
    keys = (cells[0] * span[1] + cells[1]) * span[2] + cells[2]
    # np.unique(keys, return_inverse=True, return_counts=True), the same arrays at about half its cost
    order = np.argsort(keys)
    ordered = keys[order]
    starts = np.empty(len(keys), np.bool_)
    starts[0] = True
    np.not_equal(ordered[1:], ordered[:-1], out=starts[1:])
    inverse = np.empty(len(keys), np.intp)
    inverse[order] = np.cumsum(starts) - 1
    counts = np.diff(np.append(np.flatnonzero(starts), len(keys)))
    out = np.empty((len(counts), 3), np.float32)
    for axis in range(3):
        out[:, axis] = np.bincount(inverse, weights=points[:, axis], minlength=len(counts)) / counts
    return out
