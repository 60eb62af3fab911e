import json

import numpy as np
import pytest

from ascsw import evaluation as ev
from ascsw.cli import eval as eval_cli
from ascsw.data.io import write_oblique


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


def test_eval_json_has_rows_with_and_without_sw(tiny_bundle, tmp_path, capsys):
    data = tmp_path / "seqs"
    write_oblique(data, 2, 5, seed=4, width=160, height=120)
    assert eval_cli.main(["--bundle", str(tiny_bundle), "--data", str(data), "--format", "json", "-q"]) == 0
    report = json.loads(capsys.readouterr().out)
    rows = {(r["model"], r["sw"]): r for r in report["rows"]}
    assert set(rows) == {("ascnet", False), ("ascnet", True)}
    for r in rows.values():
        assert 0 <= r["cable_iou"] <= 1 and 0 <= r["miou"] <= 1 and r["frames"] == 10
