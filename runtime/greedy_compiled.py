"""Algorithm 2 (greedy by area, nearest free previous centroid) compiled with numba, for frames with thousands of
components: the spec's exact result in milliseconds where the numpy path (runtime.filter.greedy_match) takes
~100 ms at 10,000 components. Optional (``pip install ascsw[fast-sw]``); the filter gives the same ids either way.
Its price: numba's LLVM adds ~130 MB of resident memory to the process, and ~0.7 s at the first filter's
construction in a process (~1.7 s the first time ever, before numba's cache holds it).

Why compiled: the matching is sequential by nature, each component's choice depending on every earlier one's (a
lexicographically-first greedy matching), so numpy cannot do it in bulk, and per component a numpy call costs
more than the search itself. Compiled, each component searches a uniform grid of the previous centroids ring by
ring outward from its own cell, over the centroids still free, and stops once every ring left is provably
farther than the best found (or than the match distance). Distances use the spec's float64 arithmetic
(sqrt(dx*dx + dy*dy), numba without fast-math, so nothing is fused or reordered) and ties go to the smaller index:
the result equals runtime.filter.greedy_match_dense's, checked in tests/runtime/test_greedy_compiled.py.
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np

from ascsw.runtime.compiled import jit
from ascsw.runtime.filter import grid_cells

# Up to this many (visited x previous) pairs a plain scan of all of them beats building the grid (runtime.filter's
# DENSE_PAIRS is the same size for the numpy paths, where the choice is against the k-d tree): the usual frame,
# tens of components, is matched in microseconds (numpy's full table takes ~0.25 ms there with the caches cold).
PLAIN_SCAN_PAIRS = 4096
# At most this many grid cells a side: the grid's memory stays bounded whatever the centroids' spread.
MAX_CELLS_PER_SIDE = 1024
# The cell side is at least limit / MAX_RINGS: a search reaches the match distance within MAX_RINGS + 2 rings.
MAX_RINGS = 64


def greedy_match_compiled(cur: np.ndarray, prev: np.ndarray, order: np.ndarray, limit: float,
                          dense_pairs: int = PLAIN_SCAN_PAIRS) -> np.ndarray:
    """The same result as runtime.filter.greedy_match_dense: for each component in ``order``, the nearest free
    previous centroid (ties: the smaller index), taken when strictly closer than ``limit``; -1 for none. Only the
    components in ``order`` are visited; the others stay -1. Up to ``dense_pairs`` (visited x previous) pairs, by
    a plain scan of every pair; beyond, by the grid search."""
    cur = np.ascontiguousarray(cur, np.float64)
    prev = np.ascontiguousarray(prev, np.float64)
    order = np.ascontiguousarray(order, np.int64)
    match = np.full(len(cur), -1, np.int64)
    if len(prev) == 0 or len(order) == 0:
        return match
    if len(order) * len(prev) <= dense_pairs:
        _match_dense(cur, prev, order, float(limit), match)
        return match
    span = prev.max(0) - prev.min(0)
    # About two centroids a cell; never so fine that the match distance spans more than MAX_RINGS cells, nor so
    # fine that a side has more than MAX_CELLS_PER_SIDE cells.
    size = max(math.sqrt(float((span[0] + 1.0) * (span[1] + 1.0)) * 2.0 / len(prev)),
               float(limit) / MAX_RINGS, float(span.max()) / (MAX_CELLS_PER_SIDE - 1), 1e-6)
    lo, nx, ny, key, members, starts = grid_cells(prev, size)
    members, starts = members.astype(np.int64, copy=False), starts.astype(np.int64, copy=False)
    _match(cur, prev, order, float(limit), size, float(lo[0]), float(lo[1]), nx, ny, key, members, starts, match)
    return match


def assign_small(area: np.ndarray, first: np.ndarray, centroids: np.ndarray, prev_ids: np.ndarray,
                 prev_ages: np.ndarray, prev_centroids: np.ndarray, next_id: int, limit: float,
                 visits: int) -> Tuple[np.ndarray, np.ndarray, int]:
    """runtime.filter.SlidingWindowFilter._assign in one compiled call, for the usual frame, whose visited
    components times previous ones are at most PLAIN_SCAN_PAIRS (the caller checks): the components visited by
    decreasing area (ties by first pixel), the first ``visits`` of them matched by the plain scan, ids and ages
    inherited or handed out in visiting order. Returns (ids, ages, the next free id). The same as the numpy
    bookkeeping around the matcher, which costs ~0.2 ms a frame with the caches cold in some twenty numpy calls."""
    return _assign_small(area, first, centroids, prev_ids, prev_ages, np.ascontiguousarray(prev_centroids, np.float64),
                         int(next_id), float(limit), int(visits))


def warm_up() -> None:
    """Compile (or load from numba's cache) now: the first call otherwise pays it (runtime.filter calls this once
    per process)."""
    for dense_pairs in (0, PLAIN_SCAN_PAIRS):
        greedy_match_compiled(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros(1, np.int64), 1.0, dense_pairs)
    one = np.ones(1, np.int64)
    assign_small(one, one, np.zeros((1, 2)), one, one, np.zeros((1, 2)), 2, 1.0, 1)


@jit
def _assign_small(area, first, centroids, prev_ids, prev_ages, prev_centroids, next_id, limit, visits):
    n = area.shape[0]
    by_first = np.argsort(first)  # first pixels are distinct: any sort gives the scan order
    order = by_first[np.argsort(-area[by_first], kind="mergesort")]  # stable: equal areas stay in scan order
    by_id = np.argsort(prev_ids)  # ids are distinct: index ties are then id ties, as the spec breaks them
    m = prev_ids.shape[0]
    prev = np.empty((m, 2), np.float64)
    for j in range(m):
        prev[j, 0] = prev_centroids[by_id[j], 0]
        prev[j, 1] = prev_centroids[by_id[j], 1]
    match = np.full(n, -1, np.int64)
    if m:
        _match_dense(centroids, prev, order[:visits], limit, match)
    ids = np.empty(n, np.int64)
    ages = np.ones(n, np.int64)
    for t in range(n):
        c = order[t]
        if match[c] >= 0:
            j = by_id[match[c]]
            ids[c] = prev_ids[j]
            ages[c] = prev_ages[j] + 1
        else:  # new ids in visiting order, as the spec hands them out
            ids[c] = next_id
            next_id += 1
    return ids, ages, next_id


@jit
def spec_distance(ax: float, ay: float, bx: float, by: float) -> float:
    """runtime.filter._distances for one pair, with its arithmetic (dx, dy as current minus previous)."""
    dx = ax - bx
    dy = ay - by
    return math.sqrt(dx * dx + dy * dy)


@jit
def _match_dense(cur, prev, order, limit, match):
    taken = np.zeros(prev.shape[0], np.bool_)
    for t in range(order.shape[0]):
        c = order[t]
        best = math.inf
        best_j = -1
        for j in range(prev.shape[0]):
            if not taken[j]:
                d = spec_distance(cur[c, 0], cur[c, 1], prev[j, 0], prev[j, 1])
                if d < best:  # strictly: of equal distances the first, the smaller index
                    best = d
                    best_j = j
        if best_j >= 0 and best < limit:
            taken[best_j] = True
            match[c] = best_j


@jit
def _match(cur, prev, order, limit, size, lo_x, lo_y, nx, ny, key, members, starts, match):
    taken = np.zeros(prev.shape[0], np.bool_)
    free = starts[1:] - starts[:-1]  # free centroids per cell: empty cells are skipped without a look inside
    for t in range(order.shape[0]):
        c = order[t]
        x = cur[c, 0]
        y = cur[c, 1]
        # The point's cell, clamped into the grid: a cell r rings out is then at least (r - 1) cells away from
        # the point in x or y (more when the point lies outside the grid).
        cx = min(max(int(math.floor((x - lo_x) / size)), 0), nx - 1)
        cy = min(max(int(math.floor((y - lo_y) / size)), 0), ny - 1)
        last = max(cx, nx - 1 - cx, cy, ny - 1 - cy)
        best = math.inf
        best_j = -1
        for r in range(last + 1):
            # Geometry bounds ring r's distance below by (r - 1) cells; one cell less is slack for the rounding of
            # the cell coordinates (a search that goes one ring too far costs little, one that stops short is wrong).
            reach = (r - 2) * size
            if reach >= limit or reach > best:
                break
            for gy in range(max(cy - r, 0), min(cy + r, ny - 1) + 1):
                edge_row = gy == cy - r or gy == cy + r
                gx = max(cx - r, 0)
                gx_end = min(cx + r, nx - 1)
                while gx <= gx_end:
                    if edge_row or gx == cx - r or gx == cx + r:
                        k = gy * nx + gx
                        if free[k] > 0:
                            for s in range(starts[k], starts[k + 1]):
                                j = members[s]
                                if not taken[j]:
                                    d = spec_distance(x, y, prev[j, 0], prev[j, 1])
                                    if d < best or (d == best and j < best_j):
                                        best = d
                                        best_j = j
                        gx += 1
                    else:
                        gx = cx + r  # inside the ring's rows only its two edge cells belong to it
                        if gx > gx_end:
                            break
        if best_j >= 0 and best < limit:
            taken[best_j] = True
            free[key[best_j]] -= 1
            match[c] = best_j
