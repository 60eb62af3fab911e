"""The projector's compiled per-pixel work (numba, the fast-sw extra) against numpy's, bit for bit."""
import numpy as np
import pytest

pytest.importorskip("numba")

from ascsw.runtime import DepthProjector  # noqa: E402
from ascsw.runtime.projection_compiled import voxel_centroids_compiled  # noqa: E402
from ascsw.runtime.projector import voxel_centroids  # noqa: E402


def depth_image(rng, shape, dtype, near):
    if dtype == np.uint16:
        d = rng.integers(0, 12000, shape).astype(np.uint16)
        d.ravel()[:40] = 700  # exactly a bound, in mm
        return d
    d = rng.uniform(0, 12, shape).astype(dtype)
    d.ravel()[:20] = np.nan
    d.ravel()[20:40] = np.float32(near)  # a bound as the float32 numpy compares it in
    return d


@pytest.mark.parametrize("seed", range(4))
def test_the_points_are_numpys_for_every_depth_type_and_option(seed, monkeypatch):
    """Bounds whose float32 lies below them (0.7, 9.9) catch a comparison made in float64 instead of numpy's
    float32; an extrinsic, a constant z and the voxel grid on and off."""
    rng = np.random.default_rng(seed)
    for trial in range(12):
        h, w = int(rng.integers(20, 90)), int(rng.integers(20, 120))
        options = dict(fx=float(rng.uniform(50, 600)), fy=float(rng.uniform(50, 600)), cx=w / 2, cy=h / 2,
                       voxel_size=[0.0, 0.01, 0.05][trial % 3], z_range=[(0.7, 9.9), (0.1, 4.0)][trial % 2])
        if trial % 4 == 1:
            options.update(height=0.3, pitch_deg=20.0)
        if trial % 4 == 3:
            options.update(height=0.3, pitch_deg=10.0, constant_z=0.05)
        compiled = DepthProjector(**options)
        monkeypatch.setenv("ASCSW_SW_COMPILED", "0")
        plain = DepthProjector(**options)
        monkeypatch.delenv("ASCSW_SW_COMPILED")
        assert compiled._compiled is not None and plain._compiled is None
        mask = (rng.random((h, w)) < 0.4).astype(np.uint8)
        for dtype in (np.uint16, np.float32, np.float64):
            depth = depth_image(rng, (h, w), dtype, options["z_range"][0])
            a, b = compiled.project(mask, depth), plain.project(mask, depth)
            assert a.dtype == np.float32 and a.shape == b.shape and np.array_equal(a, b), (trial, dtype)
            pixels = np.flatnonzero(mask)
            assert np.array_equal(compiled.project(mask, depth, pixels=pixels), b), (trial, dtype)
            assert len(b)  # not vacuous
            # pixels in any order, rows revisited and skipped: the row is divided out only where it changes
            shuffled = rng.permutation(pixels)
            a, b = compiled.project(mask, depth, pixels=shuffled), plain.project(mask, depth, pixels=shuffled)
            assert np.array_equal(a, b) and len(a), (trial, dtype)


def test_voxels_are_numpys_bit_for_bit():
    rng = np.random.default_rng(5)
    for trial in range(100):
        n = int(rng.integers(1, 3000))
        pts = (rng.normal(size=(n, 3)) * rng.uniform(0.01, 3)).astype(np.float32) + rng.uniform(-5, 5, 3).astype(np.float32)
        pts[: n // 3] = pts[0]  # many points in one voxel: their sum's order matters
        size = [0.005, 0.02, 0.5][trial % 3]
        for planar in (False, True):
            a, b = voxel_centroids_compiled(pts, size, planar), voxel_centroids(pts, size, planar)
            assert a.dtype == np.float32 and np.array_equal(a, b), (trial, planar)


def test_keys_that_wrap_past_int64_still_group_as_numpys():
    """Cell spans multiplying to 2**64 wrap the voxel key, as numpy's int64 arithmetic does: the first point's key is
    -1 here, which a "no key yet" sentinel of -1 would take for a voxel already seen, losing the point."""
    pts = np.array([[65535, 2 ** 23 - 1, 2 ** 23 - 1], [0, -2 ** 23, -2 ** 23]], np.float32)
    want = voxel_centroids(pts, 1.0)
    assert len(want) == 2 and np.array_equal(voxel_centroids_compiled(pts, 1.0), want)


def test_a_comparison_in_float64_would_be_caught():
    """numpy compares a float32 depth with the Python float bound in float32: 0.7 m as float32 is kept by
    numpy at z_range (0.7, ...); in float64 it would be dropped. The compiled path must keep it too."""
    z = np.float32(0.7)
    assert float(z) < 0.7 and (np.array([z]) >= 0.7)[0]
    depth = np.full((4, 4), z, np.float32)
    mask = np.ones((4, 4), np.uint8)
    p = DepthProjector(100.0, 100.0, 2.0, 2.0, voxel_size=0.0, z_range=(0.7, 5.0))
    assert p._compiled is not None and len(p.project(mask, depth)) == 16
