"""SW's per-frame labelling compiled with numba (the ``fast-sw`` extra): a mask's connected components, their area,
centroid and first pixel, and the kept components written back: one scan of the box (or the frame) and two
compiled passes over its foreground, where the OpenCV and numpy path (runtime.filter) makes about a dozen passes.

Why by hand: on the default model's masks the cables cross the image, so the box SW labels is nearly the whole
frame (~280,000 pixels) while a few thousand of them are cable. OpenCV's labelling writes a label for every one of
those pixels, and numpy then gathers, counts and sums the cable pixels in separate passes, each with the caches
cold after inference. Here OpenCV's findNonZero lists the foreground pixels in row-major order (one vectorised
scan), and one compiled pass turns them into runs, joins each run with the runs of the row above that it touches
(8- or 4-connected) by union-find, and takes the statistics from the runs. The
components are those OpenCV finds; they are numbered in order of their first pixel, which SW does not depend on
(it orders them by area and first pixel). Sums are exact integers, so the centroids equal numpy's bit for bit
(tests/runtime/test_components_compiled.py checks this against the OpenCV path, and the whole filter against it).

An erosion (SW's usual morphology) needs no morphed frame either: :func:`label_eroded` lists the whole frame's
foreground, erodes its runs (each row's runs shrunk by the kernel's width, then intersected over the kernel's
rows) and labels those, one scan of the frame where the box, OpenCV's erosion and the box's scan made three (~0.3
ms a frame on the default model's masks with the caches cold). Dilation and closing keep OpenCV's morphology.
"""
from __future__ import annotations

from typing import Tuple

import cv2
import numpy as np

from ascsw.runtime.compiled import jit

RUN_DTYPE = np.int32  # a run's row, start, end, parent and component: all below 2**31 for any image OpenCV takes


def run_capacity(shape: Tuple[int, int]) -> int:
    """The most runs a mask of ``shape`` can hold: every other pixel of every row, one run each."""
    return int(shape[0]) * ((int(shape[1]) + 1) // 2)


def label_runs(box: np.ndarray, row0: int, col0: int, width: int, connectivity: int, runs: np.ndarray):
    """The connected components of ``box`` (a 2-D uint8 view, nonzero = foreground) at rows ``row0``.. and columns
    ``col0``.. of a frame ``width`` pixels wide. ``runs``: a (5, run_capacity(box.shape)) int32 work buffer, kept
    between frames (row, start, end, parent, component per run; 20 bytes a pixel of virtual memory, of which a
    frame touches 20 bytes a run).

    Returns (the number of runs, area, centroids (x, y) as float64, first pixel (flat index in the frame)), the
    last three per component; the runs stay in ``runs`` for :func:`emit_kept`."""
    # OpenCV's vectorised scan finds the few thousand foreground pixels of the box (~3x faster than a compiled
    # loop over its bytes); everything after it walks only those, in the row-major order findNonZero gives
    return _label(_foreground(box), int(row0), int(col0), int(width), 1 if connectivity == 8 else 0, runs)


def label_eroded(mask: np.ndarray, kernel: Tuple[int, int], connectivity: int, runs: np.ndarray,
                 raw: np.ndarray):
    """:func:`label_runs` of ``cv2.erode(mask, np.ones(kernel, np.uint8))`` over the whole frame, without the
    erosion's pass over the frame or a box around its foreground: OpenCV's findNonZero lists the frame's foreground
    pixels once (one vectorised scan, where the box, the erosion and the box's own scan made three), their runs are
    eroded as runs (the same pixels as OpenCV's erosion: anchor at the kernel's centre, beyond the frame counting as
    foreground), and the eroded runs labelled. ``raw``: a second work buffer like ``runs`` (3 rows suffice), for
    the runs before erosion."""
    pts, eight = _foreground(np.ascontiguousarray(mask)), 1 if connectivity == 8 else 0
    if tuple(kernel) == (1, 1):  # no erosion: the runs as they are
        return _label(pts, 0, 0, int(mask.shape[1]), eight, runs)
    return _label_eroded(pts, int(mask.shape[0]), int(mask.shape[1]), int(kernel[0]), int(kernel[1]), eight, raw, runs)


def _foreground(mask: np.ndarray) -> np.ndarray:
    """The nonzero pixels of ``mask`` as (x, y) int32 rows in row-major order (OpenCV's vectorised scan)."""
    pts = cv2.findNonZero(mask)
    return pts.reshape(-1, 2) if pts is not None else np.zeros((0, 2), np.int32)  # (N,1,2) in 4.x, (N,2) in 5.x


def emit_kept(runs: np.ndarray, n_runs: int, keep: np.ndarray, row0: int, col0: int, width: int, on: int,
              out: np.ndarray, total: int) -> np.ndarray:
    """Write ``on`` into ``out`` (the frame's output, flat) at the pixels of the components ``keep`` marks, and
    return those pixels' flat indices, ascending (``total``: an upper bound on their number, the labelled area)."""
    kept = np.empty(int(total), np.int64)
    m = _emit(runs, int(n_runs), keep, int(row0), int(col0), int(width), int(on), out, kept)
    return kept[:m]


def warm_up() -> None:
    """Compile (or load from numba's cache) now, not at the first frame."""
    frame = np.zeros((4, 4), np.uint8)
    frame[1, 1:3] = 1
    runs = np.empty((5, run_capacity(frame.shape)), RUN_DTYPE)
    n_runs, area, _, _ = label_runs(frame, 0, 0, 4, 8, runs)
    emit_kept(runs, n_runs, np.ones(len(area), np.bool_), 0, 0, 4, 255, np.zeros(frame.size, np.uint8), int(area.sum()))
    for kernel in ((1, 1), (2, 1)):
        label_eroded(frame, kernel, 8, runs, np.empty_like(runs))


@jit
def _join_above(k, run_start, run_end, parent, above_hi, eight, p):
    """Join run k (complete) with the runs of the row above that touch it: overlapping, or (8-connected) diagonal
    at either end. ``p``: the first run above that might. Returns the first that might touch a later run of k's
    row (the runs before it end too far left for any)."""
    while p < above_hi and run_end[p] <= run_start[k] - eight:
        p += 1
    q = p
    while q < above_hi and run_start[q] < run_end[k] + eight:
        a = _find(parent, k)
        b = _find(parent, q)
        if a < b:  # the root is a component's first run in scan order
            parent[b] = a
        elif b < a:
            parent[a] = b
        q += 1
    return p


@jit
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]  # path halving
        a = parent[a]
    return a


@jit
def _label(pts, row0, col0, width, eight, runs):
    n_runs = _runs(pts, runs)
    area, centroids, first = _components(runs, n_runs, row0, col0, width, eight)
    return n_runs, area, centroids, first


@jit
def _label_eroded(pts, height, width, kh, kw, eight, raw, runs):
    n_raw = _runs(pts, raw)
    n_runs = _erode_runs(raw, n_raw, kh, kw, height, width, runs)
    area, centroids, first = _components(runs, n_runs, 0, 0, width, eight)
    return n_runs, area, centroids, first


@jit
def _runs(pts, runs):
    """The runs (row, start, end) of the foreground pixels ``pts`` (x, y in row-major order); their number."""
    run_row, run_start, run_end = runs[0], runs[1], runs[2]
    n_runs = 0
    for i in range(pts.shape[0]):
        x = pts[i, 0]
        y = pts[i, 1]
        if n_runs and y == run_row[n_runs - 1] and x == run_end[n_runs - 1]:
            run_end[n_runs - 1] = x + 1  # the run goes on
            continue
        run_row[n_runs] = y
        run_start[n_runs] = x
        run_end[n_runs] = x + 1
        n_runs += 1
    return n_runs


@jit
def _erode_runs(src, n_src, kh, kw, height, width, dst):
    """The runs of the erosion by an all-ones kh x kw kernel, anchored at its centre (row kh // 2, column kw // 2),
    beyond the frame counting as foreground (OpenCV's defaults), of the runs ``src``, into ``dst``; their number.
    A pixel stays where every row of its window holds it in a run shrunk by the kernel's width: each row's runs
    are shrunk (not at the frame's edges), then the window's rows intersected."""
    ay, ax = kh // 2, kw // 2
    lo = np.zeros(height, np.int64)  # each row's runs in src: [lo, hi)
    hi = np.zeros(height, np.int64)
    for k in range(n_src):
        r = src[0, k]
        if hi[r] == 0:
            lo[r] = k
        hi[r] = k + 1
    cur_s, cur_e = np.empty(width + 1, np.int64), np.empty(width + 1, np.int64)  # the window's rows so far
    row_s, row_e = np.empty(width + 1, np.int64), np.empty(width + 1, np.int64)  # the next row's
    res_s, res_e = np.empty(width + 1, np.int64), np.empty(width + 1, np.int64)  # the two intersected
    n = 0
    k = 0
    while k < n_src:
        y = src[0, k]  # only rows with runs can keep pixels: a row is in its own window
        k = hi[y]
        r0, r1 = max(y - ay, 0), min(y - ay + kh, height)
        m = _shrunk(src, lo[r0], hi[r0], ax, kw, width, cur_s, cur_e)
        for r in range(r0 + 1, r1):
            if m == 0:
                break
            t = _shrunk(src, lo[r], hi[r], ax, kw, width, row_s, row_e)
            i = j = out = 0
            while i < m and j < t:  # both sorted and disjoint: two pointers
                s = max(cur_s[i], row_s[j])
                e = min(cur_e[i], row_e[j])
                if s < e:
                    res_s[out] = s
                    res_e[out] = e
                    out += 1
                if cur_e[i] < row_e[j]:
                    i += 1
                else:
                    j += 1
            cur_s, res_s = res_s, cur_s
            cur_e, res_e = res_e, cur_e
            m = out
        for i in range(m):
            dst[0, n] = y
            dst[1, n] = cur_s[i]
            dst[2, n] = cur_e[i]
            n += 1
    return n


@jit
def _shrunk(src, lo, hi, ax, kw, width, out_s, out_e):
    """Row runs src[:, lo:hi] eroded along the row by a kernel kw wide anchored at ax (the frame's edges stay):
    into out_s/out_e; their number."""
    m = 0
    for k in range(lo, hi):
        s = src[1, k] + ax if src[1, k] > 0 else 0
        e = src[2, k] - (kw - 1 - ax) if src[2, k] < width else width
        if s < e:
            out_s[m] = s
            out_e[m] = e
            m += 1
    return m


@jit
def _components(runs, n_runs, row0, col0, width, eight):
    """Each run joined with the runs of the row above that touch it (union-find), the components numbered by
    their first run, and per component: area, centroid (x, y), first pixel (flat index in the frame)."""
    run_row, run_start, run_end, parent, comp = runs[0], runs[1], runs[2], runs[3], runs[4]
    row = -1
    row_lo = 0  # the first run of the current row
    above_hi = 0  # the runs of the row above: [p's start, above_hi), empty when that row has none
    p = 0
    for k in range(n_runs):
        parent[k] = k
        y = run_row[k]
        if y != row:
            p, above_hi = (row_lo, k) if y == row + 1 else (k, k)
            row = y
            row_lo = k
        p = _join_above(k, run_start, run_end, parent, above_hi, eight, p)
    n = 0
    for k in range(n_runs):
        root = _find(parent, k)
        if root == k:
            comp[k] = n
            n += 1
        else:
            comp[k] = comp[root]  # root < k: numbered already
    area = np.zeros(n, np.int64)
    sx = np.zeros(n, np.int64)
    sy = np.zeros(n, np.int64)
    first = np.empty(n, np.int64)
    for k in range(n_runs):
        i = comp[k]
        length = run_end[k] - run_start[k]
        x0 = col0 + run_start[k]
        y = row0 + run_row[k]
        if parent[k] == k:
            first[i] = y * width + x0  # a component's first run starts at its first pixel
        area[i] += length
        sx[i] += length * x0 + length * (length - 1) // 2
        sy[i] += length * y
    centroids = np.empty((n, 2), np.float64)
    for i in range(n):
        # integer sums (exact) divided as numpy divides its float sums of the same integers: the same float64 bits
        centroids[i, 0] = np.float64(sx[i]) / np.float64(area[i])
        centroids[i, 1] = np.float64(sy[i]) / np.float64(area[i])
    return area, centroids, first


@jit
def _emit(runs, n_runs, keep, row0, col0, width, on, out, kept):
    run_row, run_start, run_end, comp = runs[0], runs[1], runs[2], runs[4]
    m = 0
    for k in range(n_runs):
        if keep[comp[k]]:
            base = (row0 + run_row[k]) * width + col0
            for c in range(run_start[k], run_end[k]):
                out[base + c] = on
                kept[m] = base + c
                m += 1
    return m
