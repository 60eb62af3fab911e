"""Obstacle metrics over a corpus: recordings with depth, intrinsics and labels (oblique sequence folders, a
labelled bag with aligned depth and a camera_info) pooled beside the IoU exactly as one evaluation counts them;
a recording without them one note, its IoU still reported."""
import json
import shutil

import pytest

from ascsw import evaluation as ev


def stand_in(self, rgb):
    """A detector that depends on the image only (so it gives the same masks in any process, in any order):
    bright red-channel pixels, which on the synthetic floor are some cable and some phantoms."""
    return rgb[..., 0] > 120


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    from ascsw.data.io import write_oblique

    root = tmp_path_factory.mktemp("corpus_obstacles")
    write_oblique(root / "seqs", 3, 8, seed=2026, width=160, height=120)
    for name in ("seq_001", "seq_002"):
        shutil.move(str(root / "seqs" / name), root / name)
    shutil.move(str(root / "seqs" / "seq_000"), root / "nodepth")
    shutil.rmtree(root / "nodepth" / "depth")
    shutil.rmtree(root / "seqs")
    rosbags = True
    try:
        from ascsw.data.oblique import render_sequence
        from ascsw.data.rosbag import write_realsense_bag

        seq = render_sequence(2026, 1, frames=8, width=160, height=120, supersample=1)
        write_realsense_bag(root / "labelled_bag", list(seq), seq.info["intrinsics"], ros=2,
                            mask_topic="/labels/cable_mask")
    except ImportError:
        rosbags = False
    return root, rosbags


def direct(recordings, sw, settings, label_topic="/labels/cable_mask"):
    """Every recording evaluated on its own, in this process, then pooled: what the corpus must report."""
    from ascsw.data.io import load_sequences
    from ascsw.evaluation.ground_truth import TruthCollector
    from ascsw.evaluation.obstacle_scoring import count_with_obstacles, obstacle_scores_of

    off, on = [], []
    for rec in recordings:
        seqs = load_sequences(rec, label_topic if rec.name == "labelled_bag" else None)
        collector = TruthCollector(settings.voxel_m, settings.z_range)
        masks = ev.raw_masks(lambda rgb: stand_in(None, rgb), seqs, observe=collector)
        truths = collector.finish(len(seqs))
        off += count_with_obstacles(masks, truths, None, settings)[1]
        on += count_with_obstacles(masks, truths, sw, settings)[1]
    return obstacle_scores_of(off, settings), obstacle_scores_of(on, settings)


def test_corpus_pools_obstacle_metrics_and_notes_recordings_without_them(corpus, tiny_bundle, tmp_path, capsys,
                                                                        monkeypatch):
    from ascsw.cli import eval as eval_cli
    from ascsw.evaluation.objective import Objective

    root, rosbags = corpus
    monkeypatch.setattr(ev.BundlePredictor, "__call__", stand_in)  # forked workers inherit it
    out = tmp_path / "out"

    def command(where):
        # a SW that changes these masks within 8 frames: the erosion of a 2x1 kernel, a 3-frame vote
        return ["--corpus", str(root), "--bundle", str(tiny_bundle), "-o", str(where), "--workers", "2",
                "--backend", "onnxruntime", "-q", "--label-topic", "/labels/cable_mask", "--sw-kernel", "2", "1",
                "--sw-window", "3", "--sw-tolerance", "0"]

    args = command(out)
    rc = eval_cli.main(args)
    text = capsys.readouterr()
    assert rc == 0, text.err
    report = json.loads((out / "report.json").read_text())
    with_depth = [root / "seq_001", root / "seq_002"] + ([root / "labelled_bag"] if rosbags else [])
    assert report["finished"] == len(with_depth) + 1 and not report["failed"]
    o = report["obstacles"]
    assert o["recordings"] == len(with_depth) and o["of_recordings"] == len(with_depth) + 1
    # pooled exactly as the recordings evaluated one by one (the corpus keeps counts, not rates)
    settings = Objective().obstacles
    sw = report["pooled"]["sw"]
    a, b = direct(with_depth, {**sw, "kernel": tuple(sw["kernel"])}, settings)
    for mine, theirs in ((o["without_sw"], a), (o["with_sw"], b)):
        for key in ("near_recall", "near_in_view", "voxel_precision", "voxel_recall", "phantom_cells_per_frame",
                    "phantom_obstacles_per_frame", "phantom_frame_rate", "phantom_events", "frames"):
            assert mine[key] == pytest.approx(theirs[key]), key
    assert o["without_sw"]["near_in_view"] > 0 and o["without_sw"]["phantom_cells_per_frame"] > 0
    assert o["with_sw"]["phantom_cells_per_frame"] < o["without_sw"]["phantom_cells_per_frame"]  # SW did something
    # the bag is measured in the camera frame (no height or pitch in it), the folders in the world
    assert o["without_sw"]["frame"] == ("camera/world" if rosbags else "world")
    assert set(o["sw_effect"]) >= {"near_recall", "phantom_cells_per_frame"}
    # the recording without depth: one note, and its IoU
    (note,) = report["obstacle_notes"]
    assert note.startswith("nodepth: obstacle metrics skipped (IoU still reported)") and "no depth/" in note
    rows = {r["recording"].rsplit("/", 1)[-1]: r for r in report["per_recording"]}
    assert "obstacles" not in rows["nodepth"]["off"] and 0 <= rows["nodepth"]["off"]["cable_iou"] <= 1
    assert all("obstacles" in rows[p.name]["off"] for p in with_depth)
    md = (out / "report.md").read_text()
    assert "What the robot gets" in md and "- note: nodepth: obstacle metrics skipped" in md
    # resumed from the stored results: the same pooled obstacle figures
    assert eval_cli.main(args) == 0
    capsys.readouterr()
    again = json.loads((out / "report.json").read_text())
    assert again["resumed"] == again["recordings"] and again["obstacles"] == o

    # --obstacles off: pixel IoU only, and the job's key is the one it had before obstacle metrics existed
    off_dir = tmp_path / "off"
    assert eval_cli.main(command(off_dir) + ["--obstacles", "off"]) == 0
    capsys.readouterr()
    plain = json.loads((off_dir / "report.json").read_text())
    assert "obstacles" not in plain and plain["pooled"] == report["pooled"]


def test_a_job_without_obstacles_keeps_its_key():
    import dataclasses
    import hashlib

    from ascsw.corpus.units import Job

    job = Job(kind="eval", manifest_sha256="x" * 64)
    fields = {k: v for k, v in dataclasses.asdict(job).items() if k not in ("bundle_path", "threads", "out_dir",
                                                                             "obstacles")}
    assert job.key() == hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode()).hexdigest()[:16]
    assert Job(kind="eval", manifest_sha256="x" * 64, obstacles={"near_m": 2.0}).key() != job.key()
