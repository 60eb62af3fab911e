"""Ground truth on the floor: poses to the base frame, instance masks, and whole synthetic sequences scored
against what the renderer drew (perfect detections, known flickering and static phantoms)."""
import json
import shutil

import numpy as np
import pytest

from ascsw.data.io import find_sequences, write_oblique
from ascsw.evaluation import ground_truth as gtm
from ascsw.evaluation.obstacle_scoring import count_with_obstacles, obstacle_scores_of
from ascsw.evaluation.obstacles import ObstacleSettings
from ascsw.evaluation.predictors import raw_masks
from ascsw.runtime.geometry import extrinsic_from_height_pitch

S = ObstacleSettings()


@pytest.fixture(scope="module")
def sequences(tmp_path_factory):
    root = tmp_path_factory.mktemp("ob") / "data"
    write_oblique(root, 2, 24, seed=2026, width=320, height=240)  # seq 1: a door threshold and flickering shadows
    return root


def test_the_base_frame_of_a_rendered_pose_is_the_height_and_pitch_extrinsic(sequences):
    meta = json.loads((sequences / "seq_001" / "sequence.json").read_text())
    for rec in meta["frames"][:5]:
        pose = rec["pose"]
        ext, (x, y, yaw) = gtm.base_pose(np.array(pose["position"]), np.array(pose["rotation"]))
        assert np.allclose(ext, extrinsic_from_height_pitch(pose["height_m"], pose["pitch_deg"]), atol=1e-6)
        assert (x, y) == pytest.approx(pose["position"][:2]) and np.rad2deg(yaw) == pytest.approx(pose["yaw_deg"], abs=1e-5)


def test_true_cable_points_lie_on_the_floor(sequences):
    seq = find_sequences(sequences)[1]
    collector = gtm.TruthCollector()
    raw_masks(lambda rgb: np.zeros(rgb.shape[:2], bool), [seq], observe=collector)
    (truth,) = collector.finish(1)
    assert truth.geometry.kind == "world" and truth.stable_ids and not collector.notes
    pts = np.concatenate([p for f in truth.frames.values() for p in f.cables.values()])
    assert len(pts) > 100 and np.abs(pts[:, 2]).max() < 0.05  # depth noise only: 2 mm x Z^2
    ids = {k for f in truth.frames.values() for k in f.cables}
    assert ids <= {c["instance_id"] for c in seq.info["scene"]["cables"]}


def _score(seq_dirs, predictor, settings=S):
    seqs = [s for d in seq_dirs for s in find_sequences(d)]
    collector = gtm.TruthCollector(settings.voxel_m, settings.z_range)
    masks = raw_masks(predictor, seqs, observe=collector)
    truths = collector.finish(len(seqs))
    ious, obstacles = count_with_obstacles(masks, truths, None, settings)
    return obstacle_scores_of(obstacles, settings), collector.notes, seqs


def _frames_of(seq):
    from ascsw.data.io import read_mask

    return [read_mask(m) for _, m in seq.pairs]


def test_perfect_detections_find_every_cable_and_no_phantom(sequences):
    seqs = find_sequences(sequences)
    labels = iter([m for s in seqs for m in _frames_of(s)])
    scores, notes, _ = _score([sequences], lambda rgb: next(labels))
    assert not notes
    assert scores["near_recall"] == 1.0 and scores["voxel_precision"] == 1.0 and scores["voxel_recall"] == 1.0
    assert scores["phantom_points_by_cause"] == {} and scores["phantom_obstacles_per_frame"] == 0
    assert all(v in (None, 1.0) for v in scores["recall_by_band"].values())
    assert scores["cables"]["detected"] == scores["cables"]["tracked"] > 0


def test_known_phantoms_last_as_long_as_they_were_drawn(sequences):
    seq = find_sequences(sequences)[1]
    shadows = {d["distractor_id"]: d for d in seq.info["scene"]["distractors"] if d["kind"] == "flickering_shadow"}
    labels = iter(_frames_of(seq))
    frame = iter(range(len(seq)))

    def shadows_on(rgb):  # the label, plus every flickering shadow's pixels while it is on
        i = next(frame)
        d = seq.distractors(i)
        return next(labels) | ((d > 0) & (d < 254))

    scores, _, _ = _score([sequences / "seq_001"], shadows_on)
    # what was drawn: each shadow's runs of consecutive frames in view
    runs = []
    for k in shadows:
        run = 0
        for on in [bool((seq.distractors(i) == k).any()) for i in range(len(seq))] + [False]:
            run, done = (run + 1, None) if on else (0, run)
            if done:
                runs.append(done)
    assert len(runs) >= 2 and max(runs) <= max(d["frames_on"] for d in shadows.values())
    shadow = scores["phantom_events_by_cause"]["flickering_shadow"]
    assert shadow == {"events": len(runs), "median_frames": float(np.median(runs)), "max_frames": max(runs)}
    assert set(scores["phantom_events_by_cause"]) == {"flickering_shadow"}
    assert scores["near_recall"] == 1.0  # the cables are all still found

    labels, frame = iter(_frames_of(seq)), iter(range(len(seq)))

    def threshold(rgb):  # the label plus the door threshold: a phantom for as long as it is in view
        i = next(frame)
        return next(labels) | (seq.distractors(i) == 255)

    scores, _, _ = _score([sequences / "seq_001"], threshold)
    events = scores["phantom_events_by_cause"]["door_threshold"]
    in_view = sum((seq.distractors(i) == 255).any() for i in range(len(seq)))
    assert events["max_frames"] >= in_view - 2 and scores["phantom_frame_rate"] >= (in_view - 2) / len(seq)


def test_sequences_without_depth_intrinsics_or_instances(sequences, tmp_path):
    for name, damage in (("no_depth", lambda d: shutil.rmtree(d / "depth")),
                         ("no_intrinsics", lambda d: (d / "sequence.json").unlink()),
                         ("no_instances", lambda d: shutil.rmtree(d / "instance"))):
        d = tmp_path / name
        shutil.copytree(sequences / "seq_001", d)
        damage(d)
        seq = find_sequences(d)[0]
        labels = iter(_frames_of(seq))
        scores, notes, _ = _score([d], lambda rgb: next(labels))
        if name == "no_instances":
            assert scores["near_recall"] == 1.0 and scores["instances"].startswith("connected components")
            assert scores["cables"]["tracked"] == 0 and "connected components" in notes[0]
        else:
            assert scores is None and len(notes) == 1
            assert ("no depth/" if name == "no_depth" else "no intrinsics") in notes[0]


def test_a_cable_entirely_beyond_the_depth_range_is_never_in_view(sequences):
    seqs = find_sequences(sequences)
    labels = iter([m for s in seqs for m in _frames_of(s)])
    near = ObstacleSettings(z_range=(0.1, 0.3))  # every floor point is farther than 0.3 m from these cameras
    scores, notes, _ = _score([sequences], lambda rgb: next(labels), near)
    assert scores["near_in_view"] == 0 and scores["near_recall"] is None and scores["voxel_recall"] is None
    assert scores["cables"] == {"tracked": 0} and scores["phantom_obstacles_per_frame"] == 0


def test_instance_masks_from_components_when_there_are_no_ids():
    label = np.zeros((10, 10), bool)
    label[1, 1:4] = True
    label[6:8, 6] = True
    label[2, 4] = True  # touches the first diagonally: one 8-connected cable
    masks, stable = gtm.instance_masks(None, label)
    assert not stable and sorted(int(m.sum()) for m in masks.values()) == [2, 4]
    ids = np.zeros((10, 10), np.uint8)
    ids[label] = 7
    ids[0, 0] = 3  # an id outside the label is not a cable
    masks, stable = gtm.instance_masks(ids, label)
    assert stable and list(masks) == [7] and masks[7].sum() == 6
