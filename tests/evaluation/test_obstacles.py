"""Obstacle metrics against brute-force reference computations on small hand-made and random cases."""
import itertools
import math

import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.evaluation.obstacles import (
    ObstacleCounts,
    ObstacleSettings,
    PhantomTracker,
    SequenceObstacles,
    duration_histogram,
    match_frame,
    phantom_cells,
)

S = ObstacleSettings()


def brute_match(det, truth, s, planar=True):
    """The definitions of ascsw.evaluation.obstacles, point pair by point pair."""
    def dist(p, q):  # sqrt of the summed squares, as a k-d tree computes it (so that ties at the edge agree)
        return math.sqrt(sum((a - b) ** 2 for a, b in zip(p[:2] if planar else p, q[:2] if planar else q)))

    def rng(p):
        return math.hypot(p[0], p[1]) if planar else math.sqrt(p[0] ** 2 + p[1] ** 2 + p[2] ** 2)

    gt = [(i, tuple(p)) for i in sorted(truth) for p in truth[i]]
    det = [tuple(p) for p in det]
    gt_hit = [any(dist(p, d) <= s.tolerance_m for d in det) for _, p in gt]
    det_hit = [any(dist(d, p) <= s.tolerance_m for _, p in gt) for d in det]
    out = {"in_view": {}, "detected": {}}
    for label, lo, hi in s.ranges():
        out["in_view"][label], out["detected"][label] = [], []
        for i in sorted(truth):
            mine = [k for k, (j, p) in enumerate(gt) if j == i and lo <= rng(p) < hi and rng(p) < s.max_range_m]
            if len(mine) >= s.min_points:
                out["in_view"][label].append(i)
                if any(gt_hit[k] for k in mine):
                    out["detected"][label].append(i)
    det_in = [rng(d) < s.max_range_m for d in det]
    gt_in = [rng(p) < s.max_range_m for _, p in gt]
    out["det_voxels"] = sum(det_in)
    out["det_matched"] = sum(a and b for a, b in zip(det_in, det_hit))
    out["gt_voxels"] = sum(gt_in)
    out["gt_matched"] = sum(a and b for a, b in zip(gt_in, gt_hit))
    out["phantoms"] = sorted(d for d, a, b in zip(det, det_in, det_hit) if a and not b)
    return out


def check_against_brute_force(det, truth, s, planar=True):
    m = match_frame(np.array(det, np.float64).reshape(-1, 3), {k: np.array(v, np.float64).reshape(-1, 3)
                                                               for k, v in truth.items()}, s, planar)
    ref = brute_match(det, truth, s, planar)
    assert m.in_view == ref["in_view"] and m.detected == ref["detected"]
    for key in ("det_voxels", "det_matched", "gt_voxels", "gt_matched"):
        assert getattr(m, key) == ref[key], key
    assert sorted(map(tuple, m.phantoms.tolist())) == ref["phantoms"]  # the same points, exactly
    return m


def line(x0, x1, y, step=0.02):
    return [(x, y, 0.0) for x in np.arange(x0, x1, step)]


def test_a_hand_made_frame_by_its_definitions():
    truth = {1: line(0.5, 2.5, 0.0), 2: line(3.5, 4.0, 0.3), 3: line(6.0, 6.5, 0.0)}  # 3: beyond the last band
    det = [(0.6, 0.05, 0.0), (0.9, -0.08, 0.0),  # on cable 1, within 10 cm on the floor
           (1.5, 1.0, 0.0),  # a phantom 1 m to the side
           (1.5, 0.0, 0.5),  # above cable 1 (a height the floor distance ignores)
           (5.5, 0.0, 0.0)]  # beyond 5 m: not evaluated
    m = check_against_brute_force(det, truth, S)
    assert m.in_view["0-1 m"] == [1] and m.detected["0-1 m"] == [1]
    assert m.in_view["1-2 m"] == [1] and m.detected["1-2 m"] == [1]  # the point above it at 1.5 m
    assert m.in_view["2-3 m"] == [1] and m.detected["2-3 m"] == []
    assert m.in_view["3-5 m"] == [2] and m.detected["3-5 m"] == []
    assert m.in_view["within 2 m"] == [1] and m.detected["within 2 m"] == [1]
    assert 3 not in m.any_in_view and m.det_voxels == 4 and m.det_matched == 3
    assert m.phantoms.tolist() == [[1.5, 1.0, 0.0]] and m.phantom_near
    # in 3-D (the camera frame) the point 0.5 m above the cable no longer matches it
    m3 = check_against_brute_force(det, truth, S, planar=False)
    assert m3.detected["1-2 m"] == [] and len(m3.phantoms) == 2


def test_min_points_and_band_edges():
    s = ObstacleSettings(min_points=2)
    # 1 point in 0-1 m, 3 in 1-2 m: a point at 1.0 m exactly is in 1-2 m (bands are [lo, hi)), else 0-1 m had 2
    truth = {1: [(0.99, 0, 0), (1.0, 0, 0), (1.01, 0, 0), (1.02, 0, 0)]}
    m = check_against_brute_force([(0.895, 0.0, 0.0)], truth, s)  # 9.5 cm from 0.99, 10.5 from 1.0
    assert m.in_view["0-1 m"] == [] and m.in_view["1-2 m"] == [1] and m.detected["1-2 m"] == []
    assert m.detected["within 2 m"] == [1]  # the near range counts the whole cable part within 2 m


@pytest.mark.parametrize("seed", range(12))
def test_random_frames_agree_with_the_brute_force_reference(seed):
    rng = np.random.default_rng(seed)
    s = ObstacleSettings(tolerance_m=float(rng.uniform(0.03, 0.3)), min_points=int(rng.integers(1, 5)),
                         near_m=float(rng.uniform(0.5, 4)))
    truth = {int(k): rng.uniform(-1, 6, (int(rng.integers(0, 25)), 3)) * (1, 0.5, 0.05) for k in
             rng.choice(50, int(rng.integers(0, 5)), replace=False)}
    det = rng.uniform(-1, 6, (int(rng.integers(0, 40)), 3)) * (1, 0.5, 0.05)
    check_against_brute_force(det.tolist(), {k: v.tolist() for k, v in truth.items()}, s, planar=bool(seed % 2))


def test_an_empty_frame_counts_nothing_but_itself():
    m = match_frame(np.zeros((0, 3)), {}, S)
    assert all(v == [] for v in m.in_view.values()) and m.det_voxels == m.gt_voxels == 0 and not m.phantom_near
    acc = SequenceObstacles(S, "world")
    acc.add(0, m)
    c = acc.finish()
    sc = c.scores(S)
    assert c.frames == 1 and sc["near_recall"] is None and sc["phantom_frame_rate"] == 0.0
    assert sc["voxel_precision"] is None and sc["phantom_events"] == 0


def brute_events(frames_cells, decay):
    """Phantom events by their definition: cells linked within a frame (8-neighbours) and to cells within one
    cell in the previous decay + 1 frames; BFS over all of them."""
    nodes = [(t, i, j) for t, cells in enumerate(frames_cells) for i, j in set(map(tuple, cells))]
    index = {n: k for k, n in enumerate(nodes)}
    seen, events = set(), []
    for n in nodes:
        if n in seen:
            continue
        stack, comp = [n], []
        seen.add(n)
        while stack:
            t, i, j = stack.pop()
            comp.append(t)
            for dt in range(-(decay + 1), decay + 2):
                for di, dj in itertools.product((-1, 0, 1), repeat=2):
                    q = (t + dt, i + di, j + dj)
                    if q in index and q not in seen and (dt != 0 or (di, dj) != (0, 0)):
                        seen.add(q)
                        stack.append(q)
        events.append(max(comp) - min(comp) + 1)
    per_frame = []
    for cells in frames_cells:
        cells = set(map(tuple, cells))
        seen, count = set(), 0
        for c in cells:
            if c in seen:
                continue
            count += 1
            stack = [c]
            seen.add(c)
            while stack:
                i, j = stack.pop()
                for di, dj in itertools.product((-1, 0, 1), repeat=2):
                    q = (i + di, j + dj)
                    if q in cells and q not in seen:
                        seen.add(q)
                        stack.append(q)
        per_frame.append(count)
    return sorted(events), per_frame


@pytest.mark.parametrize("seed,decay", [(s, d) for s in range(8) for d in (0, 2)])
def test_phantom_events_agree_with_a_breadth_first_search(seed, decay):
    rng = np.random.default_rng(seed)
    frames = []
    for _ in range(int(rng.integers(5, 25))):
        n = int(rng.integers(0, 12))
        frames.append(rng.integers(-4, 5, (n, 2)))
    tracker = PhantomTracker(decay)
    counts = [tracker.add(t, cells) for t, cells in enumerate(frames)]
    events, per_frame = brute_events(frames, decay)
    assert counts == per_frame
    assert sorted(d for d, _ in tracker.durations()) == events


def test_a_flickering_phantom_is_short_and_a_static_one_lasts():
    tracker = PhantomTracker(0)
    for t in range(20):
        cells = [(0, 0)] + ([(10, 10)] if t % 5 < 2 else [])  # a static phantom and one on 2 frames in 5
        tracker.add(t, np.array(cells))
    durations = sorted(d for d, _ in tracker.durations())
    assert durations == [2, 2, 2, 2, 20]
    decayed = PhantomTracker(3)  # a costmap that keeps a mark 3 frames: the flicker's gaps of 3 are bridged
    for t in range(20):
        decayed.add(t, np.array([(10, 10)] if t % 5 < 2 else np.zeros((0, 2), int)))
    assert [d for d, _ in decayed.durations()] == [17]
    assert duration_histogram(durations) == {"1": 0, "2": 4, "3-5": 0, "6-10": 0, "11-30": 1, "31-100": 0, ">100": 0}


def test_cells_follow_the_world_pose():
    pts = np.array([[1.02, 0.01, 0.0]])
    assert phantom_cells(pts, S, "base").tolist() == [[20, 0]]
    # the robot at (2, 1), turned 90 degrees left: its x axis is the world's y
    assert phantom_cells(pts, S, "world", (2.0, 1.0, math.pi / 2)).tolist() == [[39, 40]]
    assert phantom_cells(np.array([[0.01, 0.3, 1.02]]), S, "camera").tolist() == [[0, 20]]


def test_time_to_first_detection_and_missed_cables():
    acc = SequenceObstacles(S, "world", stable_ids=True, fps=30.0)
    cable1, cable2 = np.array(line(1.0, 1.2, 0.0)), np.array(line(0.5, 0.7, 0.5))
    for t in range(8):
        truth = {2: cable2} if t < 2 else {1: cable1, 2: cable2}  # cable 1 enters view at frame 2
        det = cable1[:1] if t >= 5 else np.zeros((0, 3))  # and is first detected at frame 5; cable 2 never
        acc.add(t, match_frame(det, truth, S))
    c = acc.finish()
    by_cable = {r["cable"]: r for r in c.first_detections}
    assert by_cable[1]["in_view_frame"] == 2 and by_cable[1]["delay_frames"] == 3 and by_cable[1]["entered"]
    assert by_cable[2]["delay_frames"] is None and not by_cable[2]["entered"]
    cables = c.scores(S)["cables"]
    assert cables["tracked"] == 2 and cables["detected"] == 1 and cables["entered_view"] == 1
    assert cables["median_delay_frames_after_entering"] == 3 and cables["median_delay_s_after_entering"] == pytest.approx(0.1)
    assert cables["missed"] == [{"sequence": "", "cable": 2}]


def test_counts_pool_as_sums():
    rng = np.random.default_rng(5)
    parts = []
    for s in range(3):
        acc = SequenceObstacles(S, "world")
        for t in range(6):
            truth = {1: rng.uniform(0, 3, (10, 3)) * (1, 0.3, 0)}
            acc.add(t, match_frame(rng.uniform(0, 3, (15, 3)) * (1, 0.3, 0), truth, S))
        parts.append(acc.finish())
    pooled = ObstacleCounts.pooled(parts)
    assert pooled.frames == 18 and pooled.det_voxels == sum(p.det_voxels for p in parts)
    for label in pooled.bands:
        assert pooled.bands[label] == [sum(p.bands[label][0] for p in parts), sum(p.bands[label][1] for p in parts)]
    assert pooled.phantom_durations == [d for p in parts for d in p.phantom_durations]
    sc = pooled.scores(S)
    near = pooled.bands["within 2 m"]
    assert sc["near_recall"] == pytest.approx(near[1] / near[0])
    assert sc["phantom_obstacles_per_frame"] == pytest.approx(sum(p.phantom_obstacles for p in parts) / 18)


def test_settings_are_checked():
    for bad in (dict(tolerance_m=0), dict(tolerance_m=float("nan")), dict(bands_m=(0, 2, 1)), dict(min_points=0),
                dict(decay_frames=-1), dict(bands_m=(1,))):
        with pytest.raises(AscswError):
            ObstacleSettings(**bad)
