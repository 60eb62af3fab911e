"""The frontier's accuracy of a point (ascsw/frontier/score.py): SW re-tuned by the profile's objective over the
obstacle truth of its sequences (the erosion alone a candidate, SW off a choice, a loss of near cables never
chosen), the choice flipping with the objective; the truth cached beside the masks."""
import cv2
import numpy as np
import pytest

from ascsw import evaluation as ev
from ascsw.data.io import find_sequences, read_mask, write_oblique
from ascsw.evaluation import scoring
from ascsw.evaluation.ground_truth import TruthCollector, pack_truths
from ascsw.evaluation.objective import Objective
from ascsw.frontier import score


@pytest.fixture(scope="module")
def sets(tmp_path_factory):
    """Validation and test: two sequences each with cables within 2 m from the first frame (seed 2026's sequences 1
    and 2 at 160x120; sequence 0 has none in view), rendered with depth, poses and instance ids."""
    import shutil

    root = tmp_path_factory.mktemp("score")
    write_oblique(root / "all", 3, 16, seed=2026, width=160, height=120)
    for name, seqs in (("val", ("seq_001", "seq_002")), ("test", ("seq_002", "seq_001"))):
        for s in seqs:
            shutil.copytree(root / "all" / s, root / name / s)
    return root


def threshold(label, ids, distractors, index):
    """Every cable, a pixel thicker below (so a 2x1 erosion leaves every cable pixel), and a door threshold read as
    cable: a static line one pixel high on the floor in front of the robot, in every frame. The erosion removes the
    threshold; no vote can (it never flickers)."""
    cable = cv2.dilate((label > 0).astype(np.uint8), np.ones((2, 1), np.uint8)) > 0
    line = np.zeros_like(cable)
    line[100, 20:60] = True
    return cable | (line & ~cv2.dilate(cable.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool))


def flickering_cable(label, ids, distractors, index):
    """Every cable, but each one that is drawn with instance id 1 only in every other frame (a thin cable the
    network sees now and then), and every flickering shadow while it is drawn: a vote that removes the shadows
    removes that cable too."""
    cable = label > 0
    if index % 2:
        cable &= ids != 1
    return cable | ((distractors > 0) & (distractors < 254))


def scored(path, detector):
    """Packed masks of ``detector`` over the sequences at ``path`` and their obstacle truth, as the frontier keeps
    them."""
    seqs = find_sequences(path)
    frames = iter([detector(read_mask(m), s.instances(i), s.distractors(i), i)
                   for s in seqs for i, (_, m) in enumerate(s.pairs)])
    collector = TruthCollector()
    masks = ev.raw_masks(lambda rgb: next(frames), seqs, observe=collector)
    return masks, collector.finish(len(seqs))


@pytest.fixture
def small_grid(monkeypatch):
    """Two kernels, one window, two tolerances, the erosion alone on the grid's kernel only: the rule is what is
    tested, not the grid's size."""
    monkeypatch.setattr(score, "SW_KERNELS", ((1, 1), (2, 1)))
    monkeypatch.setattr(scoring, "EROSION_KERNELS", ())
    monkeypatch.setattr(score, "SW_WINDOWS", (5,))
    monkeypatch.setattr(score, "SW_TOLERANCES", (1, 2))


def tune(sets, detector, objective):
    (vm, vt), (tm, tt) = scored(sets / "val", detector), scored(sets / "test", detector)
    return score.tune_and_score(vm, tm, 1, objective, vt, tt)


def test_the_erosion_alone_is_chosen_where_only_it_meets_the_robot_objective(sets, small_grid):
    robot = tune(sets, threshold, Objective())
    # the threshold is gone with the erosion alone, every cable kept: chosen, and labelled as what it is
    assert robot["sw"] == {"kernel": [2, 1], "window": 1, "tolerance": 0} and robot["sw_kind"] == "erosion only"
    assert robot["sw_choice"]["note"].startswith("erosion only (2, 1), no vote: recall within 2 m 1.000")
    assert robot["sweep_points"] == 5  # 4 that vote, 1 erosion alone
    off, on = robot["validation_off"]["obstacles"], robot["validation_on"]["obstacles"]
    assert on["near_recall"] == off["near_recall"] == 1.0
    assert off["phantom_cells_per_frame"] > 0 and on["phantom_cells_per_frame"] == 0
    # reported on test beside the IoU, with the effect on every obstacle metric
    effect = robot["test_sw_effect"]
    assert effect["meets_objective"] == {"eligible": True, "reasons": []}
    assert effect["obstacles"]["phantom_cells_per_frame"]["with"] == 0 and "delta_miou" in effect
    # the paper's convention (voting settings only): a vote with the same kernel, which erodes the same way
    strict = tune(sets, threshold, Objective(erosion_only=False))
    assert strict["sw_kind"] == "sw" and strict["sw"]["kernel"] == [2, 1] and strict["sw"]["window"] == 5
    # the paper's measure: the surest mIoU gain among voting settings, never the erosion alone
    iou = tune(sets, threshold, Objective(kind="iou"))
    assert iou["sw_kind"] == "sw" and ev.votes(iou["sw"]) and iou["sw_choice"]["eligible"] is None
    assert iou["sweep_points"] == 4


def test_the_frontier_tries_the_erosion_alone_on_the_wider_kernels_too(sets, small_grid, monkeypatch):
    monkeypatch.setattr(scoring, "EROSION_KERNELS", ((2, 1), (3, 3)))
    robot = tune(sets, threshold, Objective())
    assert robot["sweep_points"] == 6  # 4 that vote, the erosion alone with (2, 1) once and with (3, 3)
    assert robot["sw_kind"] == "erosion only"


def test_a_setting_that_loses_near_cables_is_never_chosen_and_the_point_goes_without_sw(sets, small_grid):
    robot = tune(sets, flickering_cable, Objective())
    assert robot["sw"] is None and robot["sw_kind"] == "off"
    note = robot["sw_choice"]["note"]
    assert note.startswith("SW off: none of the 5 SW settings (4 voting, 1 erosion only) meets the objective") and \
        "lower recall within 2 m" in note
    assert robot["validation_on"] is None and robot["test_on"] is None and robot["test_sw_effect"] is None
    assert robot["test_off"]["obstacles"]["near_recall"] < 1.0  # the flickering cable is missed half the time
    # by IoU, the same masks get SW: removing the shadows is worth more pixels than the thin cable costs
    iou = tune(sets, flickering_cable, Objective(kind="iou"))
    assert iou["sw"] is not None and iou["sw_kind"] == "sw"
    assert iou["test_on"]["obstacles"]["near_recall"] < iou["test_off"]["obstacles"]["near_recall"]


def test_without_obstacle_truth_the_robot_objective_falls_back_to_iou_and_says_so(sets, small_grid):
    (vm, _), (tm, _) = scored(sets / "val", threshold), scored(sets / "test", threshold)
    out = score.tune_and_score(vm, tm, 1, Objective(), None, None)
    assert out["sw_kind"] == "sw" and "surest mIoU gain instead" in out["sw_choice"]["objective_unavailable"]
    assert out["validation_off"]["obstacles"] is None and out["test_on"]["obstacles"] is None


def test_the_truth_is_cached_beside_the_masks_and_gathered_for_masks_cached_before_it(sets, tiny_bundle, tmp_path,
                                                                                     monkeypatch):
    monkeypatch.setenv("ASCSW_CACHE", str(tmp_path / "cache"))
    seqs = score.load_data(str(sets / "val"), 8, "--val-data")
    settings = Objective().obstacles
    calls = []
    real = ev.raw_masks

    def counting(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(ev, "raw_masks", counting)
    masks, truths, notes = score.masks_and_truth(tiny_bundle, "fp32", seqs, "k", 1, None, "onnxruntime", settings)
    assert len(calls) == 1 and len(truths) == 2 and all(t is not None and len(t.frames) == 8 for t in truths)
    cached = sorted(p.name for p in (tmp_path / "cache" / "frontier" / "masks").iterdir())
    assert len(cached) == 2 and any(".truth-" in n for n in cached)
    again = score.masks_and_truth(tiny_bundle, "fp32", seqs, "k", 1, None, "onnxruntime", settings)
    assert len(calls) == 1  # neither segmented nor read again
    same(truths, again[1])
    # masks cached before the truth was: the truth is gathered from the data, not by segmenting again
    for p in (tmp_path / "cache" / "frontier" / "masks").glob("*.truth-*"):
        p.unlink()
    gathered = score.masks_and_truth(tiny_bundle, "fp32", seqs, "k", 1, None, "onnxruntime", settings)
    assert len(calls) == 1
    same(truths, gathered[1])
    # a damaged truth file is made again
    (damaged,) = (tmp_path / "cache" / "frontier" / "masks").glob("*.truth-*")
    damaged.write_bytes(b"not a zip")
    same(truths, score.masks_and_truth(tiny_bundle, "fp32", seqs, "k", 1, None, "onnxruntime", settings)[1])


def same(a, b):
    pa, pb = pack_truths(a, []), pack_truths(b, [])
    assert sorted(pa) == sorted(pb)
    for k in pa:
        assert np.array_equal(pa[k], pb[k]), k
