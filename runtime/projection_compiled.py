"""The projector's per-pixel work compiled with numba (the ``fast-sw`` extra), in two calls where numpy makes about
thirty (each costing tens of microseconds with the caches cold after inference: ~0.8 ms for the ~4,000 cable
pixels of a default-model frame):

* :func:`camera_points_compiled`: the depth at the cable pixels (their bounds checked), its range check and the
  back-projection through the ray tables (runtime.projector.DepthProjector.project's first half);
* :func:`voxel_centroids_compiled`: one centroid per occupied voxel (runtime.projector.voxel_centroids).

Bit for bit the same float32 points: the same float32 products and comparisons (the range's bounds as float32,
which is how numpy compares a float32 array with a Python float), cells from the same float32 division and
floor, voxels in the order of their key, and each voxel's sum taken in float64 over its points in their
original order, as numpy's bincount adds its weights. tests/runtime/test_projection_compiled.py compares them.
The extrinsic's matrix product stays numpy's (BLAS sums in an order of its own).
"""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np

from ascsw.runtime.compiled import jit


def voxel_centroids_compiled(points: np.ndarray, size: float, planar: bool = False) -> np.ndarray:
    """runtime.projector.voxel_centroids, compiled: ``points`` (N, 3) float32, voxels of side ``size`` (float32
    arithmetic, as there), the third axis ignored when ``planar``."""
    points = np.ascontiguousarray(points, np.float32)
    if len(points) == 0:
        return np.zeros((0, 3), np.float32)
    return _voxels(points, np.float32(size), bool(planar))


def camera_points_compiled(depth: np.ndarray, pixels: np.ndarray, depth_scale: float, z_range: Tuple[float, float],
                           x_rays: np.ndarray, y_rays: np.ndarray) -> Optional[np.ndarray]:
    """(N, 3) float32 camera-frame points of the ``pixels`` whose depth lies in ``z_range``, in their order: z from a
    uint16 depth times ``depth_scale``, or a float depth as float32; x = x_rays[u] z, y = y_rays[v] z.
    ``x_rays``/``y_rays``: float32 (u - cx) / fx and (v - cy) / fy per column and row. ``pixels``: flat indices
    into ``depth``, checked here in the same pass (a caller's indices past the image would read memory that is not
    the depth's): None when one lies outside it, for the caller to explain."""
    scale = np.float32(depth_scale) if depth.dtype == np.uint16 else np.float32(1)
    pts, inside = _camera_points(np.ascontiguousarray(depth).ravel(), np.ascontiguousarray(pixels, np.int64),
                                 depth.dtype == np.uint16, scale, np.float32(z_range[0]), np.float32(z_range[1]),
                                 x_rays, y_rays, depth.shape[1])
    return pts if inside else None


def warm_up() -> None:
    """Compile (or load from numba's cache) now, for every depth type the projector takes, not at the first frame."""
    rays = np.zeros(2, np.float32)
    for dtype in (np.uint16, np.float32, np.float64):
        camera_points_compiled(np.ones((2, 2), dtype), np.arange(2), 0.001, (0.0, 10.0), rays, rays)
    voxel_centroids_compiled(np.zeros((2, 3), np.float32), 0.02)


@jit
def _camera_points(depth, pixels, scaled, scale, near, far, x_rays, y_rays, width):
    pts = np.empty((pixels.shape[0], 3), np.float32)
    m = 0
    row_start = 0
    row_end = 0  # the row v's pixels: [row_start, row_end); empty until the first valid pixel
    v = 0
    for i in range(pixels.shape[0]):
        p = pixels[i]
        if p < 0 or p >= depth.shape[0]:
            return pts[:0], False
        z = np.float32(depth[p]) * scale if scaled else np.float32(depth[p])
        if z >= near and z <= far:  # NaN compares False: invalid
            # the row divided out only where it changes (an integer division costs tens of cycles a pixel, and
            # the pixels come in rows: SW's kept pixels ascend); any order gives the same u, v
            if p < row_start or p >= row_end:
                v = p // width
                row_start = v * width
                row_end = row_start + width
            pts[m, 0] = x_rays[p - row_start] * z
            pts[m, 1] = y_rays[v] * z
            pts[m, 2] = z
            m += 1
    return pts[:m], True


@jit
def _voxels(points, size, planar):
    n = points.shape[0]
    cells = np.empty((3, n), np.int64)
    for i in range(n):
        for a in range(3):
            cells[a, i] = 0 if planar and a == 2 else np.int64(np.floor(points[i, a] / size))
    lo0, lo1, lo2 = cells[0].min(), cells[1].min(), cells[2].min()
    span1, span2 = cells[1].max() - lo1 + 1, cells[2].max() - lo2 + 1
    # Voxels by hashing, not by sorting the points: each point joins its voxel's sums in its original order; only
    # the voxels are sorted by key at the end. Consecutive points (pixels along a row) mostly share a voxel, whose
    # slot is then reused without a lookup.
    bits = 1
    while (1 << bits) < 2 * n:
        bits += 1
    mask = (1 << bits) - 1
    table = np.full(1 << bits, -1, np.int32)  # voxel slot per hash bucket, -1: empty
    voxel_key = np.empty(n, np.int64)
    sums = np.empty((n, 3), np.float64)  # each voxel's, zeroed when it is first seen
    counts = np.empty(n, np.int64)
    m = 0
    last_key = 0
    v = 0
    for i in range(n):
        key = ((cells[0, i] - lo0) * span1 + (cells[1, i] - lo1)) * span2 + (cells[2, i] - lo2)
        if i == 0 or key != last_key:  # no sentinel key: spans past 2**64 wrap keys to any value, as numpy's do
            h = ((key * -7046029254386353131) >> (64 - bits)) & mask  # Fibonacci hashing (2^64 / golden ratio)
            while table[h] >= 0 and voxel_key[table[h]] != key:
                h = (h + 1) & mask
            v = table[h]
            if v < 0:
                v = m
                table[h] = v
                voxel_key[v] = key
                counts[v] = 0
                for a in range(3):
                    sums[v, a] = 0.0
                m += 1
            last_key = key
        counts[v] += 1
        for a in range(3):
            sums[v, a] += np.float64(points[i, a])  # as bincount adds its float64 weights, in the points' order
    order = np.argsort(voxel_key[:m])  # voxels by key (unique keys: any sort agrees)
    means = np.empty((m, 3), np.float32)
    for j in range(m):
        for a in range(3):
            means[j, a] = np.float32(sums[order[j], a] / counts[order[j]])
    return means
