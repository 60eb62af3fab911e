"""The compiled matcher (numba, the fast-sw extra) against the full scan and the literal spec, bit for bit."""
import warnings

import numpy as np
import pytest

pytest.importorskip("numba")

from ascsw.runtime import SlidingWindowFilter  # noqa: E402
from ascsw.runtime import filter as sw_module  # noqa: E402
from ascsw.runtime.greedy_compiled import greedy_match_compiled, spec_distance  # noqa: E402
from tests.runtime.test_filter import LiteralSW, noisy_sequence, sequence  # noqa: E402


def test_the_distance_is_the_specs_to_the_last_bit():
    """A fused multiply-add or a reordered sum would move some of these by one ulp, and flip ties the spec
    breaks by id."""
    rng = np.random.default_rng(0)
    a = rng.random((20000, 2)) * 640
    b = a + rng.normal(0, 1e-3, a.shape) * rng.choice([1, 1e3, 1e6], a.shape)
    want = sw_module._distances(a, b)
    got = np.array([spec_distance(p[0], p[1], q[0], q[1]) for p, q in zip(a, b)])
    assert np.array_equal(got.view(np.uint64), want.view(np.uint64))


@pytest.mark.parametrize("seed", range(6))
def test_equals_the_full_scan_with_exact_ties_and_points_off_the_grid(seed):
    """Integer and half-integer centroids make many exactly equal distances (ties to the smaller index), limits
    exactly at a distance (strictly less), current points far outside the previous centroids' grid, and
    visiting orders that leave components out."""
    rng = np.random.default_rng(seed)
    for trial in range(40):
        n, m = int(rng.integers(1, 300)), int(rng.integers(1, 300))
        if trial % 2:
            cur, prev = rng.integers(0, 24, (n, 2)) / 2.0, rng.integers(0, 24, (m, 2)) / 2.0
        else:
            scale = rng.uniform(1, 700)
            cur, prev = rng.random((n, 2)) * scale, rng.random((m, 2)) * scale / rng.uniform(1, 50)
        order = rng.permutation(n)[:int(rng.integers(1, n + 1))]
        for limit in (0.5, 1.0, float(np.sqrt(2)), 2.5, 40.0, 1e4):
            b = sw_module.greedy_match_dense(cur, prev, order, limit)
            for dense_pairs in (0, 10 ** 12):  # the grid search, and the compiled scan of every pair
                a = greedy_match_compiled(cur, prev, order, limit, dense_pairs)
                assert np.array_equal(a, b), (f"trial {trial}, limit {limit}, dense_pairs {dense_pairs}: "
                                              f"{np.sum(a != b)} components differ")


@pytest.mark.parametrize("dense_pairs", [0, 10 ** 12])
def test_degenerate_inputs(monkeypatch, dense_pairs):
    from ascsw.runtime import greedy_compiled

    monkeypatch.setattr(greedy_compiled.greedy_match_compiled, "__defaults__", (dense_pairs,))
    one = np.array([[3.0, 4.0]])
    same = np.repeat(one, 50, 0)
    order = np.arange(50)
    assert np.array_equal(greedy_match_compiled(same, one, order, 1.0), [0] + [-1] * 49)
    assert np.array_equal(greedy_match_compiled(same, same, order, 1.0), np.arange(50))  # all at distance 0
    far = np.array([[1e5, -1e5]])
    assert greedy_match_compiled(far, same, np.array([0]), 10.0).tolist() == [-1]
    assert greedy_match_compiled(far, same, np.array([0]), 1e9).tolist() == [0]
    assert greedy_match_compiled(one, np.zeros((0, 2)), np.array([0]), 5.0).tolist() == [-1]


def test_noisy_frames_give_the_same_ids_as_the_tree_and_the_full_scan(monkeypatch):
    """Thousands of components, frame after frame: the filter with the compiled matcher, with the k-d tree and
    with the full scan hand out the same ids (not only the same masks)."""
    frames = noisy_sequence(3, 5, (120, 160), 2500)
    compiled = SlidingWindowFilter(window=3, tolerance=1, max_matched=None)
    assert compiled._compiled is greedy_match_compiled
    monkeypatch.setenv("ASCSW_SW_COMPILED", "0")
    tree = SlidingWindowFilter(window=3, tolerance=1, max_matched=None)
    assert tree._compiled is None
    monkeypatch.setattr(sw_module, "DENSE_PAIRS", 10 ** 12)
    dense = SlidingWindowFilter(window=3, tolerance=1, max_matched=None)
    monkeypatch.setattr(sw_module, "DENSE_PAIRS", 4096)
    for i, m in enumerate(frames):
        a = compiled.update(m)
        b = tree.update(m)
        monkeypatch.setattr(sw_module, "DENSE_PAIRS", 10 ** 12)
        c = dense.update(m)
        monkeypatch.setattr(sw_module, "DENSE_PAIRS", 4096)
        assert np.array_equal(a, b) and np.array_equal(a, c), f"frame {i}: masks differ"
        assert np.array_equal(_ids(compiled), _ids(tree)), f"frame {i}: ids differ from the tree's"
        assert np.array_equal(_ids(compiled), _ids(dense)), f"frame {i}: ids differ from the full scan's"
    assert len(compiled._prev_ids) > 1000


def _ids(f):
    """Each component's (x, y, id, age), by centroid: the per-component arrays are in the labelling's own order,
    OpenCV's without numba and the compiled one's with it."""
    rows = np.column_stack([f._prev_centroids, f._prev_ids, f._prev_ages])
    return rows[np.lexsort(rows.T[::-1])]


@pytest.mark.parametrize("params", [
    {"window": 6, "tolerance": 2},
    {"window": 4, "tolerance": 1, "match_distance": 2.5},
    {"window": 5, "tolerance": 0, "kernel": (2, 1), "morph": "dilate", "match_distance": 1.0},
])
def test_the_compiled_path_is_bit_exact_against_the_literal_spec(monkeypatch, params):
    calls = []
    monkeypatch.setattr(sw_module, "DENSE_PAIRS", 0)
    fast, literal = SlidingWindowFilter(**params), LiteralSW(**params)
    matcher = fast._compiled
    fast._compiled = lambda *a: calls.append(1) or matcher(*a)
    for i, m in enumerate(noisy_sequence(5, 8, (40, 50), 300)):
        assert np.array_equal(fast.update(m), literal.update(m)), f"frame {i} differs"
    assert len(calls) == 7  # every frame after the first went through it


@pytest.mark.parametrize("params", [
    {"window": 5, "tolerance": 1, "kernel": (2, 1)},
    {"window": 8, "tolerance": 2, "match_distance": 6.0, "connectivity": 4},
    {"window": 4, "tolerance": 0, "max_matched": 2},  # the bound: only the two largest are matched
])
def test_small_frames_are_assigned_in_one_compiled_call_bit_exact_against_the_literal_spec(params):
    """The usual frame (tens of components) takes its order, matching and ids from greedy_compiled.assign_small:
    the same masks as the spec's, frame after frame (ids carry from frame to frame, so a wrong id shows later)."""
    calls = []
    for seed in range(3):
        fast, literal = SlidingWindowFilter(**params), LiteralSW(**{k: v for k, v in params.items()
                                                                      if k != "max_matched"})
        assign = fast._assign_small
        fast._assign_small = lambda *a: calls.append(1) or assign(*a)
        for i, m in enumerate(sequence(seed)):
            got = fast.update(m)
            if "max_matched" not in params:
                assert np.array_equal(got, literal.update(m)), f"seed {seed}, frame {i} differs"
    assert len(calls) > 100
    if "max_matched" in params:
        assert fast.frames_over_bound > 0


def test_the_compiled_assignment_gives_the_ids_of_numpys():
    """Ids and ages, not only masks, against the numpy bookkeeping (the compiled assignment turned off), on frames
    with equal areas (ties by first pixel) and components that appear, vanish and split."""
    small = SlidingWindowFilter(window=6, tolerance=2)
    plain = SlidingWindowFilter(window=6, tolerance=2)
    plain._assign_small = None
    assert small._assign_small is not None
    for seed in range(3):
        small.reset(), plain.reset()
        for i, m in enumerate(sequence(seed)):
            assert np.array_equal(small.update(m), plain.update(m)), f"seed {seed}, frame {i}: masks"
            assert np.array_equal(_ids(small), _ids(plain)), f"seed {seed}, frame {i}: ids"
            assert small._next_id == plain._next_id


@pytest.mark.parametrize("dense_pairs", [0, 10 ** 12])
def test_ties_go_to_the_smaller_index(dense_pairs):
    """Two previous centroids at exactly the same distance, listed in both orders: index 0 (the smaller id) both
    times; a larger-index tie rule would give 1. Through the grid search and the scan of every pair."""
    cur = np.array([[0.0, 0.0]])
    prev = np.array([[1.0, 0.0], [-1.0, 0.0]])
    assert greedy_match_compiled(cur, prev, np.array([0]), 5.0, dense_pairs).tolist() == [0]
    assert greedy_match_compiled(cur, prev[::-1].copy(), np.array([0]), 5.0, dense_pairs).tolist() == [0]


def test_it_can_be_turned_off(monkeypatch):
    monkeypatch.setenv("ASCSW_SW_COMPILED", "0")
    assert sw_module.compiled_matcher() is None
    monkeypatch.setenv("ASCSW_SW_COMPILED", "1")
    assert sw_module.compiled_matcher() is greedy_match_compiled


def test_a_numba_that_cannot_load_falls_back_to_the_tree_with_a_warning(monkeypatch):
    """Every compiled path (SW's matcher, small-frame assignment and labelling, the projector's) falls back, with
    one warning each per process, and the results are the plain path's."""
    import sys

    from ascsw.runtime import DepthProjector
    from ascsw.runtime import projector as projector_module

    loaders = (sw_module._load_compiled, sw_module._load_small_frames, sw_module._load_components,
               projector_module._load_projection)
    for module in ("greedy_compiled", "components_compiled", "projection_compiled"):
        monkeypatch.setitem(sys.modules, f"ascsw.runtime.{module}", None)  # import now raises ImportError
    for loader in loaders:
        loader.cache_clear()
    try:
        with pytest.warns(RuntimeWarning, match="ASCSW_SW_COMPILED=0") as caught:
            f = SlidingWindowFilter(window=3, tolerance=1)
            p = DepthProjector(100.0, 100.0, 25.0, 20.0)
        messages = [str(w.message) for w in caught]
        assert len(messages) == 4
        for what in ("SW matcher", "SW assignment", "SW labelling", "projection"):
            assert any(f"the compiled {what} failed to load" in m for m in messages), what
        assert f._compiled is None and f._assign_small is None and f._components is None and p._compiled is None
        with warnings.catch_warnings():
            warnings.simplefilter("error")
            SlidingWindowFilter(window=3, tolerance=1)  # one warning per process, not per filter
            DepthProjector(100.0, 100.0, 25.0, 20.0)
    finally:
        for loader in loaders:
            loader.cache_clear()  # the next test loads the compiled paths again
    m = np.zeros((40, 50), np.uint8)
    m[::2, ::2] = 255
    f.update(m)
    assert np.array_equal(f.update(m), m)  # and it filters, through the tree (500 components, all kept)
    depth = np.full(m.shape, 1000, np.uint16)
    assert len(p.project(m, depth)) > 0


def test_without_a_writable_cache_it_compiles_per_process(monkeypatch):
    """numba refuses cache=True where it finds no writable folder (a read-only install, no NUMBA_CACHE_DIR)."""
    import numba

    from ascsw.runtime.compiled import jit

    def njit(fn=None, cache=False):
        if cache:
            raise RuntimeError("cannot cache function 'f': no locator available for file 'x.py'")
        return lambda *a: "compiled without a cache"

    monkeypatch.setattr(numba, "njit", njit)
    assert jit(lambda: None)() == "compiled without a cache"
