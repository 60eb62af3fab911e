"""The sweep's points: the erosion alone is tried on the grid's kernels and on scoring.EROSION_KERNELS, each once."""
from ascsw.evaluation import sw_sweep
from ascsw.evaluation.scoring import EROSION_KERNELS, MORPHOLOGY_ONLY, votes


def test_the_erosion_alone_is_added_for_the_grids_kernels_and_the_wider_erosions_each_once():
    grid = dict(kernels=((1, 1), (2, 1), (5, 1)), windows=(5,), tolerances=(2,))
    voting = sw_sweep.sweep_points(**grid)
    points = sw_sweep.sweep_points(**grid, morphology_only=True)
    assert points[:len(voting)] == voting and all(votes(p) for p in voting)
    alone = points[len(voting):]
    assert all({k: p[k] for k in MORPHOLOGY_ONLY} == MORPHOLOGY_ONLY and not votes(p) for p in alone)
    kernels = [p["kernel"] for p in alone]
    # (1, 1) with no vote is SW off, never a candidate; (2, 1) is in both lists and tried once
    assert kernels == [(2, 1), (5, 1)] + [k for k in EROSION_KERNELS if k != (2, 1)]
    assert (3, 3) in kernels and len(set(kernels)) == len(kernels)
    # kernels given: the erosion alone on those only (ascsw-eval --sweep-kernels)
    given = sw_sweep.sweep_points(**grid, morphology_only=True, erosion_kernels=((1, 1), (3, 3), (3, 3)))
    assert [p["kernel"] for p in given[len(voting):]] == [(3, 3)]
