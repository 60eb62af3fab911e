"""ascsw-frontier: the grid, Pareto flags, the recommendation, bad input, and one small run end to end."""
import json

import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.evaluation.scoring import EROSION_KERNELS, morphology_only_points
from ascsw.frontier import grid
from ascsw.frontier.run import pareto_flags, recommend


def row(label, latency, test, val, counts=None, band=5.0, inference=None):
    """A frontier row: device pipeline ``latency`` (estimated; ``inference`` of it the TensorRT part, whose band's
    max held-out error is ``band`` %, None: unchecked), validation cable IoU ``val`` or per-sequence counts."""
    error_band = {"points": 0} if band is None else {"points": 10, "max_abs_pct": band, "family": "depthwise"}
    return {"label": label, "device_latency_ms": {"median": latency, "source": "estimated", "error_band": error_band,
                                                  "inference": latency if inference is None else inference},
            "cable_iou": test, "validation": {"cable_iou": val, "sequence_counts": counts}}


def counted(label, latency, counts, **kw):
    """A row whose validation cable IoU is the pooled IoU of its per-sequence (intersection, union) counts."""
    inter, union = sum(c[0] for c in counts), sum(c[1] for c in counts)
    return row(label, latency, 0.0, inter / union, counts=counts, **kw)


def test_pareto_flags_mark_exactly_the_undominated_points():
    rows = [row("a", 5, 0.30, 0.3), row("b", 8, 0.40, 0.4), row("c", 9, 0.35, 0.5), row("d", 12, 0.45, 0.45),
            row("e", 12, 0.45, 0.44), row("f", 4, 0.30, 0.2)]
    # c is slower and less accurate than b; a ties f's accuracy and is slower; d and e tie: neither dominates
    assert pareto_flags(rows, "cable_iou") == [False, True, False, True, True, True]


def test_recommendation_is_the_best_on_validation_within_the_budget():
    rows = [row("fast", 5, 0.30, 0.30), row("mid", 9, 0.38, 0.42), row("slow", 20, 0.50, 0.50)]
    rec = recommend(rows, 10.0)
    assert rec["point"] == "mid" and rec["row"]["device_latency_ms"]["median"] <= 10.0
    assert rec["previous_rule"]["point"] == "mid" and "previous rule" not in rec["note"]
    # a point that is better on test but worse on validation is not chosen: test never decides
    rows.append(row("test-lucky", 8, 0.60, 0.35))
    assert recommend(rows, 10.0)["point"] == "mid"
    none = recommend(rows, 1.0)
    assert none["point"] is None and "no operating point fits 1 ms; the fastest is fast at 5.0 ms" in none["note"]


def test_a_point_must_fit_at_the_upper_edge_of_its_band():
    # 9.8 ms fits 10 ms at the estimate, but not with its band's 20% on its 8 ms of inference (11.4 ms)
    rows = [row("edge", 9.8, 0.5, 0.50, band=20.0, inference=8.0), row("safe", 8.0, 0.4, 0.40, band=20.0,
                                                                            inference=6.0)]
    rec = recommend(rows, 10.0)
    assert rec["point"] == "safe" and rec["fits"] == "at the upper edge of its band"
    assert rec["edge_ms"] == pytest.approx(9.2) and rec["previous_rule"]["point"] == "edge"
    assert "previous rule (highest validation cable IoU whose device pipeline (median) fits the budget) would pick " \
           "edge" in rec["note"]
    # with no point fitting at its upper edge, the best fitting at the estimate is chosen, and marked so
    rec = recommend(rows, 9.0)
    assert rec["point"] == "safe" and rec["fits"] == "only at the estimate" and "no point fits at the upper" in rec["note"]
    # an unchecked band with nothing near it has no upper edge: such a point fits only at its estimate
    rec = recommend([row("unchecked", 5.0, 0.5, 0.5, band=None), row("checked", 9.0, 0.4, 0.4)], 10.0)
    assert rec["point"] == "checked"
    # with nearest bands (its family at another precision, its precision in another family) their widest max
    # stands in for its edge, and the note says the band itself is unchecked
    near = row("near", 9.0, 0.5, 0.5, band=None, inference=5.0)
    near["device_latency_ms"]["error_band"].update(family="depthwise", precision="int8",
                                                   nearest={"depthwise/fp16": 30.0, "dense/int8": 17.0},
                                                   nearest_max_abs_pct=30.0)
    rec = recommend([near, row("checked", 9.5, 0.4, 0.4)], 10.0)
    assert rec["point"] == "checked" and rec["noise"]  # 9 + 5 x 30% = 10.5 ms: over the budget at its edge
    rec = recommend([near, row("checked", 9.5, 0.4, 0.4)], 11.0)
    assert rec["point"] == "near" and rec["edge_kind"] == "nearest" and rec["edge_ms"] == pytest.approx(10.5)
    assert "its own, depthwise family at int8, is unchecked" in rec["note"]


def test_among_points_within_the_validation_noise_the_fastest_is_chosen():
    rng = np.random.default_rng(1)
    base = [[int(i), int(u)] for i, u in zip(rng.integers(200, 400, 12), rng.integers(800, 1200, 12))]
    # "int8": the same sequences, 1% fewer intersections on two of them: within the noise; "small": far worse
    close = [[i - (i // 100 if k < 2 else 0), u] for k, (i, u) in enumerate(base)]
    worse = [[i // 2, u] for i, u in base]
    rows = [counted("fp16", 16.6, base), counted("int8", 13.0, close), counted("small", 9.0, worse)]
    rec = recommend(rows, 30.0)
    assert rec["best_on_validation"] == "fp16" and rec["point"] == "int8"
    assert rec["within_noise"] == ["fp16", "int8"] and rec["noise"]["small"]["interval_95"][1] < 0
    lo, hi = rec["noise"]["int8"]["interval_95"]
    assert lo < 0 <= hi and rec["previous_rule"]["point"] == "fp16"
    assert "would pick fp16" in rec["note"]
    # without per-sequence counts (a report recorded before they were kept) only an exact tie is within the noise
    bare = [row("fp16", 16.6, 0, 0.584), row("int8", 13.0, 0, 0.583)]
    assert recommend(bare, 30.0)["point"] == "fp16"


def test_letterbox_points_only_where_they_differ_from_stretch():
    vs = grid.variants(grid.DEFAULT_SIZES, ["stretch", "letterbox"], (480, 640))
    assert [v.label for v in vs] == ["224x224", "224x224 letterbox", "240x320", "288x384", "352x480", "480x640"]
    assert [v.label for v in grid.variants([(224, 224)], ["letterbox"], (480, 640))] == ["224x224 letterbox"]
    with pytest.raises(AscswError, match="--resize crop"):
        grid.variants([(224, 224)], ["crop"], (480, 640))


def test_bad_sizes_and_precisions_are_named():
    from ascsw.profiles import load_profile
    from ascsw.runtime.sizes import parse_network_size

    assert parse_network_size("240x320") == (240, 320)
    with pytest.raises(AscswError, match=r"multiples of 16 \(the encoder.s output stride\); the nearest are 240x320"):
        parse_network_size("241x322")
    with pytest.raises(AscswError, match="not a size"):
        parse_network_size("big")
    with pytest.raises(AscswError, match="profile tx1 cannot run it"):
        grid.check_precisions(["int8"], load_profile("tx1"))
    assert grid.check_precisions(["fp16", "int8"], load_profile("orin")) == ["fp16", "int8"]


@pytest.fixture(scope="module")
def small_data(tmp_path_factory):
    from ascsw.data.io import write_oblique

    root = tmp_path_factory.mktemp("frontier")
    write_oblique(root / "test", 2, 8, seed=41, width=160, height=120)
    write_oblique(root / "val", 2, 8, seed=42, width=160, height=120)
    return root


def test_bad_input_fails_before_work_and_writes_nothing(tmp_path, small_data, session_checkpoint, capsys):
    from ascsw.cli import frontier as cli

    unlabelled = tmp_path / "frames"
    unlabelled.mkdir()
    for argv, words in (
            (["--input-size", "100x100"], "multiples of 16"),
            (["--profile", "tx1", "--precision", "int8"], "cannot run it"),
            (["--budget-ms", "-3"], "--budget-ms -3.0 is out of range"),
            (["--data", str(tmp_path / "nope")], "does not exist"),
            (["--data", str(unlabelled), "--val-data", str(small_data / "val")], "no labelled sequence"),
            (["--data", str(small_data / "val"), "--val-data", str(small_data / "val")], "the same sequences"),
            (["--profile", "orin-nan0"], "unknown profile")):
        out = tmp_path / "r"
        assert cli.main([str(session_checkpoint), "-o", str(out), "-q"] + argv) == 1
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err, err
        assert not list(tmp_path.glob("r.*")) and not list(tmp_path.glob(".r.*"))


@pytest.mark.slow
def test_a_small_frontier_end_to_end(tmp_path, small_data, session_checkpoint, monkeypatch, capsys):
    """Two sizes, host and orin-nano: consistent figures, exports and masks cached, the choice recorded for export;
    by the IoU objective as before, and by the profiles' robot objective (obstacle metrics beside the IoU)."""
    import shutil

    from ascsw import checkpoint
    from ascsw.cli import frontier as cli

    monkeypatch.setenv("ASCSW_CACHE", str(tmp_path / "cache"))
    ck = tmp_path / "mine.safetensors"
    shutil.copy(session_checkpoint, ck)
    common = [str(ck), "--data", str(small_data / "test"), "--val-data", str(small_data / "val"),
              "--input-size", "48x64", "64x64", "--duration", "0.05", "--workers", "1", "-q", "--frames", "0"]
    assert cli.main(common + ["--profile", "orin", "-o", str(tmp_path / "orin"), "--objective", "iou"]) == 0
    r = json.loads((tmp_path / "orin.json").read_text())
    assert r["objective"]["kind"] == "iou" and r["recommended"]["objective"] == "iou"
    assert {p.suffix for p in tmp_path.glob("orin.*")} == {".md", ".json", ".csv", ".png"}
    rows = r["rows"]
    # 48x64 stretch, 64x64 stretch and letterbox; fp16 and int8; SW off and on
    assert len(rows) == 3 * 2 * 2 and {x["precision"] for x in rows} == {"fp16", "int8"}
    for x in rows:
        assert x["device_latency_ms"]["source"] == "estimated" and x["backend"] == "TensorRT"
        assert 0 <= x["cable_iou"] <= 1 and 0 <= x["validation"]["cable_iou"] <= 1
        assert x["fps"] == pytest.approx(1000 / x["device_latency_ms"]["median"])
        assert (x["sw"] is None) == (x["sw_effect"] is None)
    # latency grows with size at equal precision, policy and SW (the estimate follows the graph's FLOPs)
    for prec in ("fp16", "int8"):
        small = next(x for x in rows if x["input_size"] == [48, 64] and x["precision"] == prec and not x["sw"])
        big = next(x for x in rows if x["input_size"] == [64, 64] and x["resize"] == "stretch" and x["precision"] == prec
                   and not x["sw"])
        assert big["device_latency_ms"]["inference"] > small["device_latency_ms"]["inference"]
    assert [x["pareto"] for x in rows] == pareto_flags(rows, "cable_iou")
    rec = r["recommended"]
    assert rec["point"] is not None and rec["edge_ms"] <= r["budget_ms"]
    best = max(x["validation"]["cable_iou"] for x in rows if x["device_latency_ms"]["median"] <= r["budget_ms"])
    assert rec["best_on_validation"] in rec["within_noise"] and rec["point"] in rec["within_noise"]
    assert next(x for x in rows if x["label"] == rec["best_on_validation"])["validation"]["cable_iou"] == best
    # the counts the noise resamples are the pooled validation IoU's own
    for x in rows:
        counts = x["validation"]["sequence_counts"]
        assert len(counts) == 2
        assert sum(c[0] for c in counts) / sum(c[1] for c in counts) == pytest.approx(x["validation"]["cable_iou"])
    md = (tmp_path / "orin.md").read_text()
    assert "Rule: among the points whose device pipeline fits the budget at the upper edge" in md
    assert "The previous rule (highest validation cable IoU" in md
    # the host run reuses the exports and the masks, and its device is the host, measured
    exports = sorted((tmp_path / "cache" / "frontier" / "exports").iterdir())
    masks = sorted((tmp_path / "cache" / "frontier" / "masks").iterdir())
    # masks and the obstacle truth under them, per export, precision and data set
    assert len(exports) == 3 and len(masks) == 3 * 2 * 2 * 2 and sum(".truth-" in m.name for m in masks) == 12
    # the profile's own objective (robot): this tiny model finds no cable and no phantom, so no SW setting cuts
    # anything: every point goes without SW, said so, and the recommendation is by recall and phantoms
    assert cli.main(common + ["--profile", "orin", "-o", str(tmp_path / "robot")]) == 0
    robot = json.loads((tmp_path / "robot.json").read_text())
    assert robot["objective"]["kind"] == "robot" and robot["recommended"]["objective"] == "robot"
    assert len(robot["rows"]) == 3 * 2 and all(x["sw"] is None and x["sw_kind"] == "off" for x in robot["rows"])
    # the grid's 28 voting settings and the erosion alone on its kernels and the wider ones, each kernel once
    erosions = len(morphology_only_points(list(grid.SW_KERNELS) + list(EROSION_KERNELS)))
    settings = f"{28 + erosions} SW settings (28 voting, {erosions} erosion only)"
    assert erosions == 13
    for x in robot["rows"]:
        assert x["sw_choice"]["note"].startswith(f"SW off: none of the {settings}")
        assert x["obstacles"]["near_in_view"] > 0 and x["obstacles"]["near_recall"] == 0.0
        assert x["validation"]["obstacle_sequence_counts"]["near_recall"]
    assert robot["recommended"]["point"] in robot["recommended"]["within_noise"]
    text = (tmp_path / "robot.md").read_text()
    assert "## What the robot gets, per point" in text and "test recall within 2 m (n)" in text
    assert f"SW off: none of the {settings}" in text
    assert "near_recall" in (tmp_path / "robot.csv").read_text().splitlines()[0]
    assert sorted((tmp_path / "cache" / "frontier" / "masks").iterdir()) == masks  # all from the cache
    assert cli.main(common + ["--profile", "host", "-o", str(tmp_path / "host"), "--record", "--budget-ms", "1000",
                              "--backend", "onnxruntime", "--objective", "iou"]) == 0
    assert sorted((tmp_path / "cache" / "frontier" / "exports").iterdir()) == exports
    assert sorted((tmp_path / "cache" / "frontier" / "masks").iterdir()) == masks
    h = json.loads((tmp_path / "host.json").read_text())
    assert all(x["device_latency_ms"]["source"] == "measured" for x in h["rows"])
    assert {x["precision"] for x in h["rows"]} == {"fp32", "int8"}
    points = checkpoint.operating_points(ck)
    chosen = h["recommended"]["row"]
    # the point's SW as recorded; a point without SW as the identity setting (a bundle without one runs the paper's)
    recorded = {k: points["host"]["sw"][k] for k in ("kernel", "window", "tolerance")}
    assert points["host"]["input_size"] == chosen["input_size"]
    assert recorded == ({k: chosen["sw"][k] for k in recorded} if chosen["sw"] else
                        {"kernel": [1, 1], "window": 1, "tolerance": 0})
    assert "ascsw-frontier" in points["host"]["provenance"]["command"]
    # ascsw-export --profile host now exports that point; --input-size still overrides it
    from ascsw.export.build import plan_export
    from ascsw.export.options import ExportOptions

    plan = plan_export(ExportOptions(checkpoint=str(ck), out=str(tmp_path / "b"), formats=["onnx"], quiet=True))
    assert list(plan.metadata.input_size) == chosen["input_size"] and plan.metadata.resize == chosen["resize"]
    assert plan.metadata.operating_point["command"] == points["host"]["provenance"]["command"]
    plan = plan_export(ExportOptions(checkpoint=str(ck), out=str(tmp_path / "b"), formats=["onnx"], quiet=True,
                                     input_size=(224, 224)))
    assert plan.metadata.input_size == (224, 224) and plan.metadata.operating_point is None
    # recorded by the robot objective: the point goes without SW, and its bundle must run without it (a bundle with
    # no setting would run the paper's)
    assert cli.main(common + ["--profile", "host", "-o", str(tmp_path / "host-robot"), "--record", "--budget-ms",
                              "1000", "--backend", "onnxruntime", "--force"]) == 0
    sw = checkpoint.operating_points(ck)["host"]["sw"]
    assert (sw["kernel"], sw["window"], sw["tolerance"]) == ([1, 1], 1, 0)
    capsys.readouterr()
