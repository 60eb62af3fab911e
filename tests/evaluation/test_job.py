"""ascsw-eval end to end with obstacle metrics: the rows and the report carry them, checked against what the
renderer drew (each cable's instance ids, each flickering shadow's frames); the sweep's choice follows the
profile's [objective]; data without depth keep their IoU and say why the obstacle metrics are missing."""
import json
import shutil

import numpy as np
import pytest

from ascsw import evaluation as ev
from ascsw.cli import eval as eval_cli
from ascsw.data.io import find_sequences, read_mask, write_oblique
from ascsw.evaluation.objective import Objective, choose_sw, verdict
from ascsw.evaluation.obstacle_scoring import EFFECT_METRICS
from ascsw.evaluation.report import describe_sw

DROPPED = (1, 1)  # (sequence, cable) the stand-in detector never finds
LATE, LATE_FRAMES = (2, 3), 5  # and one it finds only from frame 5 on, though it is in view from the first


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    # seed 2026 at 320x240: sequence 0 has no cable in view in its first 24 frames (a steep camera), 1 and 2 have
    # cables within 2 m from the first frame; all three have flickering shadows
    root = tmp_path_factory.mktemp("job") / "data"
    write_oblique(root, 3, 24, seed=2026, width=320, height=240)
    return root


def drawn(data):
    """Per sequence, per frame: (label, instance ids, distractor ids), read back from what was written."""
    return [[(read_mask(m), s.instances(i), s.distractors(i)) for i, (_, m) in enumerate(s.pairs)]
            for s in find_sequences(data)]


def stand_in(frames, spoil=True):
    """A detector that finds every cable but DROPPED, and LATE only from frame LATE_FRAMES on (``spoil``), and
    marks every flickering shadow while it is on (a phantom by construction)."""
    out = []
    for s, seq in enumerate(frames):
        for i, (label, ids, d) in enumerate(seq):
            cable = label > 0
            if spoil and s == DROPPED[0]:
                cable &= ids != DROPPED[1]
            if spoil and s == LATE[0] and i < LATE_FRAMES:
                cable &= ids != LATE[1]
            out.append(cable | ((d > 0) & (d < 254)))
    return out


def shadow_runs(frames):
    """Each flickering shadow's runs of consecutive frames in view: the phantom events a detector that marks
    them produces."""
    runs = []
    for k in sorted({int(v) for _, _, d in frames for v in np.unique(d) if 0 < v < 254}):
        run = 0
        for on in [bool((d == k).any()) for _, _, d in frames] + [False]:
            if on:
                run += 1
            elif run:
                runs.append(run)
                run = 0
    return runs


def run_eval(capsys, *args):
    code = eval_cli.main(list(args))
    out = capsys.readouterr()
    return code, out


@pytest.fixture
def patched(monkeypatch, data):
    """BundlePredictor answering with the stand-in detector's masks, frame by frame in reading order."""
    masks = stand_in(drawn(data))

    def install(other=None):
        queue = iter(list(masks) if other is None else stand_in(drawn(other), spoil=False))
        monkeypatch.setattr(ev.BundlePredictor, "__call__", lambda self, rgb: next(queue))
    return install


def test_rows_carry_obstacle_metrics_that_match_what_was_drawn(tiny_bundle, data, patched, capsys):
    frames = drawn(data)
    patched()
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--data", str(data), "--sw", "off", "--format", "json",
                         "-q")
    assert code == 0, out.err
    (row,) = json.loads(out.out)["rows"]
    o = row["obstacles"]
    assert o["sequences"] == 3 and o["frame"] == "world" and o["instances"] == "instance images"
    assert row["cable_iou"] < 1  # pixel IoU still reported beside them
    empty, dropped, late = o["per_sequence"]
    assert empty["near_in_view"] == 0 and empty["near_recall"] is None  # nothing in view: nothing to recall
    assert dropped["near_recall"] < 1.0  # a whole cable gone: recall sees it, pixel IoU only as a few pixels
    # cable by cable, against the instance ids drawn: the dropped one missed, the late one found LATE_FRAMES
    # frames (at 30 FPS: LATE_FRAMES / 30 s) after it came into view, every other one in its first frame in view
    cables = o["cables"]
    names = [str(p) for p in sorted(data.iterdir()) if p.is_dir()]
    drawn_ids = {(s, int(v)) for s, seq in enumerate(frames) for _, ids, _ in seq for v in np.unique(ids) if v}
    records = {(names.index(c["sequence"]), c["cable"]): c for c in cables["per_cable"]}
    assert set(records) <= drawn_ids and {DROPPED, LATE} <= set(records)
    assert cables["missed"] == [{"sequence": names[DROPPED[0]], "cable": DROPPED[1]}]
    assert cables["detected"] == cables["tracked"] - 1
    for key, c in records.items():
        if key == DROPPED:
            assert c["detected_frame"] is None and c["delay_frames"] is None and c["delay_s"] is None
        elif key == LATE:
            assert (c["in_view_frame"], c["detected_frame"]) == (0, LATE_FRAMES)
            assert c["delay_frames"] == LATE_FRAMES and c["delay_s"] == pytest.approx(LATE_FRAMES / 30)
        else:
            assert c["delay_frames"] == 0 and c["detected_frame"] == c["in_view_frame"] and c["delay_s"] == 0.0
    # phantoms: exactly the shadows, one event per run of frames a shadow was drawn in, as long as the run
    runs = [r for seq in frames for r in shadow_runs(seq)]
    assert len(runs) >= 5 and len(set(runs)) >= 2
    assert o["phantom_events_by_cause"] == {"flickering_shadow": {"events": len(runs), "median_frames":
                                                                  float(np.median(runs)), "max_frames": max(runs)}}
    assert o["phantom_events"] == len(runs) and sum(o["phantom_duration_histogram"].values()) == len(runs)
    assert [p["phantom_events"] for p in o["per_sequence"]] == [len(shadow_runs(seq)) for seq in frames]
    on_frames = sum(any(0 < v < 254 for v in np.unique(d)) for seq in frames for _, _, d in seq)
    assert o["phantom_frame_rate"] == pytest.approx(on_frames / sum(map(len, frames)))


def test_the_markdown_report_shows_iou_and_obstacles_side_by_side(tiny_bundle, data, patched, capsys, tmp_path):
    patched()
    out_md = tmp_path / "eval.md"
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--data", str(data), "--sw-kernel", "1", "1",
                         "--sw-window", "5", "--sw-tolerance", "1", "-o", str(out_md), "-q")
    assert code == 0, out.err
    text = out_md.read_text()
    assert "## What the robot gets: obstacles" in text and "| recall within 2 m |" in text
    header = next(line for line in text.splitlines() if line.startswith("| model | SW | cable IoU | recall 0-1 m"))
    assert "phantom cells / frame" in header and "frames with a phantom" in header
    assert f"missed: {DROPPED[1]}" in text
    # the SW effect on each obstacle metric, with its interval and the morphology alone
    assert "| recall within near range |" in text and "| frames with a phantom |" in text
    assert "Against the robot objective:" in text
    pictures = [line.split("Plot: ")[1] for line in text.splitlines() if line.startswith("Plot: ")]
    if "matplotlib not installed" not in text:
        assert {p.rsplit("_", 1)[-1] for p in pictures} >= {"band.png", "persistence.png", "frames.png"}
        assert all((tmp_path / p.split("/")[-1]).is_file() for p in pictures)


def test_pictures_of_an_earlier_run_are_replaced_only_with_force(tiny_bundle, data, patched, capsys, tmp_path):
    # a report of another format has the same stem, so its pictures have the same names
    left = tmp_path / "eval_ascnet_recall_by_band.png"
    left.write_bytes(b"an earlier run's picture")
    args = ["--bundle", str(tiny_bundle), "--data", str(data), "--sw-kernel", "1", "1", "--sw-window", "5",
            "--sw-tolerance", "1", "-o", str(tmp_path / "eval.json"), "--format", "json", "-q"]
    patched()
    code, out = run_eval(capsys, *args)
    assert code == 1 and f"{left} already exists; pass --force" in out.err and "Traceback" not in out.err
    assert left.read_bytes() == b"an earlier run's picture" and not (tmp_path / "eval.json").exists()
    code, out = run_eval(capsys, *args, "--force")
    assert code == 0, out.err
    report = json.loads((tmp_path / "eval.json").read_text())
    if not any("matplotlib not installed" in p for p in report["plots"]):
        assert left.read_bytes().startswith(b"\x89PNG") and str(left) in report["plots"]


def test_bag_topics_for_a_folder_of_sequences_are_refused_not_ignored(tiny_bundle, data, capsys):
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--data", str(data), "--label-topic", "/labels", "-q")
    assert code == 1 and f"--label-topic names a bag's topic, but {data} is a folder" in out.err, out.err
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--data", str(data), "--label-topic", "/labels",
                         "--colour-topic", "/rgb", "-q")
    assert code == 1 and "--label-topic and --colour-topic name a bag's topics" in out.err, out.err
    # without --data: refused before the default test sequences are rendered
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--label-topic", "/labels", "-q")
    assert code == 1 and "but the default test sequences are folders" in out.err, out.err


def test_sweeps_without_an_output_get_plot_names_of_their_own(tiny_bundle, data, patched, capsys, tmp_path,
                                                              monkeypatch):
    monkeypatch.chdir(tmp_path)
    plots = []
    for _ in range(2):  # perhaps within one second: the same date in the name
        patched()
        code, out = run_eval(capsys, *sweep_args(tiny_bundle, data))
        assert code == 0, out.err
        plots += json.loads(out.out)["plots"]
    if not any("matplotlib not installed" in p for p in plots):
        assert len(set(plots)) == 2 and all((tmp_path / p).is_file() for p in plots)
        assert all(p.startswith("eval-results/sw_sweep-") for p in plots)


def test_sw_effects_per_obstacle_metric_with_intervals(tiny_bundle, data, patched, capsys):
    patched()
    # a 5-frame vote that keeps only what was seen in 4 of the last 5: the shadows (on 1-6 frames) go first
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--data", str(data), "--sw-kernel", "1", "1",
                         "--sw-window", "5", "--sw-tolerance", "1", "--format", "json", "-q")
    assert code == 0, out.err
    report = json.loads(out.out)
    off, on = (next(r for r in report["rows"] if r["sw"] is s) for s in (False, True))
    (effect,) = report["sw_effect"]
    assert set(effect["obstacles"]) == set(EFFECT_METRICS) == set(effect["obstacles_morphology_only"])
    for m in EFFECT_METRICS:
        e = effect["obstacles"][m]
        assert e["without"] == off["obstacles"][m] and e["with"] == on["obstacles"][m]
        if e["sequences"]:
            lo, hi = e["interval_95"]
            assert lo <= e["mean_sequence_delta"] <= hi
    # kernel (1, 1): the morphology alone changes nothing
    assert all(v["pooled_delta"] == 0 for v in effect["obstacles_morphology_only"].values()
               if v["pooled_delta"] is not None)
    assert on["obstacles"]["phantom_events"] < off["obstacles"]["phantom_events"]
    assert effect["meets_objective"] == {k: v for k, v in verdict(off["obstacles"], on["obstacles"],
                                                                  Objective()).items() if k in ("eligible", "reasons")}


def sweep_args(tiny_bundle, data):
    return ["--bundle", str(tiny_bundle), "--data", str(data), "--sweep", "--sweep-kernels", "1", "1", "2", "1",
            "--sweep-windows", "5", "15", "--sweep-tolerances", "1", "3", "--workers", "1", "--format", "json", "-q"]


def test_the_sweep_is_chosen_by_the_profiles_objective(tiny_bundle, data, patched, capsys, tmp_path):
    from ascsw.profiles import PROFILE_DIR

    objective = Objective()  # the host profile's
    # all three sequences: the first has no phantom to cut, so no setting surely cuts phantoms on every
    # resample of three sequences: SW off, and the report says why
    patched()
    code, out = run_eval(capsys, *sweep_args(tiny_bundle, data), "-o", str(tmp_path / "robot.json"))
    assert code == 0, out.err
    report = json.loads(out.out)
    assert report["objective"]["kind"] == "robot"
    rows = report["sweep"]["ascnet"]
    # the 8 settings of the grid, and the erosion alone (a one-frame window) for the kernel that erodes
    assert len(rows) == 9 and all(r["obstacles"] for r in rows)
    assert [describe_sw(r) for r in rows if not ev.votes(r)] == ["erosion only (2, 1), no vote"]
    off = next(r for r in report["rows"] if not r["sw"])
    choice = report["sweep_choice"]["ascnet"]
    assert choice["sw"] is None and choice["note"].startswith("SW off: none of the 9 SW settings (8 voting, 1 erosion "
                                                              "only) meets the objective")
    assert choice == choose_sw(rows, off, objective)
    # the two sequences with shadows and perfect cables: a vote that removes the flicker and keeps every cable
    # is there to be chosen; the one chosen meets the objective and no eligible one has fewer phantoms (the rule
    # itself, against rows where it and the old one differ, is test_objective's)
    both = tmp_path / "shadows"
    for name in ("seq_001", "seq_002"):
        shutil.copytree(data / name, both / name)
    patched(both)
    code, out = run_eval(capsys, *sweep_args(tiny_bundle, both), "-o", str(tmp_path / "robot2.json"))
    assert code == 0, out.err
    report = json.loads(out.out)
    rows, off = report["sweep"]["ascnet"], next(r for r in report["rows"] if not r["sw"])
    choice = report["sweep_choice"]["ascnet"]
    assert choice["sw"] is not None and choice["eligible"] >= 1
    assert choice["sw"] == choose_sw(rows, off, objective)["sw"]
    chosen = next(r for r in rows if describe_sw(r) == describe_sw(choice["sw"]))
    v = verdict(off["obstacles"], chosen["obstacles"], objective)
    assert v["eligible"] and chosen["obstacles"]["near_recall"] >= off["obstacles"]["near_recall"] - 0.01
    assert chosen["obstacles"]["phantom_cells_per_frame"] < off["obstacles"]["phantom_cells_per_frame"]
    for r in rows:
        if verdict(off["obstacles"], r["obstacles"], objective)["eligible"]:
            assert r["obstacles"]["phantom_cells_per_frame"] >= chosen["obstacles"]["phantom_cells_per_frame"]
    assert any(not verdict(off["obstacles"], r["obstacles"], objective)["eligible"] for r in rows)

    # a profile whose [objective] is the paper's measure: the surest mIoU gain, as before
    profile = tmp_path / "iou.toml"
    profile.write_text((PROFILE_DIR / "host.toml").read_text().replace('kind = "robot"', 'kind = "iou"'))
    patched()
    code, out = run_eval(capsys, *sweep_args(tiny_bundle, data), "--profile", str(profile), "-o",
                         str(tmp_path / "iou.json"))
    assert code == 0, out.err
    report = json.loads(out.out)
    off = next(r for r in report["rows"] if not r["sw"])
    expected = ev.most_consistent(report["sweep"]["ascnet"], off)
    choice = report["sweep_choice"]["ascnet"]
    assert report["objective"]["kind"] == "iou" and choice["eligible"] is None
    assert choice["sw"]["window"] == expected["window"] and choice["sw"]["kernel"] == expected["kernel"]
    assert choice["sw"]["tolerance"] == expected["tolerance"]
    # --objective overrides the profile's kind
    patched()
    code, out = run_eval(capsys, *sweep_args(tiny_bundle, data), "--profile", str(profile), "--objective", "robot",
                         "-o", str(tmp_path / "robot3.json"))
    assert code == 0 and json.loads(out.out)["objective"]["kind"] == "robot"


@pytest.mark.parametrize("change, words", [
    (lambda t: t.replace('kind = "robot"', 'kind = "pixels"'), "objective.kind must be one of robot, iou, got 'pixels'"),
    (lambda t: t.replace('phantom_metric = "phantom_cells_per_frame"', 'phantom_metric = "ghosts"'),
     "objective.phantom_metric must be one of"),
    (lambda t: t.replace("near_m = 2.0", "near_m = -2.0"), "objective.near_m must be a positive number of metres"),
    (lambda t: t.replace("bands_m = [0.0, 1.0, 2.0, 3.0, 5.0]", "bands_m = [0.0, 2.0, 1.0]"),
     "objective.bands_m must be increasing distances from 0"),
    (lambda t: t.replace("recall_loss_max = 0.01", "recall_loss_max = 3"), "objective.recall_loss_max must be a number "
                                                                           "from 0 to 1"),
    (lambda t: t.replace("recall_loss_max = 0.01", "recal_loss_max = 0.01"),
     "objective.recal_loss_max is not an objective setting; valid:"),
    (lambda t: t.replace("cell_m = 0.05", "cell_m = 0.05\nmin_points = 0"), "objective.min_points must be a whole number"),
])
def test_a_bad_objective_is_refused_naming_the_file_and_key(tmp_path, capsys, change, words):
    from ascsw.profiles import PROFILE_DIR

    text = (PROFILE_DIR / "host.toml").read_text()
    assert change(text) != text
    path = tmp_path / "p.toml"
    path.write_text(change(text))
    # refused before any work: no bundle, no data needed to get the message
    code, out = run_eval(capsys, "--profile", str(path), "--data", str(tmp_path / "nowhere"), "-q")
    assert code == 1 and "Traceback" not in out.err
    (line,) = out.err.strip().splitlines()
    assert str(path) in line and words in line


def test_sequences_without_depth_keep_their_iou_and_say_why(tiny_bundle, data, monkeypatch, capsys, tmp_path):
    flat = tmp_path / "nodepth"
    for s in ("seq_000", "seq_001"):
        shutil.copytree(data / s, flat / s)
        shutil.rmtree(flat / s / "depth")
    monkeypatch.setattr(ev.BundlePredictor, "__call__", lambda self, rgb: rgb[..., 0] > 100)
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--data", str(flat), "--sweep", "--sweep-kernels", "1",
                         "1", "--sweep-windows", "5", "--sweep-tolerances", "1", "--workers", "1", "--format", "json",
                         "-q", "-o", str(tmp_path / "r.json"))
    assert code == 0, out.err
    report = json.loads(out.out)
    assert all(r["obstacles"] is None and 0 <= r["cable_iou"] <= 1 for r in report["rows"])
    (note,) = report["obstacle_notes"]
    assert note.startswith("obstacle metrics skipped for 2 of 2 sequences (IoU is still reported)") and "no depth/" in note
    choice = report["sweep_choice"]["ascnet"]
    assert "chosen by the surest mIoU gain instead of the robot objective" in choice["objective_unavailable"]
    assert "obstacles" not in report["sw_effect"][0]


def test_a_recording_timeout_without_a_corpus_is_refused_not_ignored(tiny_bundle, data, capsys):
    code, out = run_eval(capsys, "--bundle", str(tiny_bundle), "--data", str(data), "--recording-timeout", "5", "-q")
    assert code == 1 and "--recording-timeout bounds each recording of a --corpus run" in out.err, out.err
