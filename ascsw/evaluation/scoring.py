"""Scores of masks against labels, with and without SW, pooled and per sequence.

Scores are confusion counts summed over all frames (dataset-level IoU), for the cable class and the 2-class
mean (cable, background); the mean of per-frame cable IoU is reported too, because it is most likely what
the paper's "Mean IoU" is: Table I lists values below 0.5 (0.0281 for Grounded-FastSAM), which a 2-class
mIoU on thin cables cannot reach, since the background class alone scores near 1 and contributes half.
Raw masks are computed once per model and kept bit-packed (ascsw.evaluation.predictors), so the SW sweep
re-runs only the filter.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.agreement import iou  # noqa: F401  (re-exported: the one IoU, shared with parity)
from ascsw.runtime.filter import SlidingWindowFilter


@dataclasses.dataclass
class Counts:
    inter: int = 0
    union: int = 0
    bg_inter: int = 0
    bg_union: int = 0
    frame_ious: List[float] = dataclasses.field(default_factory=list)

    def add(self, pred: np.ndarray, gt: np.ndarray) -> None:
        i = int(np.count_nonzero(pred & gt))
        u = int(np.count_nonzero(pred | gt))
        self.inter += i
        self.union += u
        n = pred.size
        self.bg_inter += n - u  # background: neither predicted nor labelled
        self.bg_union += n - i
        self.frame_ious.append(i / u if u else 1.0)

    @classmethod
    def pooled(cls, parts: Sequence["Counts"]) -> "Counts":
        """The counts of all parts' frames together (each frame is counted once, in its part)."""
        out = cls()
        for c in parts:
            out.inter, out.union = out.inter + c.inter, out.union + c.union
            out.bg_inter, out.bg_union = out.bg_inter + c.bg_inter, out.bg_union + c.bg_union
            out.frame_ious.extend(c.frame_ious)
        return out

    def scores(self) -> Dict[str, float]:
        cable = self.inter / self.union if self.union else 1.0
        bg = self.bg_inter / self.bg_union if self.bg_union else 1.0
        return {"cable_iou": cable, "miou": (cable + bg) / 2, "background_iou": bg,
                "mean_frame_cable_iou": float(np.mean(self.frame_ious)) if self.frame_ious else 1.0,
                "frames": len(self.frame_ious)}


def unpack(packed: np.ndarray, shape) -> np.ndarray:
    return np.unpackbits(packed, count=shape[0] * shape[1]).reshape(shape).astype(bool)


def count(masks, sw: Optional[Dict[str, Any]]) -> List[Counts]:
    """Confusion counts per sequence, SW run in temporal order when ``sw`` is given. Frames are (packed mask,
    packed label or None, shape), or already unpacked with shape None."""
    sequences = []
    for seq in masks:
        filt = SlidingWindowFilter(**sw) if sw is not None else None
        own = Counts()
        for pred, gt, shape in seq:
            if shape is not None:
                pred, gt = unpack(pred, shape), None if gt is None else unpack(gt, shape)
            if filt is not None:
                pred = filt.update(pred)
            if gt is not None:  # unlabelled: filtered, so SW keeps its history, but not scored
                own.add(pred, gt)
        sequences.append(own)
    return sequences


def scores_of(sequences: Sequence[Counts], per_sequence: bool = False) -> Dict[str, Any]:
    """Pooled scores of per-sequence counts (and each sequence's own, with ``per_sequence``)."""
    out: Dict[str, Any] = Counts.pooled(sequences).scores()
    if per_sequence:
        out["per_sequence"] = [_sequence_row(c.scores()) for c in sequences]
    return out


def score(masks, sw: Optional[Dict[str, Any]], per_sequence: bool = False) -> Dict[str, Any]:
    """Dataset-level scores; with ``per_sequence`` also each sequence's 2-class mIoU and cable IoU, because
    whether SW helps varies from sequence to sequence and a handful of them decide a pooled figure."""
    return scores_of(count(masks, sw), per_sequence)


def _sequence_row(scores: Dict[str, float]) -> Dict[str, float]:
    return {"miou": scores["miou"], "cable_iou": scores["cable_iou"], "frames": scores["frames"]}


def paired_change(a: Sequence[float], b: Sequence[float], resamples: int = 2000, seed: int = 0) -> Dict[str, Any]:
    """The mean per-sequence change b - a and its 95% interval from resampling whole sequences (frames within a
    sequence are not independent, sequences are), with how many sequences rose and fell."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    if not len(a):
        return {"mean_sequence_delta": None, "sequences_improved": 0, "sequences_lower": 0, "sequences": 0,
                "interval_95": [None, None]}
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(a), (resamples, len(a)))
    means = (b[picks] - a[picks]).mean(axis=1)
    return {"mean_sequence_delta": float((b - a).mean()), "sequences_improved": int((b > a).sum()),
            "sequences_lower": int((b < a).sum()), "sequences": int(len(a)),
            "interval_95": [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]}


def sw_effect(without: Dict[str, Any], with_sw: Dict[str, Any], resamples: int = 2000, seed: int = 0) -> Dict[str, Any]:
    """How SW changes the 2-class mIoU: pooled difference, on how many sequences it helps, and a 95% interval
    from resampling whole sequences (:func:`paired_change`)."""
    # a sequence without a single labelled frame says nothing about SW
    scored = [i for i, s in enumerate(without["per_sequence"]) if s.get("frames", 1)]
    a = np.array([without["per_sequence"][i]["miou"] for i in scored])
    b = np.array([with_sw["per_sequence"][i]["miou"] for i in scored])
    change = paired_change(a, b, resamples, seed)
    return {"delta_miou": with_sw["miou"] - without["miou"], "mean_sequence_delta": change["mean_sequence_delta"],
            "sequences_improved": change["sequences_improved"], "sequences": change["sequences"],
            "interval_95": change["interval_95"]}


def sw_effect_with_morphology(masks, without: Dict[str, Any], with_sw: Dict[str, Any],
                              sw: Dict[str, Any]) -> Dict[str, Any]:
    """:func:`sw_effect`, plus how much of the change the morphology alone makes (the same kernel with a one-frame
    window: no vote), so a gain that is only the erosion is not credited to the temporal filter."""
    alone = score(masks, {**sw, **MORPHOLOGY_ONLY})
    return {**sw_effect(without, with_sw), "morphology_only_delta_miou": alone["miou"] - without["miou"]}


def most_consistent(sweep_rows: List[Dict[str, Any]], without: Dict[str, Any]) -> Dict[str, Any]:
    """The sweep point whose gain over ``without`` is surest across sequences: the highest lower end of the 95%
    interval of the mean per-sequence change; ties by pooled mIoU, then the shorter window (less lag).
    The pooled maximum can be carried by a few sequences gaining a lot while most lose (it was, on the bundled
    checkpoints' first tuning: chosen among 448, it helped 5 of 12 validation sequences and lost on the test).
    Settings whose vote can never drop a component (tolerance >= window - 1: every count is >= 1 >= n - K) are
    the morphology alone and are not chosen by this (the paper's) rule; the robot objective may choose them,
    labelled as such (ascsw.evaluation.objective)."""
    def key(row):
        return (sw_effect(without, row)["interval_95"][0], row["miou"], -row["window"])

    voting = [r for r in sweep_rows if votes(r)]
    if not voting:
        raise AscswError("no sweep point has a tolerance below its window - 1: none of them filters over time")
    return max(voting, key=key)


def votes(sw: Dict[str, Any]) -> bool:
    """Whether the temporal vote can drop anything at these settings (else SW is its morphology alone)."""
    return sw["tolerance"] < sw["window"] - 1


# the morphology alone in its one form: a one-frame window, nothing to vote over, no lag and no state. Every
# setting whose vote drops nothing (tolerance >= window - 1) gives these masks; the robot objective may choose it
# (ascsw.evaluation.objective), labelled as what it is
MORPHOLOGY_ONLY = {"window": 1, "tolerance": 0}


def morphology_only(sw: Dict[str, Any]) -> bool:
    """Whether the setting is the morphology alone (its vote drops nothing) and the morphology changes the mask
    (a (1, 1) kernel leaves it as it is: that is SW off)."""
    return not votes(sw) and tuple(sw["kernel"]) != (1, 1)


# the kernels the erosion alone is tried with, beyond the vote's grid: it has no window or tolerance to sweep, so a
# wider erosion costs one SW run; on the oblique sequences the floor's seams and grout read as cable near the
# robot are thinner in the image than a cable there, and kernels beyond 2x2 remove more of them (at a cost in thin
# far cables, which the objective's recall constraint weighs)
EROSION_KERNELS = ((1, 2), (2, 1), (2, 2), (1, 3), (3, 1), (2, 3), (3, 2), (3, 3), (2, 4), (4, 2), (3, 4), (4, 3),
                   (4, 4))


def morphology_only_points(kernels: Sequence[Sequence[int]], morph: str = "erode") -> List[Dict[str, Any]]:
    """The morphology alone for every kernel that changes the mask (each once), as the candidates a sweep adds."""
    extra = {} if morph == "erode" else {"morph": morph}
    unique = dict.fromkeys(tuple(k) for k in kernels)
    return [{"kernel": k, **MORPHOLOGY_ONLY, **extra} for k in unique if k != (1, 1)]

