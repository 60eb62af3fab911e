"""Obstacle metrics of stored raw masks under a SW setting: SW in temporal order, the filtered mask through
the frame's projector (what the robot publishes), matched against the frame's truth; and the SW effect on
each obstacle metric with its interval over sequences, as scoring.sw_effect gives it for IoU.

One pass gives the IoU counts too (the same as scoring.count), so a sweep point costs one SW run.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ascsw.evaluation.ground_truth import FrameTruth, SequenceTruth
from ascsw.evaluation.obstacles import (
    CAUSES,
    FrameMatch,
    ObstacleCounts,
    ObstacleSettings,
    SequenceObstacles,
    _within,
    match_frame,
)
from ascsw.evaluation.scoring import Counts, paired_change, unpack
from ascsw.runtime.filter import SlidingWindowFilter

# the metrics whose SW effect is reported (with intervals) and that an objective can name
EFFECT_METRICS = ("near_recall", "phantom_obstacles_per_frame", "phantom_frame_rate", "phantom_frame_rate_near",
                  "phantom_cells_per_frame", "voxel_precision", "voxel_recall")
PER_SEQUENCE_KEYS = EFFECT_METRICS + ("frames", "near_in_view", "recall_by_band", "phantom_events",
                                      "phantom_duration_max")


def detections(truth: SequenceTruth, index: int, frame: FrameTruth, raw: np.ndarray, kept: np.ndarray,
               settings: ObstacleSettings) -> np.ndarray:
    """The obstacle points the robot would publish for the mask ``kept``: the frame's projector on the depth
    kept under the support (the raw mask, or its dilation for a dilating SW)."""
    support = raw if frame.support is None else unpack(frame.support, truth.shape)
    if np.any(kept & ~support):
        raise ValueError("the filtered mask reaches pixels whose depth was not kept: collect the truth with the "
                         "SW setting's support_kernel")
    depth = np.zeros(truth.shape, truth.depth_dtype)
    depth.ravel()[np.flatnonzero(support)] = frame.depth
    return truth.geometry.projector(index, settings.voxel_m, settings.z_range).project(kept, depth)


def phantom_causes(match: FrameMatch, frame: FrameTruth, settings: ObstacleSettings, planar: bool) -> Optional[np.ndarray]:
    """A cause code per phantom point (0 none known, k: CAUSES[k - 1], first that lies within the tolerance);
    None when the frame knows no distractors (a user's data)."""
    if not frame.distractors:
        return None
    dims = 2 if planar else 3
    codes = np.zeros(len(match.phantoms), np.int64)
    for k, cause in enumerate(CAUSES, 1):
        pts = frame.distractors.get(cause)
        if pts is not None and len(match.phantoms):
            free = codes == 0
            near = _within(match.phantoms[free][:, :dims], np.asarray(pts, np.float64)[:, :dims], settings.tolerance_m)
            codes[np.flatnonzero(free)[near]] = k
    return codes


def count_with_obstacles(masks, truths: Optional[Sequence[Optional[SequenceTruth]]], sw: Optional[Dict[str, Any]],
                         settings: ObstacleSettings, capture: Optional[Dict[Tuple[int, int], Any]] = None,
                         log: Optional[List[Tuple[int, int, int, int]]] = None
                         ) -> Tuple[List[Counts], List[Optional[ObstacleCounts]]]:
    """IoU counts and obstacle counts per sequence (None where the sequence has no truth), SW run in temporal
    order when ``sw`` is given. ``capture``: {(sequence, frame): None} is filled with that frame's filtered mask,
    detections and match; ``log`` gets (sequence, frame, cables missed within near_m, phantom obstacles) for
    every scored frame (for pictures)."""
    ious, obstacles = [], []
    for s, seq in enumerate(masks):
        filt = SlidingWindowFilter(**sw) if sw is not None else None
        own = Counts()
        truth = truths[s] if truths is not None and s < len(truths) else None
        acc = SequenceObstacles(settings, truth.geometry.kind, truth.stable_ids, truth.fps, truth.name) \
            if truth is not None else None
        for i, (pred, gt, shape) in enumerate(seq):
            if shape is not None:
                pred, gt = unpack(pred, shape), None if gt is None else unpack(gt, shape)
            kept = filt.update(pred) if filt is not None else pred
            if gt is not None:
                own.add(kept, gt)
            frame = truth.frames.get(i) if truth is not None else None
            if frame is None:
                continue
            points = detections(truth, i, frame, pred, kept, settings)
            match = match_frame(points, frame.cables, settings, truth.geometry.planar)
            phantoms = acc.add(i, match, truth.geometry.poses.get(i),
                               phantom_causes(match, frame, settings, truth.geometry.planar), frame.components)
            if log is not None:
                near = settings.near_label
                log.append((s, i, len(match.in_view[near]) - len(match.detected[near]), phantoms))
            if capture is not None and (s, i) in capture:
                capture[(s, i)] = {"kept": kept, "points": points, "match": match}
        ious.append(own)
        obstacles.append(acc.finish() if acc is not None else None)
    return ious, obstacles


def obstacle_scores_of(parts: Sequence[Optional[ObstacleCounts]], settings: ObstacleSettings,
                       per_sequence: bool = True) -> Optional[Dict[str, Any]]:
    """Pooled obstacle scores of the sequences that have truth, and each sequence's (None where it has none)."""
    have = [p for p in parts if p is not None]
    if not have:
        return None
    out = ObstacleCounts.pooled(have).scores(settings)
    out["sequences"] = len(have)
    if per_sequence:
        out["per_sequence"] = [None if p is None else {k: v for k, v in p.scores(settings).items()
                                                       if k in PER_SEQUENCE_KEYS} for p in parts]
    return out


# the metrics that are a ratio of two sums, as (numerator, denominator) of ObstacleCounts, so that a resample of
# sequences pools them exactly (ascsw.frontier.recommend's noise); near recall is the near band's
RATIO_COUNTS = {
    "phantom_cells_per_frame": ("phantom_cells", "frames"),
    "phantom_obstacles_per_frame": ("phantom_obstacles", "frames"),
    "phantom_frame_rate": ("phantom_frames", "frames"),
    "phantom_frame_rate_near": ("phantom_frames_near", "frames"),
    "voxel_precision": ("det_matched", "det_voxels"),
    "voxel_recall": ("gt_matched", "gt_voxels"),
}


def ratio_counts(parts: Sequence[Optional[ObstacleCounts]], metric: str,
                 settings: ObstacleSettings) -> Optional[List[List[int]]]:
    """Per sequence, [numerator, denominator] of ``metric`` (``near_recall``: cables detected within near_m and
    in view there; else RATIO_COUNTS); None when a sequence has no obstacle truth."""
    if any(p is None for p in parts):
        return None
    if metric == "near_recall":
        return [[int(p.bands.get(settings.near_label, [0, 0])[1]), int(p.bands.get(settings.near_label, [0, 0])[0])]
                for p in parts]
    num, den = RATIO_COUNTS[metric]
    return [[int(getattr(p, num)), int(getattr(p, den))] for p in parts]


def obstacle_effect(without: Dict[str, Any], with_sw: Dict[str, Any],
                    metrics: Sequence[str] = EFFECT_METRICS) -> Dict[str, Dict[str, Any]]:
    """Per metric: the pooled change, and the mean per-sequence change with its 95% interval from resampling
    sequences (sequences where either side has nothing to count, e.g. no cable within 2 m, are left out)."""
    out = {}
    a_seq, b_seq = without.get("per_sequence") or [], with_sw.get("per_sequence") or []
    for m in metrics:
        pairs = [(a[m], b[m]) for a, b in zip(a_seq, b_seq) if a is not None and b is not None and
                 a.get(m) is not None and b.get(m) is not None]
        change = paired_change([p[0] for p in pairs], [p[1] for p in pairs])
        pooled = None if without.get(m) is None or with_sw.get(m) is None else with_sw[m] - without[m]
        out[m] = {"without": without.get(m), "with": with_sw.get(m), "pooled_delta": pooled, **change}
    return out
