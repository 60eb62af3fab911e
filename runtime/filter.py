"""The Sliding Window (SW) filter, exactly as ../shared/design/SW.md specifies it.

Per frame: morphology with an all-ones (kh, kw) kernel; 8- or 4-connected components; ids inherited from the
previous frame's nearest unused centroid (components by decreasing area, ties in row-major scan order;
nearest ties by the smaller id; strictly closer than ``match_distance``); a window of the last ``window``
frames' id sets; a component is kept when n - K <= c(id) <= n, n being the largest count in the window.

Vectorised: OpenCV labels the components and gives areas and centroids in one pass; the only Python loop
runs over components (tens per frame), never over pixels. Memory is bounded by ``window`` sets.
"""
from __future__ import annotations

import math
from collections import Counter, deque
from typing import Deque, FrozenSet, Optional, Tuple

import cv2
import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.contract import MORPHS, SWSettings


class SlidingWindowFilter:
    def __init__(self, kernel: Tuple[int, int] = (1, 1), window: int = 55, tolerance: int = 10,
                 match_distance: Optional[float] = None, morph: str = "erode", connectivity: int = 8):
        kh, kw = (int(kernel[0]), int(kernel[1]))
        if kh < 1 or kw < 1:
            raise AscswError(f"kernel {kernel} must have positive sides (rows, columns)")
        if morph not in MORPHS:
            raise AscswError(f"morph {morph!r} is not one of {', '.join(MORPHS)}")
        if connectivity not in (4, 8):
            raise AscswError(f"connectivity must be 4 or 8, got {connectivity}")
        if window < 1 or tolerance < 0:
            raise AscswError("window must be >= 1 and tolerance >= 0")
        if match_distance is not None and not (math.isfinite(match_distance) and match_distance > 0):
            raise AscswError(f"match_distance must be a finite number of pixels > 0 (or None), got {match_distance}")
        self.kernel = (kh, kw)
        self.window, self.tolerance, self.morph, self.connectivity = int(window), int(tolerance), morph, connectivity
        self.match_distance = match_distance
        self._element = np.ones((kh, kw), np.uint8)
        self.reset()

    def settings(self) -> SWSettings:
        return SWSettings(self.kernel, self.window, self.tolerance, self.match_distance, self.morph, self.connectivity)

    def reset(self) -> None:
        """Back to the initial state (use between sequences)."""
        self._prev_ids = np.zeros(0, np.int64)
        self._prev_centroids = np.zeros((0, 2), np.float64)
        self._queue: Deque[FrozenSet[int]] = deque()
        self._counts: Counter = Counter()
        self._next_id = 0
        self._shape: Optional[Tuple[int, int]] = None

    def _morph(self, m: np.ndarray) -> np.ndarray:
        if self.kernel == (1, 1):
            return m
        if self.morph == "erode":
            return cv2.erode(m, self._element)
        if self.morph == "dilate":
            return cv2.dilate(m, self._element)
        return cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._element)

    def update(self, mask: np.ndarray) -> np.ndarray:
        """Filter one frame's binary mask (nonzero = cable); same shape and dtype back."""
        if not isinstance(mask, np.ndarray) or mask.ndim != 2 or 0 in mask.shape:
            raise AscswError(f"SW expects a non-empty 2-D mask, got shape {getattr(mask, 'shape', type(mask))}")
        if self._shape is not None and mask.shape != self._shape:
            raise AscswError(f"mask shape {mask.shape} differs from the previous frame's {self._shape}; "
                             "call reset() between sequences of different sizes")
        self._shape = mask.shape
        binary = (mask != 0).view(np.uint8)  # a fresh 0/1 array, never a view of the caller's mask
        eroded = self._morph(binary)
        # Labels only (connectedComponentsWithStats costs ~5x more); area, centroid and first pixel come from
        # the sparse foreground coordinates, which findNonZero returns in row-major scan order.
        n_labels, labels = cv2.connectedComponents(eroded, connectivity=self.connectivity, ltype=cv2.CV_32S)
        n = n_labels - 1
        pts = cv2.findNonZero(eroded) if n else None
        pts = pts.reshape(-1, 2) if pts is not None else np.zeros((0, 2), np.int32)  # (N,1,2) in 4.x, (N,2) in 5.x
        xs, ys = pts[:, 0], pts[:, 1]
        lab = labels[ys, xs] - 1
        area = np.bincount(lab, minlength=n)
        centroids = np.empty((n, 2), np.float64)
        first = np.empty(n, np.int64)
        if n:
            centroids[:, 0] = np.bincount(lab, weights=xs, minlength=n) / area
            centroids[:, 1] = np.bincount(lab, weights=ys, minlength=n) / area
            _, pos = np.unique(lab, return_index=True)  # first occurrence = first pixel in scan order
            first = ys[pos].astype(np.int64) * mask.shape[1] + xs[pos]
        ids = self._assign(area, first, centroids, mask.shape)
        self._push(frozenset(ids.tolist()))
        counts = np.fromiter((self._counts[i] for i in ids.tolist()), np.int64, n)
        top = max(self._counts.values()) if self._counts else 0
        keep = (counts >= top - self.tolerance) & (counts <= top)
        self._prev_ids, self._prev_centroids = ids, centroids
        on = 255 if mask.dtype == np.uint8 else 1
        if n == 0 or keep.all():
            # eroded is this call's own array (never the caller's mask): scale it in place
            out = eroded if on == 1 else np.multiply(eroded, np.uint8(on), out=eroded)
        else:
            out = np.zeros(mask.shape, np.uint8)
            kept = keep[lab]
            out[ys[kept], xs[kept]] = on
        return out.astype(mask.dtype, copy=False)

    def _assign(self, area: np.ndarray, first: np.ndarray, centroids: np.ndarray, shape: Tuple[int, int]) -> np.ndarray:
        n = len(area)
        ids = np.empty(n, np.int64)
        if n == 0:
            return ids
        order = np.lexsort((first, -area))  # decreasing area, ties by row-major scan position
        limit = self.match_distance if self.match_distance is not None else 0.05 * float(np.hypot(*shape))
        out = ids.tolist()
        rows: list = []
        prev_ids: list = []
        if len(self._prev_ids):
            by_id = np.argsort(self._prev_ids, kind="stable")  # columns in id order: first minimum = smaller id
            prev_ids = self._prev_ids[by_id].tolist()
            diff = centroids[:, None, :] - self._prev_centroids[by_id][None, :, :]
            rows = np.sqrt(diff[..., 0] ** 2 + diff[..., 1] ** 2).tolist()
        free = list(range(len(prev_ids)))  # tens of components: plain Python beats numpy calls per component
        for k in order.tolist():
            best, best_d = -1, float("inf")
            row = rows[k] if rows else ()
            for j in free:
                if row[j] < best_d:
                    best, best_d = j, row[j]
            if best >= 0 and best_d < limit:
                out[k] = prev_ids[best]
                free.remove(best)
            else:
                out[k] = self._next_id
                self._next_id += 1
        ids[:] = out
        return ids

    def _push(self, ids: FrozenSet[int]) -> None:
        self._queue.append(ids)
        self._counts.update(ids)
        while len(self._queue) > self.window:
            for i in self._queue.popleft():
                self._counts[i] -= 1
                if self._counts[i] == 0:
                    del self._counts[i]
