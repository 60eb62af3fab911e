"""The recommendation: a point whose device latency fits the budget even at the upper edge of its estimate's
held-out error band, and among the points as good as the best within the validation noise, the fastest.

"As good" follows the profile's objective (ascsw.evaluation.objective). ``iou``: validation cable IoU within the
noise of the best. ``robot``: validation cable recall within near_m (2 m) within the noise of the best (a point
that surely loses near cables is never recommended), then, of those, the objective's phantom measure (phantom
cells per frame) within the noise of the fewest; of those, the fastest.

The noise is that of a pooled validation figure (cable IoU: intersections / unions; recall: cables found / in
view; phantom cells: cells / frames) when the validation sequences are resampled (frames within a sequence are
not independent, sequences are): each point's difference to the reference is bootstrapped over the same resampled
sequences, and a point is within the noise when the 95% interval of that difference reaches zero.
Test figures are reported, never used here.
"""
from __future__ import annotations

from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

FIT_RULE = ("among the points whose device pipeline fits the budget at the upper edge of its estimate's held-out "
            "band (where its own band is unchecked, of its nearest bands; the measured median where measured; else, "
            "marked so, the points that fit only at the estimate), ")
RULE = (FIT_RULE + "the fastest whose validation cable IoU is within the validation noise of the best (95% interval "
        "of the difference from resampling validation sequences reaching zero)")
PREVIOUS_RULE = "highest validation cable IoU whose device pipeline (median) fits the budget"
RESAMPLES = 2000


def robot_rule(objective) -> str:
    cap = "" if objective.max_phantom is None else f" and {objective.phantom_metric} at most {objective.max_phantom:g}"
    return (FIT_RULE + f"those whose validation cable recall within {objective.obstacles.near_m:g} m is within the "
            f"validation noise of the best{cap}; of those, the ones whose {objective.phantom_metric} is within the noise "
            "of the fewest; of those, the fastest (noise: the 95% interval of the difference from resampling validation "
            "sequences reaching zero)")


def upper_edge(row: Dict[str, Any]) -> Tuple[Optional[float], str]:
    """The device pipeline at the upper edge of its band, and what that edge is: "band" (inference x (1 + the
    band's max held-out error) plus the CPU stages), "nearest" (its own band unchecked: the widest max error of
    its nearest bands, the same family at other precisions and the same precision in other families),
    "measured" (the median itself) or "unchecked" (None: nothing to stand in)."""
    d = row["device_latency_ms"]
    if d.get("source") != "estimated":
        return float(d["median"]), "measured"
    band = d.get("error_band") or {}
    if band.get("points"):
        worst, kind = band["max_abs_pct"], "band"
    elif band.get("nearest_max_abs_pct") is not None:
        worst, kind = band["nearest_max_abs_pct"], "nearest"
    else:
        return None, "unchecked"
    return float(d["median"]) + float(d.get("inference", 0.0)) * worst / 100, kind


def pooled_iou_resamples(counts: Sequence[Sequence[float]], picks: np.ndarray) -> np.ndarray:
    """A pooled ratio (cable IoU: sum of intersections / sum of unions; any [numerator, denominator] per sequence)
    of each resample of the sequences; 1 where a resample has nothing to count."""
    c = np.asarray(counts, float)
    inter, union = c[:, 0][picks].sum(axis=1), c[:, 1][picks].sum(axis=1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def paired_noise(rows: List[Dict[str, Any]], ref: Dict[str, Any], value: Callable[[Dict[str, Any]], float],
                 counts: Callable[[Dict[str, Any]], Optional[Sequence[Sequence[float]]]], higher_is_better: bool = True,
                 resamples: int = RESAMPLES, seed: int = 0) -> Dict[str, Dict[str, Any]]:
    """Per row label: its validation figure minus ``ref``'s, the 95% interval of that difference over resampled
    validation sequences (the pooled ratio of each row's per-sequence ``counts``), and whether it is within the
    noise (the interval reaches zero from the row's side). Rows without per-sequence counts (reports recorded
    before they were kept) are within the noise only when they are at least as good as ``ref`` exactly."""
    ref_counts = counts(ref)
    out: Dict[str, Dict[str, Any]] = {}
    picks = None
    if ref_counts:
        rng = np.random.default_rng(seed)
        picks = rng.integers(0, len(ref_counts), (resamples, len(ref_counts)))
        ref_values = pooled_iou_resamples(ref_counts, picks)
    sign = 1 if higher_is_better else -1
    for r in rows:
        c = counts(r)
        delta = value(r) - value(ref)
        if picks is None or not c or len(c) != len(ref_counts):
            out[r["label"]] = {"delta": delta, "interval_95": None, "within": sign * delta >= 0,
                               "basis": "exact tie only"}
            continue
        diff = pooled_iou_resamples(c, picks) - ref_values
        lo, hi = float(np.percentile(diff, 2.5)), float(np.percentile(diff, 97.5))
        out[r["label"]] = {"delta": delta, "interval_95": [lo, hi], "within": (hi >= 0) if higher_is_better else (lo <= 0),
                           "basis": f"{resamples} resamples of {len(ref_counts)} validation sequences"}
    return out


def noise(rows: List[Dict[str, Any]], best: Dict[str, Any], resamples: int = RESAMPLES,
          seed: int = 0) -> Dict[str, Dict[str, Any]]:
    """:func:`paired_noise` of the validation cable IoU against the best's."""
    return paired_noise(rows, best, lambda r: r["validation"]["cable_iou"],
                        lambda r: r["validation"].get("sequence_counts"), True, resamples, seed)


def previous_rule(rows: List[Dict[str, Any]], budget_ms: float) -> Optional[Dict[str, Any]]:
    fits = [r for r in rows if r["device_latency_ms"]["median"] <= budget_ms]
    return max(fits, key=lambda r: (r["validation"]["cable_iou"], -r["device_latency_ms"]["median"])) if fits else None


def _fitting(rows: List[Dict[str, Any]], budget_ms: float):
    """(the points that fit, how, each point's upper edge), or (None, the "nothing fits" answer, edges)."""
    fastest = min(rows, key=lambda r: r["device_latency_ms"]["median"])
    edges = {r["label"]: upper_edge(r) for r in rows}
    at_edge = [r for r in rows if edges[r["label"]][0] is not None and edges[r["label"]][0] <= budget_ms]
    at_median = [r for r in rows if r["device_latency_ms"]["median"] <= budget_ms]
    if not at_median:
        return (None, None), {"point": None, "budget_ms": budget_ms,
                      "note": f"no operating point fits {budget_ms:g} ms; the fastest is {fastest['label']} at "
                              f"{fastest['device_latency_ms']['median']:.1f} ms ({fastest['device_latency_ms']['source']})",
                      "fastest": fastest["label"]}, edges
    return (at_edge, "at the upper edge of its band") if at_edge else (at_median, "only at the estimate"), None, edges


def _how_it_fits(chosen: Dict[str, Any], edges, budget_ms: float, fit: str) -> str:
    edge, kind = edges[chosen["label"]]
    band = chosen["device_latency_ms"].get("error_band") or {}
    how = {"band": f"{edge:.1f} ms at the upper edge of its band (max held-out error {band.get('max_abs_pct', 0):.0f}%, "
                   f"{band.get('family', '?')} family)",
           "nearest": f"{edge:.1f} ms at the upper edge of its nearest bands (its own, {band.get('family', '?')} "
                      f"family at {band.get('precision', '?')}, is unchecked; widest nearest max "
                      f"{band.get('nearest_max_abs_pct', 0):.0f}%)",
           "measured": f"{edge:.1f} ms measured",
           "unchecked": "its band is unchecked (no held-out point like it)"}[kind]
    return (f"device pipeline {chosen['device_latency_ms']['median']:.1f} ms ({chosen['device_latency_ms']['source']}), "
            f"{how}; fits {budget_ms:g} ms {fit}" + ("" if fit.startswith("at the upper") else
                                                    " (no point fits at the upper edge of its band)"))


def _interval(n: Dict[str, Any], digits: int = 3) -> str:
    return (f", 95% interval [{n['interval_95'][0]:+.{digits}f}, {n['interval_95'][1]:+.{digits}f}]"
            if n.get("interval_95") else "")


def recommend(rows: List[Dict[str, Any]], budget_ms: float, resamples: int = RESAMPLES,
              objective=None) -> Dict[str, Any]:
    """The recommended point (see the module's docstring), how it fits, the noise it was chosen within, and what
    the previous rule (the most accurate point on validation whose median fits) would have picked. ``objective``
    (ascsw.evaluation.objective.Objective; None: cable IoU) of kind "robot" recommends by the obstacle metrics
    where every point has them on validation (else by cable IoU, said so)."""
    if objective is not None and objective.kind == "robot":
        if rows and all((r["validation"].get("obstacles") or {}).get("near_recall") is not None and
                        (r["validation"]["obstacles"]).get(objective.phantom_metric) is not None for r in rows):
            return recommend_robot(rows, budget_ms, objective, resamples)
        out = recommend_iou(rows, budget_ms, resamples)
        why = ("the robot objective needs recall within the near range and phantoms on the validation sequences of "
               "every point (depth, intrinsics and cables within it); recommended by cable IoU instead")
        return {**out, "objective_unavailable": why, "note": f"{out['note']}. ({why})"}
    return recommend_iou(rows, budget_ms, resamples)


def recommend_iou(rows: List[Dict[str, Any]], budget_ms: float, resamples: int = RESAMPLES) -> Dict[str, Any]:
    """By validation cable IoU: among the points that fit, the fastest within the noise of the best."""
    old = previous_rule(rows, budget_ms)
    previous = {"rule": PREVIOUS_RULE, "point": old["label"] if old else None}
    (pool, fit), nothing, edges = _fitting(rows, budget_ms)
    if nothing is not None:
        return {**nothing, "rule": RULE, "previous_rule": previous, "objective": "iou"}
    best = max(pool, key=lambda r: (r["validation"]["cable_iou"], -r["device_latency_ms"]["median"]))
    within = noise(pool, best, resamples)
    chosen = min((r for r in pool if within[r["label"]]["within"]),
                 key=lambda r: (r["device_latency_ms"]["median"], -r["validation"]["cable_iou"]))
    n = within[chosen["label"]]
    interval = (f"validation cable IoU {chosen['validation']['cable_iou']:.3f}, {n['delta']:+.3f} from the best "
                f"({best['label']})" + _interval(n) if chosen is not best else
                f"validation cable IoU {chosen['validation']['cable_iou']:.3f}, the best")
    note = f"{chosen['label']}: {interval}; test {chosen['cable_iou']:.3f}; " + _how_it_fits(chosen, edges, budget_ms, fit)
    if old is not None and old["label"] != chosen["label"]:
        note += (f". The previous rule ({PREVIOUS_RULE}) would pick {old['label']} "
                 f"({old['validation']['cable_iou']:.3f}, {old['device_latency_ms']['median']:.1f} ms)")
    edge, kind = edges[chosen["label"]]
    return {"point": chosen["label"], "budget_ms": budget_ms, "rule": RULE, "objective": "iou", "fits": fit,
            "edge_ms": edge, "edge_kind": kind, "best_on_validation": best["label"],
            "within_noise": sorted(label for label, v in within.items() if v["within"]),
            "noise": {label: v for label, v in within.items()}, "previous_rule": previous, "note": note,
            "row": chosen}


def recommend_robot(rows: List[Dict[str, Any]], budget_ms: float, objective,
                    resamples: int = RESAMPLES) -> Dict[str, Any]:
    """By what the robot needs (the module's docstring): recall within near_m first, then phantoms, then speed."""
    metric, near = objective.phantom_metric, objective.obstacles.near_m
    by_iou = recommend_iou(rows, budget_ms, resamples)
    rule = robot_rule(objective)
    common = {"budget_ms": budget_ms, "rule": rule, "objective": "robot", "previous_rule": by_iou["previous_rule"],
              "by_iou": {"rule": RULE, "point": by_iou["point"]}}
    (pool, fit), nothing, edges = _fitting(rows, budget_ms)
    if nothing is not None:
        return {**nothing, **common}

    def recall(r):
        return r["validation"]["obstacles"]["near_recall"]

    def phantoms(r):
        return r["validation"]["obstacles"][metric]

    def counts_of(name):
        return lambda r: (r["validation"].get("obstacle_sequence_counts") or {}).get(name)

    def latency(r):
        return r["device_latency_ms"]["median"]

    capped = pool if objective.max_phantom is None else [r for r in pool if phantoms(r) <= objective.max_phantom]
    if not capped:
        return {**common, "point": None, "fits": fit,
                "note": f"no point that fits {budget_ms:g} ms keeps {metric} at most {objective.max_phantom:g} on "
                        f"validation (fewest: {min(pool, key=phantoms)['label']}, {min(map(phantoms, pool)):.3f})"}
    best = max(capped, key=lambda r: (recall(r), -phantoms(r), -latency(r)))
    recall_noise = paired_noise(capped, best, recall, counts_of("near_recall"), True, resamples)
    keep = [r for r in capped if recall_noise[r["label"]]["within"]]
    fewest = min(keep, key=lambda r: (phantoms(r), -recall(r), latency(r)))
    phantom_noise = paired_noise(keep, fewest, phantoms, counts_of(metric), False, resamples)
    calm = [r for r in keep if phantom_noise[r["label"]]["within"]]
    chosen = min(calm, key=lambda r: (latency(r), phantoms(r)))
    rn, pn = recall_noise[chosen["label"]], phantom_noise[chosen["label"]]
    test = chosen.get("obstacles") or {}
    note = (f"{chosen['label']}: validation recall within {near:g} m {recall(chosen):.3f}"
            + (f", {rn['delta']:+.3f} from the best ({best['label']}){_interval(rn)}" if chosen is not best else
               ", the best")
            + f"; {metric} {phantoms(chosen):.2f}"
            + (f", {pn['delta']:+.2f} from the fewest among those ({fewest['label']}){_interval(pn, 2)}"
               if chosen is not fewest else ", the fewest among those")
            + f"; test: recall within {near:g} m {_f(test.get('near_recall'))}, {metric} {_f(test.get(metric), 2)}, "
              f"cable IoU {chosen['cable_iou']:.3f}; " + _how_it_fits(chosen, edges, budget_ms, fit))
    if by_iou["point"] is not None and by_iou["point"] != chosen["label"]:
        note += (f". The IoU rule over the same rows would recommend {by_iou['point']} (kind \"iou\" would also tune "
                 "each point's SW by mIoU)")
    edge, kind = edges[chosen["label"]]
    return {**common, "point": chosen["label"], "fits": fit, "edge_ms": edge, "edge_kind": kind,
            "best_on_validation": best["label"], "fewest_phantoms": fewest["label"],
            "within_noise": sorted(r["label"] for r in calm),
            "recall_noise": recall_noise, "phantom_noise": phantom_noise,
            "noise": by_iou.get("noise") or {}, "note": note, "row": chosen}


def _f(v: Optional[float], digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"
