"""The frontier's recommendation by the robot objective (ascsw/frontier/recommend.py): recall within 2 m first (a
point that surely loses near cables is never recommended, however good its IoU), then phantoms, then speed; the
same rows recommended differently by the IoU objective; the IoU rule where obstacle metrics are missing."""
import pytest

from ascsw.evaluation.objective import Objective
from ascsw.frontier.recommend import recommend

METRIC = "phantom_cells_per_frame"
SEQ = 12


def point(label, latency, iou, found, cells, in_view=100, frames=50):
    """A frontier row measured on the device (no band to add): validation cable IoU ``iou`` (the same on every
    sequence), and per validation sequence ``found`` of ``in_view`` cables within 2 m detected and ``cells`` phantom
    cells over ``frames`` frames."""
    found = found if isinstance(found, list) else [found] * SEQ
    cells = cells if isinstance(cells, list) else [cells] * SEQ
    recall = sum(found) / (in_view * len(found))
    phantoms = sum(cells) / (frames * len(cells))
    return {"label": label, "device_latency_ms": {"median": latency, "source": "measured"}, "cable_iou": iou,
            "obstacles": {"near_recall": recall, METRIC: phantoms},
            "validation": {"cable_iou": iou, "sequence_counts": [[int(iou * 1000), 1000]] * len(found),
                           "obstacles": {"near_recall": recall, METRIC: phantoms},
                           "obstacle_sequence_counts": {"near_recall": [[f, in_view] for f in found],
                                                        METRIC: [[c, frames] for c in cells]}}}


def rows():
    return [
        # the best IoU, but it misses 3 in 100 near cables on every sequence
        point("big SW", 20.0, 0.60, 97, 1000),
        # every cable, phantoms surely fewer than "big", a little slower than "big"
        point("big erosion", 21.0, 0.55, 100, 1500),
        point("big", 19.0, 0.54, 100, 3000),
        # every cable, as few phantoms as "big erosion" within the noise, faster
        point("small erosion", 9.0, 0.40, 100, [1400, 1600] * 6),
        point("too slow", 45.0, 0.70, 100, 100),
    ]


def test_recall_first_then_phantoms_then_speed():
    rec = recommend(rows(), 30.0, objective=Objective())
    assert rec["objective"] == "robot" and rec["point"] == "small erosion"
    assert rec["best_on_validation"] in ("big erosion", "big", "small erosion")  # every cable: tied at 1.0
    # the point that loses near cables is outside the recall noise, whatever its IoU
    assert rec["recall_noise"]["big SW"]["interval_95"][1] < 0 and not rec["recall_noise"]["big SW"]["within"]
    assert "big SW" not in rec["within_noise"] and "big" not in rec["within_noise"]
    assert rec["fewest_phantoms"] == "small erosion" or rec["phantom_noise"]["small erosion"]["within"]
    assert not rec["phantom_noise"]["big"]["within"]  # twice the phantom cells: surely more
    assert "too slow" not in rec["recall_noise"]  # over the budget: never considered
    assert rec["by_iou"]["point"] == "big SW" and "The IoU rule over the same rows would recommend big SW" in rec["note"]
    assert rec["note"].startswith("small erosion: validation recall within 2 m 1.000")


def test_the_same_rows_by_iou_recommend_the_point_that_loses_cables():
    rec = recommend(rows(), 30.0, objective=Objective(kind="iou"))
    assert rec["objective"] == "iou" and rec["point"] == "big SW"
    assert recommend(rows(), 30.0)["point"] == "big SW"  # no objective: the IoU rule, as before


def test_fewer_phantoms_win_over_speed_when_they_are_surely_fewer():
    r = rows()[:3]  # without "small erosion": "big erosion" has surely fewer phantoms than the faster "big"
    rec = recommend(r, 30.0, objective=Objective())
    assert rec["point"] == "big erosion" and rec["phantom_noise"]["big"]["interval_95"][0] > 0


def test_a_cap_on_phantoms_and_points_without_obstacle_metrics():
    rec = recommend(rows(), 30.0, objective=Objective(max_phantom=15.0))
    assert rec["point"] is None and "keeps phantom_cells_per_frame at most 15" in rec["note"]
    # "maximise recall subject to phantoms <= r": the only point under the cap, though it loses near cables
    assert recommend(rows(), 30.0, objective=Objective(max_phantom=25.0))["point"] == "big SW"
    assert recommend(rows(), 30.0, objective=Objective(max_phantom=35.0))["point"] == "small erosion"
    bare = rows()
    bare[0]["validation"]["obstacles"] = None  # data without depth for one point: the IoU rule, said so
    rec = recommend(bare, 30.0, objective=Objective())
    assert rec["point"] == "big SW" and "recommended by cable IoU instead" in rec["objective_unavailable"]
    assert rec["note"].endswith("recommended by cable IoU instead)")
    none = recommend(rows(), 1.0, objective=Objective())
    assert none["point"] is None and none["note"].startswith("no operating point fits 1 ms")


def test_a_point_recommended_without_sw_is_recorded_as_the_identity_setting():
    import numpy as np

    from ascsw.frontier.run import IDENTITY_SW, operating_point
    from ascsw.runtime.contract import SWSettings
    from ascsw.runtime.filter import SlidingWindowFilter

    r = {**rows()[2], "input_size": [480, 640], "resize": "stretch", "sw": None, "sw_kind": "off",
         "precision": "int8", "backend": "OpenVINO CPU"}
    report = {"recommended": {"row": r, "rule": "x", "budget_ms": 30.0}, "command": "c", "date": "d",
              "data": {"validation": {}, "test": {}}, "objective": {"kind": "robot"}}
    point = operating_point(report, "r.json")
    assert point["sw"] == IDENTITY_SW and point["provenance"]["sw_kind"] == "off"
    # a bundle with that setting runs no SW: every mask comes back as it went in
    f = SlidingWindowFilter(**SWSettings.from_dict(point["sw"], "sw").filter_options())
    rng = np.random.default_rng(0)
    for _ in range(5):
        m = rng.random((30, 40)) > 0.7
        assert np.array_equal(f.update(m), m)


@pytest.mark.parametrize("objective", [Objective(), Objective(kind="iou")])
def test_budget_edges_are_the_same_for_both_objectives(objective):
    rec = recommend(rows(), 20.5, objective=objective)
    assert rec["point"] in {"big SW", "big", "small erosion"} and rec["edge_ms"] <= 20.5
