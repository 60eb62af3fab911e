import json

import numpy as np
import pytest

from ascsw import evaluation as ev
from ascsw.cli import eval as eval_cli
from ascsw.evaluation import report as eval_report
from ascsw.evaluation import sw_sweep as _sweep_module
from ascsw.data.io import write_oblique
from ascsw.errors import AscswError


def test_counts_match_a_direct_computation():
    rng = np.random.default_rng(0)
    c = ev.Counts()
    preds, gts = [], []
    for _ in range(5):
        p, g = rng.random((20, 30)) < 0.2, rng.random((20, 30)) < 0.1
        c.add(p, g)
        preds.append(p)
        gts.append(g)
    P, G = np.stack(preds), np.stack(gts)
    s = c.scores()
    cable = (P & G).sum() / (P | G).sum()
    bg = (~P & ~G).sum() / (~P | ~G).sum()
    assert s["cable_iou"] == pytest.approx(cable) and s["miou"] == pytest.approx((cable + bg) / 2)
    assert s["mean_frame_cable_iou"] == pytest.approx(np.mean([(p & g).sum() / (p | g).sum() for p, g in zip(P, G)]))


def test_packing_round_trips():
    m = np.random.default_rng(1).random((7, 13)) < 0.5
    assert np.array_equal(ev.unpack(np.packbits(m), m.shape), m)


def test_eval_json_has_rows_with_and_without_sw(tiny_bundle, tmp_path, capsys, monkeypatch):
    data = tmp_path / "seqs"
    write_oblique(data, 2, 5, seed=4, width=160, height=120)
    assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(data), "--format", "json", "-q"]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {(r["model"], r["sw"]): r for r in report["rows"]}
    assert set(rows) == {("ascnet", False), ("ascnet", True)}
    for r in rows.values():
        assert 0 <= r["cable_iou"] <= 1 and 0 <= r["miou"] <= 1 and r["frames"] == 10
        assert len(r["per_sequence"]) == 2
    (effect,) = report["sw_effect"]
    assert effect["sequences"] == 2
    assert effect["delta_miou"] == pytest.approx(rows["ascnet", True]["miou"] - rows["ascnet", False]["miou"])
    # the morphology-alone share equals SW run with the same kernel and a one-frame window; the tiny model's
    # masks are uniform, so predict from the image's own structure, which an erosion does change
    monkeypatch.setattr(ev.BundlePredictor, "__call__", lambda self, rgb: rgb[..., 0] > 100)

    def effect_with(*sw_args):
        assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(data), "--format", "json", "-q",
                              *sw_args]) == 0
        return json.loads(capsys.readouterr().out)["sw_effect"][0]

    eroded = effect_with("--sw-kernel", "2", "2")
    no_vote = effect_with("--sw-kernel", "2", "2", "--sw-window", "1", "--sw-tolerance", "0")
    assert eroded["morphology_only_delta_miou"] == pytest.approx(no_vote["delta_miou"])
    assert no_vote["delta_miou"] != 0  # a (2, 2) erosion changes these masks: the comparison can fail


def test_sw_effect_counts_sequences_and_brackets_the_mean_change():
    without = {"miou": 0.60, "per_sequence": [{"miou": 0.5}, {"miou": 0.6}, {"miou": 0.7}]}
    with_sw = {"miou": 0.62, "per_sequence": [{"miou": 0.56}, {"miou": 0.59}, {"miou": 0.75}]}
    e = ev.sw_effect(without, with_sw)
    assert e["sequences_improved"] == 2 and e["sequences"] == 3
    assert e["delta_miou"] == pytest.approx(0.02)
    assert e["mean_sequence_delta"] == pytest.approx((0.06 - 0.01 + 0.05) / 3)
    lo, hi = e["interval_95"]
    assert -0.01 - 1e-9 <= lo <= e["mean_sequence_delta"] <= hi <= 0.06 + 1e-9 and lo < hi
    # a sequence without a single labelled frame is left out, not counted as a perfect score
    without["per_sequence"].append({"miou": 1.0, "frames": 0})
    with_sw["per_sequence"].append({"miou": 1.0, "frames": 0})
    assert ev.sw_effect(without, with_sw)["sequences"] == 3


def test_per_sequence_scores_pool_to_the_dataset_score():
    rng = np.random.default_rng(2)
    masks = [[(np.packbits(rng.random((8, 9)) < 0.3), np.packbits(rng.random((8, 9)) < 0.2), (8, 9))
              for _ in range(4)] for _ in range(3)]
    s = ev.score(masks, None, per_sequence=True)
    assert len(s["per_sequence"]) == 3
    one = ev.score(masks[1:2], None)
    assert s["per_sequence"][1]["miou"] == pytest.approx(one["miou"])
    # the pooled scores are those of every frame counted together
    together = ev.Counts()
    for seq in masks:
        for p, g, shape in seq:
            together.add(ev.unpack(p, shape), ev.unpack(g, shape))
    assert {k: s[k] for k in together.scores()} == pytest.approx(together.scores())


def _random_sequences(seed, sequences=2, frames=6, shape=(24, 32)):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(sequences):
        seq = []
        for _ in range(frames):
            pred = rng.random(shape) < 0.15
            gt = rng.random(shape) < 0.1
            seq.append((np.packbits(pred), np.packbits(gt), shape))
        out.append(seq)
    return out


def test_sweep_points_equal_direct_scores_serial_and_parallel(monkeypatch):
    masks = _random_sequences(3)
    kw = dict(kernels=((1, 1), (2, 1)), windows=(3, 5), tolerances=(1,), match_distances=(None, 12.0))
    serial = ev.sweep(masks, **kw)
    parallel = ev.sweep(masks, workers=2, **kw)
    assert len(serial) == 8 and serial == parallel
    monkeypatch.setattr(_sweep_module, "SWEEP_UNPACKED_BYTES", 0)  # too long to unpack: the packed path scores the same
    assert ev.sweep(masks, **kw) == serial
    assert {r["match_distance"] for r in serial} == {None, 12.0}
    for r in serial:
        sw = {"kernel": tuple(r["kernel"]), "window": r["window"], "tolerance": r["tolerance"]}
        if r["match_distance"] is not None:
            sw["match_distance"] = r["match_distance"]
        direct = ev.score(masks, sw, per_sequence=True)
        assert r["miou"] == pytest.approx(direct["miou"])
        assert [s["miou"] for s in r["per_sequence"]] == pytest.approx([s["miou"] for s in direct["per_sequence"]])


def test_labelled_bag_scores_like_the_same_frames_as_a_folder(tiny_bundle, tmp_path, capsys):
    pytest.importorskip("rosbags")
    from ascsw.data.oblique import render_sequence
    from ascsw.data.rosbag import write_realsense_bag

    seq = render_sequence(4, 0, frames=6, width=160, height=120)
    frames, k = list(seq), seq.info["intrinsics"]
    folder = tmp_path / "folder"
    write_oblique(folder, 1, 6, seed=4, width=160, height=120)
    bag = tmp_path / "labelled_bag"
    write_realsense_bag(bag, frames, k, ros=2, mask_topic="/labels/cable")

    def rows(data, *extra):
        assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(data), "--format", "json", "-q", *extra]) == 0
        return {r["sw"]: r for r in json.loads(capsys.readouterr().out)["rows"]}

    from_folder, from_bag = rows(folder), rows(bag, "--mask-topic", "/labels/cable")
    for sw in (False, True):
        assert from_bag[sw]["frames"] == 6
        for key in ("cable_iou", "miou", "mean_frame_cable_iou"):
            assert from_bag[sw][key] == pytest.approx(from_folder[sw][key])

    sparse = tmp_path / "sparse_bag"
    write_realsense_bag(sparse, frames, k, ros=2, mask_topic="/labels/cable", skip_mask=[1, 4])
    assert all(r["frames"] == 4 for r in rows(sparse, "--mask-topic", "/labels/cable").values())

    assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(bag), "-q"]) == 1
    err = capsys.readouterr().err
    assert "--mask-topic" in err and "/labels/cable" in err and "Traceback" not in err
    assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(bag), "-q", "--mask-topic", "/nope"]) == 1
    assert "/nope is not in the bag" in capsys.readouterr().err


def test_a_label_of_another_size_than_its_image_is_refused(tiny_bundle, tmp_path, capsys):
    import cv2

    data = tmp_path / "seqs"
    write_oblique(data, 1, 2, seed=4, width=160, height=120)
    label = data / "seq_000" / "mask" / "000001.png"
    cv2.imwrite(str(label), np.zeros((60, 80), np.uint8))
    assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(data), "-q"]) == 1
    err = capsys.readouterr().err
    assert "frame 1" in err and "80x60" in err and "160x120" in err and "Traceback" not in err


def test_most_consistent_prefers_a_gain_on_most_sequences_to_a_larger_pooled_one():
    def row(window, pooled, per):
        return {"kernel": [1, 1], "window": window, "tolerance": 5, "match_distance": None, "miou": pooled,
                "per_sequence": [{"miou": m, "frames": 10} for m in per]}

    without = row(0, 0.60, [0.60] * 6)
    lucky = row(25, 0.65, [0.90, 0.90, 0.55, 0.55, 0.55, 0.55])  # two sequences gain a lot, four lose
    steady = row(35, 0.62, [0.62, 0.61, 0.62, 0.63, 0.62, 0.61])
    morphology_only = {**row(5, 0.63, [0.63] * 6), "tolerance": 4}  # the vote can never drop a component
    rows = [lucky, steady, morphology_only]
    assert max(rows, key=lambda r: r["miou"]) is lucky
    assert ev.most_consistent(rows, without) is steady
    with pytest.raises(AscswError, match="filters over time"):
        ev.most_consistent([morphology_only], without)
    text = eval_report.markdown({"data": "d", "sequences": 6, "frames": 60, "rows": [{**without, "model": "m",
                              "artifact": "a", "sw": False, "mean_frame_cable_iou": 0.3, "cable_iou": 0.3,
                              "training_view": "t", "testing_view": "o"}], "sweep": {"m": rows}})
    assert "best pooled 2-class mIoU 0.6500 at (1, 1), 25, 5" in text
    assert "Surest gain across sequences at (1, 1), 35, 5: mIoU 0.6200, better on 6 of 6" in text
