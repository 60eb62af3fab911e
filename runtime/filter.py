"""The Sliding Window (SW) filter, exactly as ../shared/design/SW.md specifies it.

Per frame: morphology with an all-ones (kh, kw) kernel; 8- or 4-connected components; ids inherited from the
previous frame's nearest unused centroid (components by decreasing area, ties in row-major scan order;
nearest ties by the smaller id; strictly closer than ``match_distance``); a window of the last ``window``
frames' id sets; a component is kept when n - K <= c(id) <= n, n being the largest count in the window.

Bounded in time and memory whatever the mask holds (a noisy mask can have tens of thousands of components):

* Counts need no id sets. An id is only ever inherited from the frame just before, and ids are never reused,
  so the frames holding an id form one unbroken run. A current id's count is therefore min(age, frames in the
  window), its age being the length of its run so far; and the largest count n is the largest, over the frames
  f in the window, of min(the oldest age in f, the frames from the window's start to f). The state is the
  previous frame's ids, ages and centroids plus one number per frame of the window: O(components + window).
* Matching (Algorithm 2, greedy by area) needs no n x m table: a k-d tree gives each component its nearest
  previous centroids, ordered by the spec's own distance arithmetic and ties by id; the greedy pass takes the
  first free one. Where a component's list cannot decide (all of it taken, or ties at its edge), that
  component alone is settled by a scan of the free centroids. Small frames (the usual tens of components) use
  the plain n x m scan, which is cheaper there. Where numba is installed (the ``fast-sw`` extra), matching is
  compiled instead (runtime/greedy_compiled.py): the plain scan on small frames, a grid search on large ones,
  ~12x faster than the tree at 10,000 components; on small frames the visiting order and the ids come from the
  same compiled call (~0.1 ms less a frame than numpy's bookkeeping around it, with cold caches). All give the
  spec's result exactly (tests/runtime/test_filter.py, test_greedy_compiled.py); benchmarks/bench_sw_noisy.py
  times them on noisy masks.
* Labelling: OpenCV's connected components and numpy's sums over the foreground pixels, or, where numba is
  installed, one compiled pass over the foreground's runs (runtime/components_compiled.py): the same components,
  areas, centroids and first pixels, ~1 ms less per frame on the default model's masks. There an erosion (the
  bundles' setting) is taken on the runs too, so the frame is scanned once, not for the box, the morphology and
  the labelling in turn (~0.3 ms less again).
* The one bound beyond the spec, so that a burst of noise (tens of thousands of specks: a glare, a sensor fault)
  cannot stall the robot: only the first ``max_matched`` components in the spec's visiting order (the largest)
  are matched; the rest, the smallest, start new ids as if nothing lay within the match distance. Matching is
  sequential in that order, so every matched component gets exactly the spec's id (a cable, being large, keeps its
  id through the burst), and the cost is bounded by ``max_matched``. Frames over it are counted
  (``frames_over_bound``). ``max_matched=None`` is the spec with no bound.
"""
from __future__ import annotations

import functools
import importlib
import math
from collections import deque
from typing import Callable, Deque, Dict, NamedTuple, Optional, Tuple

import cv2
import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime import compiled
from ascsw.runtime.contract import MORPHS, PAPER_SW, SWSettings

# Below this many (current x previous) pairs the full distance scan beats building a k-d tree.
DENSE_PAIRS = 4096
NEIGHBOURS = 16  # nearest previous centroids listed per component for the greedy pass (then the fallback)
# Components matched per frame, at most (the rest start new ids: see the module docstring). The default model's masks
# have tens (at most ~100 seen on the test sequences); 4096 single-pixel components match in ~40 ms on the 2-core
# Xeon this was measured on (benchmarks/results/sw_noisy.md).
MAX_MATCHED = 4096
# The k-d tree's distances and the spec's (float64 sqrt of dx*dx + dy*dy) may differ in the last bits: the tree is
# asked for a little more than needed, and its list is trusted only where the spec's distance is clearly inside it.
_SLACK = 1e-9
_NO_PIXEL = np.iinfo(np.int64).max  # a start for the first-pixel minimum (np.iinfo costs tens of us per call)


class SlidingWindowFilter:
    def __init__(self, kernel: Tuple[int, int] = PAPER_SW.kernel, window: int = PAPER_SW.window,
                 tolerance: int = PAPER_SW.tolerance,
                 match_distance: Optional[float] = None, morph: str = "erode", connectivity: int = 8,
                 max_matched: Optional[int] = MAX_MATCHED):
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
        # The upper bounds (where a number creates resources) are the contract's, one rule for every caller:
        # bundle manifests, CLI overrides and the library all pass through SWSettings.
        s = SWSettings.from_dict({"kernel": [kh, kw],
                                  "window": _plain(window), "tolerance": _plain(tolerance),
                                  "match_distance": _plain(match_distance), "morph": morph,
                                  "connectivity": _plain(connectivity)}, "SlidingWindowFilter")
        self.kernel = s.kernel
        self.window, self.tolerance, self.morph, self.connectivity = s.window, s.tolerance, s.morph, s.connectivity
        self.match_distance = s.match_distance
        if max_matched is not None and (isinstance(max_matched, bool) or not isinstance(_plain(max_matched), int)
                                        or max_matched < 1):
            raise AscswError(f"max_matched must be a whole number of components >= 1 (or None), got {max_matched!r}")
        self.max_matched = None if max_matched is None else int(max_matched)
        self.frames_over_bound = 0  # frames whose smallest components started new ids unmatched (max_matched)
        self._element = np.ones(self.kernel, np.uint8)
        # Loaded and compiled here, not at the first noisy frame, so that numba's import and compilation (~1.7 s, or
        # ~0.7 s from its cache; once per process) never stall a live frame.
        self._compiled = compiled_matcher()
        if self._compiled is None:
            # likewise the k-d tree's import (scipy.spatial, ~1 s on a 2-core Xeon): paid at the first frame with
            # more components than the dense table takes, it stalled a live node for a second and it dropped a frame
            import scipy.spatial  # noqa: F401
        self._assign_small, self._small_pairs = compiled_small_frames()
        self._components = compiled_components()
        # with the compiled labelling, an erosion (or none) is taken on the foreground's runs inside it: one scan of
        # the frame instead of the box's, the morphology's and the labelling's
        self._erode_on_runs = self.morph == "erode" or self.kernel == (1, 1)
        self._buffers: Dict[str, np.ndarray] = {}
        self.reset()

    def settings(self) -> SWSettings:
        return SWSettings(self.kernel, self.window, self.tolerance, self.match_distance, self.morph, self.connectivity)

    def reset(self) -> None:
        """Back to the initial state (use between sequences)."""
        self._prev_ids = np.zeros(0, np.int64)
        self._prev_ages = np.zeros(0, np.int64)
        self._prev_centroids = np.zeros((0, 2), np.float64)
        self._oldest: Deque[int] = deque()  # per frame in the window: the largest age of its ids (0: none)
        self._next_id = 0
        self._shape: Optional[Tuple[int, int]] = None
        self.kept_pixels: Optional[np.ndarray] = None  # the last output's nonzero pixels, flat (see update)

    def _morph(self, m: np.ndarray, dst: np.ndarray) -> np.ndarray:
        if self.kernel == (1, 1):
            return m
        if self.morph == "erode":
            return cv2.erode(m, self._element, dst=dst)
        if self.morph == "dilate":
            return cv2.dilate(m, self._element, dst=dst)
        return cv2.morphologyEx(m, cv2.MORPH_CLOSE, self._element, dst=dst)

    def _box(self, m: np.ndarray) -> Tuple[slice, slice]:
        """Rows and columns around the mask's foreground that the morphology can reach (empty for an empty
        mask). Twice the kernel, deliberately generous: erosion and dilation reach a kernel less one beyond the
        foreground, a closing (dilation, then erosion) twice that."""
        x, y, w, h = cv2.boundingRect(m)
        if w == 0:
            return slice(0, 0), slice(0, 0)
        kh, kw = self.kernel if self.kernel != (1, 1) else (0, 0)
        return (slice(max(y - 2 * kh, 0), min(y + h + 2 * kh, m.shape[0])),
                slice(max(x - 2 * kw, 0), min(x + w + 2 * kw, m.shape[1])))

    def _scratch(self, shape: Tuple[int, int], dtype: type, name: str) -> np.ndarray:
        """A work buffer kept between frames (what the morphology and labelling write): a frame's worth of fresh
        pages each time costs more than the work on a sparse mask."""
        buf = self._buffers.get(name)
        if buf is None or buf.shape != shape or buf.dtype != dtype:
            buf = self._buffers[name] = np.empty(shape, dtype)
        return buf

    def _check_shape(self, shape: Tuple[int, int]) -> None:
        if self._shape is not None:
            if shape != self._shape:
                raise AscswError(f"mask shape {shape} differs from the previous frame's {self._shape}; "
                                 "call reset() between sequences of different sizes")
            return
        if self.kernel[0] > shape[0] or self.kernel[1] > shape[1]:
            raise AscswError(f"the SW kernel {self.kernel[0]}x{self.kernel[1]} (rows x columns) is larger than the "
                             f"{shape[0]}x{shape[1]} mask it filters: it would blank every mask; use a smaller kernel "
                             "(--sw-kernel ROWS COLS; the paper's is 1 1)")
        self._shape = shape

    def update(self, mask: np.ndarray) -> np.ndarray:
        """Filter one frame's binary mask (nonzero = cable); same shape and dtype back. The kept pixels' flat
        indices (row-major, ascending) are left in :attr:`kept_pixels`, for a projector to reuse."""
        if not isinstance(mask, np.ndarray) or mask.ndim != 2 or 0 in mask.shape:
            raise AscswError(f"SW expects a non-empty 2-D mask, got shape {getattr(mask, 'shape', type(mask))}")
        self._check_shape(mask.shape)
        # Morphology with a flat kernel commutes with "nonzero": a uint8 mask is filtered as it is (min/max of its
        # values), which saves a binarising pass over the frame; other dtypes are made 0/1 first.
        src = mask if mask.dtype == np.uint8 else (mask != 0).view(np.uint8)
        # A mask holds a few thousand cable pixels of a 300,000-pixel frame, and right after inference, with the
        # caches cold, each full-frame pass costs 0.2-0.5 ms. So the compiled labelling lists the foreground once and
        # erodes its runs; otherwise only the box around the foreground is morphed and labelled, with a margin the
        # morphology can reach into and out of. Results are the full frame's either way.
        if self._components is not None and self._erode_on_runs:
            area, first, centroids, emit = self._label_eroded(src)
        else:
            rows, cols = self._box(src)
            morphed = src[rows, cols]
            if morphed.size:
                morphed = self._morph(morphed, self._scratch(mask.shape, np.uint8, "morph")[rows, cols])
            labelled = self._label_compiled if self._components is not None else self._label_opencv
            area, first, centroids, emit = labelled(morphed, rows, cols, mask.shape)
        n = len(area)
        ids, ages = self._assign(area, first, centroids, mask.shape)
        counts, top = self._push(ages)
        keep = (counts >= top - self.tolerance) & (counts <= top)
        self._prev_ids, self._prev_ages, self._prev_centroids = ids, ages, centroids
        out = np.zeros(mask.shape, np.uint8)  # a new array, never the caller's mask
        self.kept_pixels = emit(keep, out, 255 if mask.dtype == np.uint8 else 1) if n else np.zeros(0, np.int64)
        return out.astype(mask.dtype, copy=False)

    def _label_opencv(self, morphed: np.ndarray, rows: slice, cols: slice, shape: Tuple[int, int]):
        """Components of the morphed box by OpenCV and numpy: (area, first pixel, centroids, and a function that
        writes the kept components into the output and returns their pixels)."""
        # Labels only (connectedComponentsWithStats costs ~5x more); area, centroid and first pixel come from
        # the sparse foreground coordinates, which findNonZero returns in row-major scan order. There are never
        # more components than foreground pixels: under 65535 of them, 16-bit labels halve what labelling writes.
        pts = cv2.findNonZero(morphed) if morphed.size else None
        pts = pts.reshape(-1, 2) if pts is not None else np.zeros((0, 2), np.int32)  # (N,1,2) in 4.x, (N,2) in 5.x
        xs, ys = pts[:, 0] + cols.start, pts[:, 1] + rows.start
        flat = ys.astype(np.int64) * shape[1] + xs
        if len(flat):
            ltype = cv2.CV_16U if len(flat) < 65535 else cv2.CV_32S
            labels = self._scratch(shape, np.uint16 if ltype == cv2.CV_16U else np.int32, "labels")[rows, cols]
            n_labels, labels = cv2.connectedComponents(morphed, labels, connectivity=self.connectivity, ltype=ltype)
            lab = labels[pts[:, 1], pts[:, 0]].astype(np.intp) - 1
        else:
            n_labels, lab = 1, np.zeros(0, np.intp)
        n = n_labels - 1
        area = np.bincount(lab, minlength=n)
        centroids = np.empty((n, 2), np.float64)
        first = np.full(n, _NO_PIXEL, np.int64)
        if n:
            centroids[:, 0] = np.bincount(lab, weights=xs, minlength=n) / area
            centroids[:, 1] = np.bincount(lab, weights=ys, minlength=n) / area
            np.minimum.at(first, lab, flat)  # each component's first pixel in scan order

        def emit(keep: np.ndarray, out: np.ndarray, on: int) -> np.ndarray:
            if keep.all():  # every component kept: the morphed box as {0, on}
                cv2.threshold(morphed, 0, on, cv2.THRESH_BINARY, dst=out[rows, cols])
                return flat
            kept = flat[keep[lab]]
            out.ravel()[kept] = on
            return kept

        return area, first, centroids, emit

    def _label_compiled(self, morphed: np.ndarray, rows: slice, cols: slice, shape: Tuple[int, int]):
        """The same as :meth:`_label_opencv` from one compiled pass over the box (runtime/components_compiled.py)."""
        labelling = self._components
        runs = self._scratch((5, labelling.run_capacity(shape)), labelling.run_dtype, "runs")
        if morphed.size:
            n_runs, area, centroids, first = labelling.label_runs(morphed, rows.start, cols.start, shape[1],
                                                                  self.connectivity, runs)
        else:  # an empty mask: no box
            n_runs, area, centroids, first = 0, np.zeros(0, np.int64), np.zeros((0, 2)), np.zeros(0, np.int64)

        def emit(keep: np.ndarray, out: np.ndarray, on: int) -> np.ndarray:
            return labelling.emit_kept(runs, n_runs, keep, rows.start, cols.start, shape[1], on, out.ravel(),
                                       int(area.sum()))

        return area, first, centroids, emit

    def _label_eroded(self, src: np.ndarray):
        """The same as :meth:`_label_compiled` of the eroded box, from the frame's foreground pixels
        (runtime/components_compiled.py label_eroded): no box, no morphed copy."""
        labelling = self._components
        runs = self._scratch((5, labelling.run_capacity(src.shape)), labelling.run_dtype, "runs")
        raw = self._scratch((3, labelling.run_capacity(src.shape)), labelling.run_dtype, "raw runs")
        n_runs, area, centroids, first = labelling.label_eroded(src, self.kernel, self.connectivity, runs, raw)

        def emit(keep: np.ndarray, out: np.ndarray, on: int) -> np.ndarray:
            return labelling.emit_kept(runs, n_runs, keep, 0, 0, src.shape[1], on, out.ravel(), int(area.sum()))

        return area, first, centroids, emit

    def _assign(self, area: np.ndarray, first: np.ndarray, centroids: np.ndarray,
                shape: Tuple[int, int]) -> Tuple[np.ndarray, np.ndarray]:
        """Each component's id and age (consecutive frames it has held that id, this one included)."""
        n = len(area)
        if n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        limit = self.match_distance if self.match_distance is not None else 0.05 * float(np.hypot(*shape))
        visits = n if self.max_matched is None else min(n, self.max_matched)
        if visits < n:
            self.frames_over_bound += 1
        if self._assign_small is not None and visits * len(self._prev_ids) <= self._small_pairs:
            # the usual frame, tens of components: ordering, matching and ids in one compiled call
            ids, ages, self._next_id = self._assign_small(area, first, centroids, self._prev_ids, self._prev_ages,
                                                          self._prev_centroids, self._next_id, limit, visits)
            return ids, ages
        order = np.lexsort((first, -area))  # decreasing area, ties by row-major scan position
        by_id = np.argsort(self._prev_ids, kind="stable")  # previous components in id order: index ties = id ties
        prev = self._prev_centroids[by_id]
        visit = order[:visits]  # the greedy pass is sequential: the first ones' ids are the spec's
        if len(prev) == 0:
            match = np.full(n, -1, np.int64)
        elif self._compiled is not None:  # a grid search on large frames (small ones are matched above)
            match = self._compiled(centroids, prev, visit, limit)
        elif n * len(prev) <= DENSE_PAIRS:
            match = greedy_match_dense(centroids, prev, visit, limit)
        else:
            match = greedy_match(centroids, prev, visit, limit, NEIGHBOURS)
        matched = match >= 0
        ids = np.empty(n, np.int64)
        ages = np.ones(n, np.int64)
        ids[matched] = self._prev_ids[by_id][match[matched]]
        ages[matched] = self._prev_ages[by_id][match[matched]] + 1
        fresh = order[~matched[order]]  # new ids in visiting order, as the spec hands them out
        ids[fresh] = np.arange(self._next_id, self._next_id + len(fresh))
        self._next_id += len(fresh)
        return ids, ages

    def _push(self, ages: np.ndarray) -> Tuple[np.ndarray, int]:
        """Push this frame; (each current id's count, the largest count n over every id in the window)."""
        self._oldest.append(int(ages.max()) if len(ages) else 0)
        while len(self._oldest) > self.window:
            self._oldest.popleft()
        frames = len(self._oldest)
        # the frame at position i (0 = oldest) has i + 1 frames of the window up to it: no id seen there counts more
        top = max(min(a, i + 1) for i, a in enumerate(self._oldest))
        return np.minimum(ages, frames), top


def compiled_matcher() -> Optional[Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray]]:
    """runtime.greedy_compiled's matcher where numba is installed (the ``fast-sw`` extra), else None (then the
    k-d tree path: the same ids, ~12x slower at 10,000 components). ``ASCSW_SW_COMPILED=0`` turns it off; a numba
    that cannot load costs one warning (runtime/compiled.py)."""
    return _load_compiled() if compiled.allowed() else None


def compiled_small_frames() -> Tuple[Optional[Callable], int]:
    """runtime.greedy_compiled's assign_small where numba is installed (else None), and the most (visited x
    previous) component pairs it takes: the usual frame's ordering, matching and ids in one compiled call. The
    same switch and fallback as :func:`compiled_matcher`."""
    if not compiled.allowed():
        return None, 0
    loaded = _load_small_frames()
    return (None, 0) if loaded is None else loaded


class CompiledLabelling(NamedTuple):
    label_runs: Callable
    label_eroded: Callable
    emit_kept: Callable
    run_capacity: Callable[[Tuple[int, int]], int]
    run_dtype: type


def compiled_components() -> Optional[CompiledLabelling]:
    """runtime.components_compiled's labelling where numba is installed, else None (then
    OpenCV's labelling and numpy: the same components, ~1 ms more per frame on the default model's masks). The
    same switch and fallback as :func:`compiled_matcher`."""
    return _load_components() if compiled.allowed() else None


@functools.lru_cache(maxsize=None)
def _load_compiled() -> Optional[Callable[[np.ndarray, np.ndarray, np.ndarray, float], np.ndarray]]:
    """Once per process: the compiled matcher, or None with one warning."""
    def load():
        from ascsw.runtime.greedy_compiled import greedy_match_compiled, warm_up

        warm_up()
        return greedy_match_compiled

    return compiled.load_or_warn(load, "SW matcher", "the k-d tree (the same ids, slower on noisy masks)",
                                 stacklevel=4)


@functools.lru_cache(maxsize=None)
def _load_small_frames() -> Optional[Tuple[Callable, int]]:
    """Once per process: the compiled small-frame assignment and its size limit, or None with one warning."""
    def load():
        greedy_compiled = importlib.import_module("ascsw.runtime.greedy_compiled")
        greedy_compiled.warm_up()
        return greedy_compiled.assign_small, greedy_compiled.PLAIN_SCAN_PAIRS

    return compiled.load_or_warn(load, "SW assignment", "numpy's (the same ids, slower)", stacklevel=4)


@functools.lru_cache(maxsize=None)
def _load_components() -> Optional[CompiledLabelling]:
    """Once per process: the compiled labelling, or None with one warning."""
    def load():
        labelling = importlib.import_module("ascsw.runtime.components_compiled")
        labelling.warm_up()
        return CompiledLabelling(labelling.label_runs, labelling.label_eroded, labelling.emit_kept,
                                 labelling.run_capacity, labelling.RUN_DTYPE)

    return compiled.load_or_warn(load, "SW labelling", "OpenCV's (the same components, slower)", stacklevel=4)


def _plain(v):
    """numpy scalars as Python numbers (the contract checks Python types); anything else as it is."""
    return v.item() if isinstance(v, np.generic) else v


def _distances(cur: np.ndarray, prev: np.ndarray) -> np.ndarray:
    """The spec's Euclidean distance, with the same float64 arithmetic everywhere it is computed."""
    dx = cur[..., 0] - prev[..., 0]
    dy = cur[..., 1] - prev[..., 1]
    return np.sqrt(dx * dx + dy * dy)


def greedy_match_dense(cur: np.ndarray, prev: np.ndarray, order: np.ndarray, limit: float) -> np.ndarray:
    """Algorithm 2 over the full distance table: for each component in ``order``, the nearest free previous
    centroid (ties: the smaller index, i.e. id), taken when strictly closer than ``limit``; -1 for none."""
    dist = _distances(cur[order][:, None, :], prev[None, :, :])  # rows in visiting order
    # each row nearest first, equal distances by the smaller index: the first free entry is the one to take
    ranked = np.argsort(dist, axis=1, kind="stable")
    near = np.take_along_axis(dist, ranked, 1) < limit
    match = [-1] * len(cur)
    taken = [False] * len(prev)  # tens of components: plain Python beats numpy calls per component
    for k, row, close in zip(order.tolist(), ranked.tolist(), near.tolist()):
        for j, ok in zip(row, close):
            if not ok:
                break  # the nearest free one is at least limit away
            if not taken[j]:
                taken[j] = True
                match[k] = j
                break
    return np.asarray(match, np.int64)


def greedy_match(cur: np.ndarray, prev: np.ndarray, order: np.ndarray, limit: float,
                 neighbours: int = NEIGHBOURS) -> np.ndarray:
    """The same result as :func:`greedy_match_dense` without the n x m table: O(n log n) to list each
    component's nearest previous centroids, then one step per listed centroid the greedy pass finds taken.
    Only the components in ``order`` are visited (and listed); the others stay -1.

    The lists come from a k-d tree, re-measured with the spec's arithmetic and ordered by (distance, index).
    A list is trusted only as far as it is provably complete: closer than its farthest entry (the tree may have
    left out one at an equal distance) and closer than ``limit``. A component whose trusted entries are all
    taken short of ``limit`` (on noisy masks, where the pass sweeps a region bare, up to two in five) is
    settled by one vectorised scan of the free centroids near it."""
    from scipy.spatial import cKDTree

    m = len(prev)
    tree = cKDTree(prev)
    width = min(neighbours, m)
    visiting = cur[order]
    idx, trusted, complete = _choices(tree, visiting, prev, width, limit)
    rows = [r[:t] for r, t in zip(idx.tolist(), trusted.tolist())]
    finals = complete.tolist()
    taken = bytearray(m)
    taken_np = np.frombuffer(taken, np.uint8)  # the same bytes, for the vectorised fallback
    match = [-1] * len(cur)
    cells: Optional[_Cells] = None
    for p, c in enumerate(order.tolist()):
        for j in rows[p]:
            if not taken[j]:
                taken[j] = 1
                match[c] = j
                break
        else:
            if finals[p]:
                continue  # nothing free within limit
            if cells is None:
                cells = _Cells(prev, limit)
            j = cells.nearest_free(visiting[p], taken_np)  # all trusted entries are taken
            if j >= 0:
                taken[j] = 1
                match[c] = j
    return np.asarray(match, np.int64)


def grid_cells(points: np.ndarray, size: float):
    """``points`` bucketed in square cells of side ``size`` from their minimum corner: (that corner, cells across,
    cells down, each point's cell key (row * across + column), the point indices by cell (ascending within a
    cell), and where each cell's run starts in them (one more entry than there are cells))."""
    lo = points.min(0)
    cell = np.floor((points - lo) / size).astype(np.int64)
    nx, ny = int(cell[:, 0].max()) + 1, int(cell[:, 1].max()) + 1
    key = cell[:, 1] * nx + cell[:, 0]
    members = np.argsort(key, kind="stable")
    starts = np.searchsorted(key[members], np.arange(nx * ny + 1))
    return lo, nx, ny, key, members, starts


class _Cells:
    """Previous centroids bucketed in square cells at least ``limit`` wide: every centroid closer than ``limit``
    to a point lies in the 3 x 3 cells around the point's own, so the exhaustive fallback looks only there. Each
    cell's 3 x 3 neighbourhood (indices ascending, x, y) is gathered once, when first asked for."""

    def __init__(self, prev: np.ndarray, limit: float):
        span = prev.max(0) - prev.min(0)
        self.limit = float(limit)
        self.size = max(float(limit), float(span.max()) / 512 + 1e-9)  # at most ~512 x 512 cells
        self.prev = prev
        self.lo, self.nx, self.ny, _, self.order, self.starts = grid_cells(prev, self.size)
        self._near: Dict[Tuple[int, int], Tuple[np.ndarray, np.ndarray, np.ndarray]] = {}

    def near(self, point: np.ndarray) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Indices (ascending), x and y of the previous centroids in the 3 x 3 cells around ``point``."""
        cx, cy = np.floor((point - self.lo) / self.size).astype(np.int64).tolist()
        got = self._near.get((cx, cy))
        if got is None:
            parts = []
            for y in range(max(cy - 1, 0), min(cy + 2, self.ny)):
                x0, x1 = max(cx - 1, 0), min(cx + 2, self.nx)
                if x0 < x1:
                    parts.append(self.order[self.starts[y * self.nx + x0]:self.starts[y * self.nx + x1]])
            ids = np.sort(np.concatenate(parts)) if parts else np.zeros(0, np.int64)
            got = self._near[(cx, cy)] = (ids, self.prev[ids, 0], self.prev[ids, 1])
        return got

    def nearest_free(self, point: np.ndarray, taken: np.ndarray) -> int:
        """Index of the nearest free previous centroid strictly closer than ``limit`` (ties: the smaller index),
        -1 for none, with the spec's arithmetic, over the 3 x 3 cells around ``point``."""
        ids, xs, ys = self.near(point)
        free = taken[ids] == 0
        dx = point[0] - xs[free]
        dy = point[1] - ys[free]
        d = np.sqrt(dx * dx + dy * dy)  # as _distances computes it
        if len(d) == 0:
            return -1
        best = int(d.argmin())  # ids ascend: the first minimum is the smallest index among equal distances
        return int(ids[free][best]) if d[best] < self.limit else -1


def _choices(tree, points: np.ndarray, prev: np.ndarray, k: int, limit: float):
    """Each point's ``k`` nearest previous centroids in the spec's (distance, index) order, how many of them are
    trusted (provably the nearest of all, and closer than ``limit``), and whether that list is final (nothing
    left out could be closer than ``limit``)."""
    m = len(prev)
    reach = limit * (1 + _SLACK) + _SLACK  # the tree may round a distance just under limit up past it
    _, idx = tree.query(points, k=k, distance_upper_bound=reach)
    idx = np.asarray(idx, np.int64).reshape(len(points), k)
    found = idx < m  # missing neighbours come back as index m
    d = _distances(points[:, None, :], prev[np.where(found, idx, 0)])
    d[~found] = math.inf
    idx[~found] = m
    # per row: by the spec's distance, ties by the smaller index (id). The tree's order is nearly that already;
    # only rows it breaks (equal distances, or last-bit differences) are sorted again.
    ordered = (d[:, 1:] > d[:, :-1]) | ((d[:, 1:] == d[:, :-1]) & (idx[:, 1:] >= idx[:, :-1]))
    redo = np.flatnonzero(~ordered.all(1))
    if len(redo):
        sort = np.lexsort((idx[redo], d[redo]))
        idx[redo] = np.take_along_axis(idx[redo], sort, 1)
        d[redo] = np.take_along_axis(d[redo], sort, 1)
    # whatever the tree left out of a full row is at least as far as the row's farthest entry (up to rounding),
    # possibly at an equal distance with a smaller index: only entries clearly closer are trusted
    edge = np.where(found.all(1) & (k < m), d[:, -1] * (1 - _SLACK), math.inf)
    bound = np.minimum(edge, limit)
    trusted = (d < bound[:, None]).sum(1)
    return idx, trusted, bound >= limit
