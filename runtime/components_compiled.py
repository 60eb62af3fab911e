"""SW's per-frame labelling compiled with numba (the ``fast-sw`` extra): a mask's connected components, their area,
centroid and first pixel, and the kept components written back: one scan of the box and two compiled passes over
its foreground, where the OpenCV and numpy path (runtime.filter) makes about a dozen passes.

Why by hand: on the default model's masks the cables cross the image, so the box SW labels is nearly the whole
frame (~280,000 pixels) while a few thousand of them are cable. OpenCV's labelling writes a label for every one of
those pixels, and numpy then gathers, counts and sums the cable pixels in separate passes, each with the caches
cold after inference. Here OpenCV's findNonZero lists the foreground pixels in row-major order (one vectorised
scan), and one compiled pass turns them into runs, joins each run with the runs of the row above that it touches
(8- or 4-connected) by union-find, and takes the statistics from the runs. The
components are those OpenCV finds; they are numbered in order of their first pixel, which SW does not depend on
(it orders them by area and first pixel). Sums are exact integers, so the centroids equal numpy's bit for bit
(tests/runtime/test_components_compiled.py checks this against the OpenCV path, and the whole filter against it).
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
    pts = cv2.findNonZero(box)
    pts = pts.reshape(-1, 2) if pts is not None else np.zeros((0, 2), np.int32)  # (N,1,2) in 4.x, (N,2) in 5.x
    n_runs, n, area, sx, sy, first = _label(pts, int(row0), int(col0), int(width), 1 if connectivity == 8 else 0,
                                            runs)
    centroids = np.empty((n, 2), np.float64)
    # integer sums (exact) divided as numpy divides its float sums of the same integers: the same float64 bits
    centroids[:, 0] = sx.astype(np.float64) / area
    centroids[:, 1] = sy.astype(np.float64) / area
    return n_runs, area, centroids, first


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
    run_row, run_start, run_end, parent, comp = runs[0], runs[1], runs[2], runs[3], runs[4]
    n_runs = 0
    row = -1
    row_lo = 0  # the first run of the current row
    above_lo = 0
    above_hi = 0  # the runs of the row above: [above_lo, above_hi), empty when that row has none
    p = 0
    for i in range(pts.shape[0]):  # the foreground pixels in row-major order
        x = pts[i, 0]
        y = pts[i, 1]
        if n_runs and y == row and x == run_end[n_runs - 1]:
            run_end[n_runs - 1] = x + 1  # the run goes on
            continue
        if n_runs:  # the run before ended
            p = _join_above(n_runs - 1, run_start, run_end, parent, above_hi, eight, p)
        if y != row:
            above_lo, above_hi = (row_lo, n_runs) if y == row + 1 else (n_runs, n_runs)
            p = above_lo
            row = y
            row_lo = n_runs
        run_row[n_runs] = y
        run_start[n_runs] = x
        run_end[n_runs] = x + 1
        parent[n_runs] = n_runs
        n_runs += 1
    if n_runs:
        _join_above(n_runs - 1, run_start, run_end, parent, above_hi, eight, p)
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
    return n_runs, n, area, sx, sy, first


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
