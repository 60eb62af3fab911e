"""SW against an independent, literal transcription of SW.md, on generated sequences nobody tuned for."""
import math
import os
from collections import deque
from pathlib import Path

import cv2
import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.runtime import SlidingWindowFilter
from ascsw.runtime.filter import DENSE_PAIRS


class LiteralSW:
    """SW.md step by step, written for clarity rather than speed (pixel coordinates via numpy)."""

    def __init__(self, kernel=(1, 1), window=55, tolerance=10, match_distance=None, morph="erode", connectivity=8):
        self.kernel, self.window, self.K = kernel, window, tolerance
        self.match, self.morph, self.conn = match_distance, morph, connectivity
        self.prev, self.queue, self.next_id = [], deque(), 0

    def update(self, m):
        on = m != 0
        e = on.astype(np.uint8)
        k = np.ones(self.kernel, np.uint8)
        if self.kernel != (1, 1):
            e = {"erode": cv2.erode, "dilate": cv2.dilate}[self.morph](e, k) if self.morph != "close" \
                else cv2.morphologyEx(e, cv2.MORPH_CLOSE, k)
        n, labels = cv2.connectedComponents(e, connectivity=self.conn)
        comps = []
        for lab in range(1, n):
            ys, xs = np.nonzero(labels == lab)
            first = min(zip(ys.tolist(), xs.tolist()))  # row-major scan position
            comps.append({"lab": lab, "area": len(ys), "c": (xs.mean(), ys.mean()), "first": first})
        comps.sort(key=lambda c: (-c["area"], c["first"]))
        limit = self.match if self.match is not None else 0.05 * math.hypot(*m.shape)
        taken = set()
        for c in comps:
            best = None
            for pid, pc in sorted(self.prev):
                if pid in taken:
                    continue
                d = math.sqrt((c["c"][0] - pc[0]) ** 2 + (c["c"][1] - pc[1]) ** 2)
                if best is None or d < best[0]:
                    best = (d, pid)
            if best is not None and best[0] < limit:
                c["id"] = best[1]
                taken.add(best[1])
            else:
                c["id"] = self.next_id
                self.next_id += 1
        self.queue.append({c["id"] for c in comps})
        while len(self.queue) > self.window:
            self.queue.popleft()
        counts = {}
        for s in self.queue:
            for i in s:
                counts[i] = counts.get(i, 0) + 1
        top = max(counts.values()) if counts else 0
        out = np.zeros(m.shape, bool)
        for c in comps:
            if top - self.K <= counts[c["id"]] <= top:
                out |= labels == c["lab"]
        self.prev = [(c["id"], c["c"]) for c in comps]
        if m.dtype == np.bool_:
            return out
        return (out * (255 if m.dtype == np.uint8 else 1)).astype(m.dtype)


def sequence(seed, frames=60, shape=(60, 80)):
    """Drifting blobs and strokes (persistent), plus short-lived flickering specks and splits."""
    rng = np.random.default_rng(seed)
    h, w = shape
    tracks = [(rng.uniform(0, w), rng.uniform(0, h), rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5),
               rng.integers(1, 6)) for _ in range(rng.integers(2, 6))]
    out = []
    for t in range(frames):
        m = np.zeros(shape, np.uint8)
        for x, y, vx, vy, r in tracks:
            cx, cy = int(x + vx * t) % w, int(y + vy * t) % h
            cv2.circle(m, (cx, cy), int(r), 255, -1)
            if rng.random() < 0.8:
                cv2.line(m, (cx, cy), ((cx + 15) % w, (cy + 4) % h), 255, 1)
        for _ in range(rng.integers(0, 6)):  # flicker
            if rng.random() < 0.5:
                y0, x0 = rng.integers(0, h - 3), rng.integers(0, w - 3)
                m[y0:y0 + rng.integers(1, 4), x0:x0 + rng.integers(1, 4)] = 255
        if rng.random() < 0.1:
            m[:] = 0  # an empty frame now and then
        out.append(m)
    return out


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("params", [
    {},
    {"window": 5, "tolerance": 1},
    {"window": 12, "tolerance": 3, "kernel": (2, 2), "morph": "erode"},
    {"window": 8, "tolerance": 2, "kernel": (1, 2), "morph": "dilate", "connectivity": 4},
    {"window": 10, "tolerance": 0, "kernel": (2, 1), "morph": "close", "match_distance": 6.0},
    {"window": 3, "tolerance": 5, "match_distance": 0.5},
])
def test_bit_exact_against_the_literal_spec(seed, params):
    fast, literal = SlidingWindowFilter(**params), LiteralSW(**params)
    for i, m in enumerate(sequence(seed)):
        a, b = fast.update(m), literal.update(m)
        assert a.dtype == m.dtype and a.shape == m.shape
        assert np.array_equal(a, b), f"frame {i} differs"


@pytest.mark.parametrize("morph", ["erode", "dilate", "close"])
@pytest.mark.parametrize("kernel", [(3, 2), (1, 3), (4, 4)])
def test_morphology_on_the_foregrounds_box_is_the_full_frames(morph, kernel):
    """SW morphs and labels only a box around the foreground: blobs on the frame's edges and corners, gaps a
    closing fills across, a single pixel, an empty frame, against the literal spec (which morphs the whole frame)."""
    rng = np.random.default_rng(sum(kernel) + len(morph))
    params = {"window": 3, "tolerance": 1, "kernel": kernel, "morph": morph}
    fast, literal = SlidingWindowFilter(**params), LiteralSW(**params)
    h, w = 30, 40
    for t in range(40):
        m = np.zeros((h, w), np.uint8)
        for _ in range(rng.integers(0, 4)):
            y, x = rng.choice([0, 1, h - 2, h - 1, rng.integers(0, h)]), rng.choice([0, 1, w - 2, w - 1, rng.integers(0, w)])
            m[max(y - rng.integers(0, 4), 0):y + rng.integers(1, 4), max(x - rng.integers(0, 4), 0):x + rng.integers(1, 4)] = 255
        if t % 7 == 3:
            m[10, 5:30:2] = 255  # a dotted line: a closing joins it
        assert np.array_equal(fast.update(m), literal.update(m)), f"frame {t} differs"


def test_bool_masks_and_reset():
    f = SlidingWindowFilter(window=4, tolerance=0)
    frames = [m > 0 for m in sequence(3, frames=10)]
    first = [f.update(m) for m in frames]
    assert first[0].dtype == np.bool_ and np.array_equal(first[0], frames[0])  # first frame keeps all
    f.reset()
    assert np.array_equal(f.update(frames[0]), frames[0])
    with pytest.raises(AscswError, match="reset"):
        f.update(np.zeros((10, 10), bool))
    f.reset()
    f.update(np.zeros((10, 10), bool))


def test_flicker_is_removed_and_persistent_objects_kept():
    f = SlidingWindowFilter(window=10, tolerance=2)
    for t in range(30):
        m = np.zeros((50, 50), np.uint8)
        m[10:14, 5 + t // 10: 30] = 255  # persistent cable, drifting slowly
        if t % 5 == 0:
            m[40:42, 40:42] = 255  # flickers: one frame in five
        out = f.update(m)
    assert out[12, 20] == 255 and out[40, 40] == 0


def test_memory_is_bounded():
    """The state is one number per window frame plus the previous frame's components, however long it runs."""
    f = SlidingWindowFilter(window=7, tolerance=2)
    for m in sequence(9, frames=400):
        f.update(m)
        n = cv2.connectedComponents((m > 0).astype(np.uint8))[0] - 1
        assert len(f._prev_ids) == len(f._prev_ages) == len(f._prev_centroids) == n
    assert len(f._oldest) == 7


def test_bad_parameters():
    with pytest.raises(AscswError, match="morph"):
        SlidingWindowFilter(morph="open")
    with pytest.raises(AscswError, match="connectivity"):
        SlidingWindowFilter(connectivity=6)


def test_match_needs_strictly_less_than_match_distance():
    f = SlidingWindowFilter(window=10, tolerance=1, match_distance=3.0)
    for t in range(6):
        m = np.zeros((40, 60), np.uint8)
        m[5, 5] = 255  # static object: one id, its count grows
        m[30, 10 + 3 * t] = 255  # moves exactly match_distance per frame: a new id every frame
        out = f.update(m)
    assert out[5, 5] == 255 and out[30, 25] == 0


def test_equal_areas_are_visited_in_row_major_scan_order():
    """Two equal components both could inherit the one previous id: the one scanned first does."""
    f = SlidingWindowFilter(window=10, tolerance=1, match_distance=10.0)
    prev = np.zeros((30, 30), np.uint8)
    prev[10:12, 10:12] = 255
    for _ in range(5):
        f.update(prev)
    cur = np.zeros_like(prev)
    cur[6:8, 10:12] = 255  # scanned first, farther (4 px) from the previous centroid
    cur[13:15, 10:12] = 255  # nearer (3 px) but scanned later
    out = f.update(cur)
    assert out[6, 10] == 255 and out[13, 10] == 0


def noisy_sequence(seed, frames, shape, specks, persistent=3):
    """Salt noise (mostly single pixels, some touching) over a few persistent drifting blobs."""
    rng = np.random.default_rng(seed)
    h, w = shape
    out = []
    for t in range(frames):
        m = np.zeros(shape, np.uint8)
        m.ravel()[rng.choice(h * w, specks, replace=False)] = 255
        for b in range(persistent):
            cv2.circle(m, ((7 + 13 * b + t) % w, (5 + 11 * b) % h), 3, 255, -1)
        out.append(m)
    return out


@pytest.mark.parametrize("neighbours", [1, 2, 8])
@pytest.mark.parametrize("params", [
    {"window": 6, "tolerance": 2},
    {"window": 4, "tolerance": 1, "match_distance": 2.5},
    {"window": 9, "tolerance": 3, "match_distance": 40.0, "connectivity": 4},
    {"window": 5, "tolerance": 0, "kernel": (2, 1), "morph": "dilate", "match_distance": 1.0},
])
def test_the_k_d_tree_path_is_bit_exact_against_the_literal_spec(monkeypatch, params, neighbours):
    """Hundreds of components per frame through the k-d tree path (forced on, with short lists so that the
    exhaustive fallback runs too), against the literal transcription."""
    from ascsw.runtime import filter as sw_module

    monkeypatch.setenv("ASCSW_SW_COMPILED", "0")  # the tree even where numba is installed
    monkeypatch.setattr(sw_module, "DENSE_PAIRS", 0)
    monkeypatch.setattr(sw_module, "NEIGHBOURS", neighbours)
    fast, literal = SlidingWindowFilter(**params), LiteralSW(**params)
    for i, m in enumerate(noisy_sequence(neighbours, 8, (40, 50), 300)):
        assert np.array_equal(fast.update(m), literal.update(m)), f"frame {i} differs"


def test_the_k_d_tree_path_is_exercised():
    """The test above must really go through the tree and its exhaustive fallback: count both."""
    from ascsw.runtime import filter as sw_module

    calls = {"tree": 0, "fallback": 0}
    tree, nearest = sw_module.greedy_match, sw_module._Cells.nearest_free

    def counting_tree(*a, **k):
        calls["tree"] += 1
        return tree(*a, **k)

    def counting_fallback(*a, **k):
        calls["fallback"] += 1
        return nearest(*a, **k)

    mp = pytest.MonkeyPatch()
    try:
        mp.setenv("ASCSW_SW_COMPILED", "0")
        mp.setattr(sw_module, "DENSE_PAIRS", 0)
        mp.setattr(sw_module, "NEIGHBOURS", 1)
        mp.setattr(sw_module, "greedy_match", counting_tree)
        mp.setattr(sw_module._Cells, "nearest_free", counting_fallback)
        f = SlidingWindowFilter(window=4, tolerance=1)
        for m in noisy_sequence(1, 3, (40, 50), 300):
            f.update(m)
    finally:
        mp.undo()
    assert calls["tree"] == 2 and calls["fallback"] > 10


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("neighbours", [1, 3, 8])
def test_tree_matching_equals_the_full_scan_with_exact_ties(seed, neighbours):
    """Integer and half-integer centroids make many exactly equal distances: ties must go to the smaller index
    exactly as in the full scan, at every list length, for matches both near and at the limit."""
    from ascsw.runtime.filter import greedy_match, greedy_match_dense

    rng = np.random.default_rng(seed)
    cur = rng.integers(0, 30, (600, 2)) / 2.0
    prev = rng.integers(0, 30, (500, 2)) / 2.0
    order = rng.permutation(len(cur))
    for limit in (0.5, 1.0, 2.5, 100.0):
        a = greedy_match(cur, prev, order, limit, neighbours=neighbours)
        b = greedy_match_dense(cur, prev, order, limit)
        assert np.array_equal(a, b), f"limit {limit}: {np.sum(a != b)} components differ"


def test_noisy_frames_through_the_tree_equal_the_full_scan(monkeypatch):
    """Thousands of components: the tree path gives exactly what the full scan gives (the full scan is the path
    the literal-spec tests cover), frame after frame."""
    from ascsw.runtime import filter as sw_module

    frames = noisy_sequence(7, 4, (120, 160), 2500)
    monkeypatch.setenv("ASCSW_SW_COMPILED", "0")
    fast = SlidingWindowFilter(window=3, tolerance=1)
    fast_out = [fast.update(m) for m in frames]
    monkeypatch.setattr(sw_module, "DENSE_PAIRS", 10 ** 12)
    dense = SlidingWindowFilter(window=3, tolerance=1)
    for i, m in enumerate(frames):
        assert np.array_equal(fast_out[i], dense.update(m)), f"frame {i} differs"
    assert len(fast._prev_ids) > 1000  # the frames really are noisy


@pytest.mark.parametrize("options, words", [
    ({"kernel": (100000, 100000)}, "`kernel` must be .rows, columns., two integers from 1 to 64"),
    ({"kernel": (1, 65)}, "`kernel` must be"),
    ({"window": 10 ** 12}, "`window` must be an integer from 1 to 10000 frames"),
])
def test_settings_that_would_create_unbounded_resources_are_refused(options, words):
    from ascsw.runtime.contract import PAPER_SW

    with pytest.raises(AscswError, match=words):
        SlidingWindowFilter(**options)
    with pytest.raises(AscswError, match=words):  # a CLI override goes through the same rule
        PAPER_SW.replace(**options)
    SlidingWindowFilter(kernel=(64, 64), window=10000)  # the bounds themselves are allowed


def test_a_kernel_larger_than_the_frame_is_refused_not_a_blank_mask():
    f = SlidingWindowFilter(kernel=(3, 40), window=3, tolerance=1)
    with pytest.raises(AscswError, match="kernel 3x40 .* larger than the 20x30 mask"):
        f.update(np.full((20, 30), 255, np.uint8))
    f.update(np.full((40, 40), 255, np.uint8))  # a frame it fits is filtered


def test_over_the_bound_the_largest_components_keep_the_specs_ids_and_the_rest_start_new_ones():
    """max_matched bounds the work a noise burst costs: the first components in the spec's visiting order (the
    largest: a cable) are matched exactly as the spec matches them, the smallest start new ids unmatched."""
    frames = noisy_sequence(11, 6, (60, 80), 400)  # ~400 specks and three drifting blobs a frame
    bounded = SlidingWindowFilter(window=4, tolerance=1, max_matched=3)
    exact = SlidingWindowFilter(window=4, tolerance=1, max_matched=None)
    for m in frames:
        bounded.update(m)
        exact.update(m)
        big = _largest(bounded, m, 3)  # the blobs
        assert np.array_equal(big, _largest(exact, m, 3))
        assert np.array_equal(bounded._prev_ids[big] >= 0, exact._prev_ids[big] >= 0)
        # the blobs' ages (the frames they have held their id) are the spec's: matched through every burst
        assert np.array_equal(bounded._prev_ages[big], exact._prev_ages[big])
        rest = np.setdiff1d(np.arange(len(bounded._prev_ages)), big)
        assert (bounded._prev_ages[rest] == 1).all()  # unmatched: every speck is a new id
    assert bounded.frames_over_bound == len(frames) and exact.frames_over_bound == 0
    assert exact._prev_ages.max() >= 2 and (exact._prev_ages[rest] > 1).any()  # the spec did match specks


def _largest(f, m, k):
    """Where the ``k`` largest components of ``m`` are in the per-component arrays ``f`` just filled (their order
    is the labelling's own: OpenCV's or the compiled one's), found by centroid."""
    _, _, stats, centroids = cv2.connectedComponentsWithStats((m != 0).view(np.uint8), connectivity=8)
    big = centroids[1:][np.argsort(-stats[1:, cv2.CC_STAT_AREA], kind="stable")[:k]]
    where = np.abs(f._prev_centroids[None, :, :] - big[:, None, :]).max(2).argmin(1)
    assert np.allclose(f._prev_centroids[where], big)
    return where


def test_under_the_bound_nothing_changes():
    frames = noisy_sequence(12, 5, (60, 80), 300)
    a, b = SlidingWindowFilter(window=4, tolerance=1), SlidingWindowFilter(window=4, tolerance=1, max_matched=None)
    for i, m in enumerate(frames):
        assert np.array_equal(a.update(m), b.update(m)), f"frame {i} differs"
    assert a.frames_over_bound == 0


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, "10"])
def test_a_bad_bound_is_refused(bad):
    with pytest.raises(AscswError, match="max_matched must be a whole number"):
        SlidingWindowFilter(max_matched=bad)


@pytest.mark.parametrize("compiled", ["1", "0"])
def test_no_frame_imports_a_module(compiled):
    """Whatever SW and the projector import, they import when built: an import at the first noisy frame (scipy's
    k-d tree, ~1 s) stalled a live node, which then dropped a frame. In a fresh process, with and without the
    compiled paths, over frames that take every matching path (none, the dense table, the k-d tree or grid)."""
    import subprocess
    import sys

    script = f"""
import sys
import numpy as np
from ascsw.runtime import SlidingWindowFilter
from ascsw.runtime.projector import DepthProjector
from tests.runtime.test_filter import noisy_sequence

sw, projector = SlidingWindowFilter(), DepthProjector(300.0, 300.0, 80.0, 60.0, voxel_size=0.02)
depth = np.full((120, 160), 1500, np.uint16)
frames = [np.zeros((120, 160), np.uint8)] + noisy_sequence(3, 2, (120, 160), 20) + noisy_sequence(4, 3, (120, 160), 1500)
before = set(sys.modules)
for m in frames:
    projector.project(sw.update(m), depth, sw.kept_pixels)
assert len(sw._prev_ids) * len(sw._prev_ids) > {DENSE_PAIRS}, "the noisy frames did not reach the k-d tree"
print("imported at a frame:", sorted(set(sys.modules) - before))
"""
    env = {**os.environ, "ASCSW_SW_COMPILED": compiled}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env, timeout=300,
                          cwd=Path(__file__).resolve().parents[2])
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().endswith("imported at a frame: []"), done.stdout
