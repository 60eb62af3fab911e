"""SW's compiled labelling (numba, the fast-sw extra) against OpenCV's labelling and numpy's sums, bit for bit."""
import cv2
import numpy as np
import pytest

pytest.importorskip("numba")

from ascsw.runtime import SlidingWindowFilter  # noqa: E402
from ascsw.runtime.components_compiled import RUN_DTYPE, emit_kept, label_eroded, label_runs, run_capacity  # noqa: E402
from tests.runtime.test_filter import LiteralSW, noisy_sequence  # noqa: E402


def opencv_components(box, row0, col0, width, connectivity):
    """Per component, by first pixel: (first pixel, area, centroid x, centroid y), as runtime.filter's OpenCV path
    computes them (float64 sums of the coordinates over the pixels in scan order)."""
    n, labels = cv2.connectedComponents(box, connectivity=connectivity, ltype=cv2.CV_32S)
    ys, xs = np.nonzero(box)
    lab = labels[ys, xs] - 1
    xs, ys = xs + col0, ys + row0
    area = np.bincount(lab, minlength=n - 1)
    first = np.full(n - 1, np.iinfo(np.int64).max)
    np.minimum.at(first, lab, ys.astype(np.int64) * width + xs)
    cx = np.bincount(lab, weights=xs, minlength=n - 1) / area
    cy = np.bincount(lab, weights=ys, minlength=n - 1) / area
    order = np.argsort(first)
    return first[order], area[order], cx[order], cy[order]


def masks(seed):
    """Shapes where run joining goes wrong first: diagonal steps (8- but not 4-connected), U shapes and spirals
    whose arms join rows later, runs spanning many runs above, single pixels at the edges, full rows."""
    rng = np.random.default_rng(seed)
    yield (rng.random((37, 53)) < 0.45).astype(np.uint8)
    yield (rng.random((60, 80)) < 0.05).astype(np.uint8) * 255
    yield np.eye(20, dtype=np.uint8)[:, ::-1].copy()
    u = np.zeros((12, 15), np.uint8)
    u[2:10, 2] = u[2:10, 12] = u[9, 2:13] = 1  # the arms meet only at the bottom row
    yield u
    comb = np.zeros((6, 21), np.uint8)
    comb[0:4, ::2] = 1
    comb[5, :] = 1
    comb[4, 10] = 1  # one tooth reaches the bar: all joined; the others not
    yield comb
    spiral = np.zeros((21, 21), np.uint8)
    for k in range(0, 10, 2):
        spiral[k, k:21 - k] = spiral[k:21 - k, 20 - k] = spiral[20 - k, k:21 - k] = spiral[k + 2:21 - k, k] = 1
    yield spiral
    edges = np.zeros((9, 9), np.uint8)
    edges[0, 0] = edges[0, 8] = edges[8, 0] = edges[8, 8] = edges[4, :] = 1
    yield edges
    yield np.ones((7, 9), np.uint8)
    yield np.zeros((5, 5), np.uint8)


@pytest.mark.parametrize("connectivity", [4, 8])
@pytest.mark.parametrize("seed", range(3))
def test_the_components_are_opencvs_with_numpys_statistics_bit_for_bit(seed, connectivity):
    for i, m in enumerate(masks(seed)):
        for row0, col0, width in ((0, 0, m.shape[1]), (5, 7, m.shape[1] + 20)):  # the box at a frame's corner
            runs = np.empty((5, run_capacity(m.shape)), RUN_DTYPE)
            n_runs, area, centroids, first = label_runs(m, row0, col0, width, connectivity, runs)
            want_first, want_area, cx, cy = opencv_components(m, row0, col0, width, connectivity)
            assert np.array_equal(first, want_first), f"mask {i}: the components differ"
            assert np.array_equal(area, want_area) and area.dtype == want_area.dtype, f"mask {i}: areas"
            assert np.array_equal(centroids[:, 0], cx) and np.array_equal(centroids[:, 1], cy), f"mask {i}"
            keep = np.arange(len(area)) % 2 == 0
            out = np.zeros((row0 + m.shape[0]) * width, np.uint8)
            kept = emit_kept(runs, n_runs, keep, row0, col0, width, 7, out, int(area.sum()))
            n, labels = cv2.connectedComponents(m, connectivity=connectivity, ltype=cv2.CV_32S)
            # OpenCV's label of each kept component, through its first pixel
            wanted = np.zeros(m.shape, bool)
            for f in first[keep]:
                y, x = divmod(int(f), width)
                wanted |= labels == labels[y - row0, x - col0]
            ys, xs = np.nonzero(wanted)
            assert np.array_equal(kept, (ys + row0) * width + xs + col0), f"mask {i}: kept pixels"
            assert np.array_equal(np.flatnonzero(out), kept) and set(out[kept].tolist()) <= {7}


@pytest.mark.parametrize("kernel", [(1, 1), (2, 1), (1, 2), (2, 2), (3, 2), (2, 5), (4, 4), (7, 3)])
@pytest.mark.parametrize("seed", range(2))
def test_erosion_on_the_runs_is_opencvs_erosion_then_labelled(seed, kernel):
    """label_eroded (erosion as runs, no morphed frame) against cv2.erode of the whole frame then label_runs: the
    same components, statistics and kept pixels, on the shapes above, on masks touching every edge and corner (where
    OpenCV's border counts as foreground), and on a mask of grey levels (erosion is of nonzero)."""
    rng = np.random.default_rng(seed)
    edged = (rng.random((30, 41)) < 0.7).astype(np.uint8)
    edged[0, :] = edged[-1, :] = edged[:, 0] = edged[:, -1] = 1
    grey = (rng.integers(0, 4, (25, 33)) * 60).astype(np.uint8)
    for i, m in enumerate([*masks(seed), edged, grey, (rng.random((50, 70)) < 0.9).astype(np.uint8)]):
        if kernel[0] > m.shape[0] or kernel[1] > m.shape[1]:
            continue
        eroded = cv2.erode(m, np.ones(kernel, np.uint8))
        for connectivity in (4, 8):
            want_runs = np.empty((5, run_capacity(m.shape)), RUN_DTYPE)
            want = label_runs(eroded, 0, 0, m.shape[1], connectivity, want_runs)
            runs = np.empty((5, run_capacity(m.shape)), RUN_DTYPE)
            got = label_eroded(m, kernel, connectivity, runs, np.empty((3, run_capacity(m.shape)), RUN_DTYPE))
            assert got[0] == want[0], f"mask {i}: the runs differ"
            assert np.array_equal(runs[:3, :got[0]], want_runs[:3, :want[0]]), f"mask {i}: the runs differ"
            for g, w, what in zip(got[1:], want[1:], ("areas", "centroids", "first pixels")):
                assert np.array_equal(g, w), f"mask {i}, kernel {kernel}: {what}"


def test_an_erosion_anchored_off_centre_is_caught():
    """The check above fails on a real mismatch: OpenCV anchors a 2-row kernel on its second row, so a lone pair of
    rows keeps its lower row; the same labelling against the erosion anchored on the first row (the upper row kept)
    disagrees."""
    m = np.zeros((6, 5), np.uint8)
    m[2:4, 1:4] = 1
    runs = np.empty((5, run_capacity(m.shape)), RUN_DTYPE)
    first = label_eroded(m, (2, 1), 8, runs, np.empty_like(runs))[3]
    assert first.tolist() == [3 * 5 + 1]
    shifted = cv2.erode(m, np.ones((2, 1), np.uint8), anchor=(0, 0))
    assert label_runs(shifted, 0, 0, 5, 8, np.empty_like(runs))[3].tolist() != first.tolist()


def test_a_wrongly_joined_diagonal_is_caught():
    """The check above fails on a real mismatch: two pixels touching only at a corner are one component 8-connected
    and two 4-connected; labelling them with the other connectivity must disagree with OpenCV."""
    m = np.array([[1, 0], [0, 1]], np.uint8)
    runs = np.empty((5, run_capacity(m.shape)), RUN_DTYPE)
    assert len(label_runs(m, 0, 0, 2, 8, runs)[1]) == 1
    assert len(label_runs(m, 0, 0, 2, 4, runs)[1]) == 2
    assert len(opencv_components(m, 0, 0, 2, 4)[0]) != len(label_runs(m, 0, 0, 2, 8, runs)[1])


@pytest.mark.parametrize("params", [
    {"window": 6, "tolerance": 2},
    {"window": 4, "tolerance": 1, "connectivity": 4, "match_distance": 2.5},
    {"window": 5, "tolerance": 0, "kernel": (2, 1), "morph": "dilate", "match_distance": 1.0},
    {"window": 5, "tolerance": 1, "kernel": (2, 3), "morph": "close"},
])
def test_the_filter_through_the_compiled_labelling_is_the_literal_spec(params):
    fast, literal = SlidingWindowFilter(**params), LiteralSW(**params)
    assert fast._components is not None
    for i, m in enumerate(noisy_sequence(9, 8, (40, 50), 300)):
        out = fast.update(m)
        assert np.array_equal(out, literal.update(m)), f"frame {i} differs"
        assert np.array_equal(fast.kept_pixels, np.flatnonzero(out)), f"frame {i}: kept_pixels"


def test_with_and_without_it_the_filter_gives_the_same_masks_ids_and_pixels(monkeypatch):
    frames = noisy_sequence(4, 6, (120, 160), 2500)
    compiled = SlidingWindowFilter(window=3, tolerance=1, kernel=(2, 1))
    monkeypatch.setenv("ASCSW_SW_COMPILED", "0")
    plain = SlidingWindowFilter(window=3, tolerance=1, kernel=(2, 1))
    assert compiled._components is not None and plain._components is None
    assert compiled._erode_on_runs  # erosion on the foreground's runs, against OpenCV's erosion of the box
    for i, m in enumerate(frames + [np.zeros_like(frames[0])] + frames[:2]):
        a, b = compiled.update(m), plain.update(m)
        assert np.array_equal(a, b) and np.array_equal(compiled.kept_pixels, plain.kept_pixels), f"frame {i}"
        by_a, by_b = np.lexsort(compiled._prev_centroids.T), np.lexsort(plain._prev_centroids.T)
        assert np.array_equal(compiled._prev_ids[by_a], plain._prev_ids[by_b]), f"frame {i}: ids"
