"""The recommendation: a point whose device latency fits the budget even at the upper edge of its estimate's
held-out error band, and among the points as accurate as the best within the validation noise, the fastest.

The noise is that of the pooled validation cable IoU when the validation sequences are resampled (frames within a
sequence are not independent, sequences are): each point's difference to the best is bootstrapped over the same
resampled sequences, and a point is within the noise when the 95% interval of that difference reaches zero.
Test figures are reported, never used here.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

RULE = ("among the points whose device pipeline fits the budget at the upper edge of its estimate's held-out band "
        "(where its own band is unchecked, of its nearest bands; the measured median where measured; else, marked "
        "so, the points that fit only at the estimate), the "
        "fastest whose validation cable IoU is within the validation noise of the best (95% interval of the "
        "difference from resampling validation sequences reaching zero)")
PREVIOUS_RULE = "highest validation cable IoU whose device pipeline (median) fits the budget"
RESAMPLES = 2000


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
    """Pooled cable IoU (sum of intersections / sum of unions) of each resample of the sequences."""
    c = np.asarray(counts, float)
    inter, union = c[:, 0][picks].sum(axis=1), c[:, 1][picks].sum(axis=1)
    return np.where(union > 0, inter / np.maximum(union, 1), 1.0)


def noise(rows: List[Dict[str, Any]], best: Dict[str, Any], resamples: int = RESAMPLES,
          seed: int = 0) -> Dict[str, Dict[str, Any]]:
    """Per row label: the 95% interval of its validation cable IoU minus the best's over resampled validation
    sequences, and whether it is within the noise. Rows without per-sequence counts (reports recorded before
    they were kept) are within the noise only when they tie the best exactly."""
    counts = {r["label"]: r["validation"].get("sequence_counts") for r in rows}
    ref = counts.get(best["label"])
    out: Dict[str, Dict[str, Any]] = {}
    picks = None
    if ref:
        rng = np.random.default_rng(seed)
        picks = rng.integers(0, len(ref), (resamples, len(ref)))
        best_iou = pooled_iou_resamples(ref, picks)
    for r in rows:
        c = counts.get(r["label"])
        delta = r["validation"]["cable_iou"] - best["validation"]["cable_iou"]
        if picks is None or not c or len(c) != len(ref):
            out[r["label"]] = {"delta": delta, "interval_95": None, "within": delta >= 0, "basis": "exact tie only"}
            continue
        diff = pooled_iou_resamples(c, picks) - best_iou
        lo, hi = float(np.percentile(diff, 2.5)), float(np.percentile(diff, 97.5))
        out[r["label"]] = {"delta": delta, "interval_95": [lo, hi], "within": hi >= 0,
                           "basis": f"{resamples} resamples of {len(ref)} validation sequences"}
    return out


def previous_rule(rows: List[Dict[str, Any]], budget_ms: float) -> Optional[Dict[str, Any]]:
    fits = [r for r in rows if r["device_latency_ms"]["median"] <= budget_ms]
    return max(fits, key=lambda r: (r["validation"]["cable_iou"], -r["device_latency_ms"]["median"])) if fits else None


def recommend(rows: List[Dict[str, Any]], budget_ms: float, resamples: int = RESAMPLES) -> Dict[str, Any]:
    """The recommended point (see the module's docstring), how it fits, the noise it was chosen within, and what
    the previous rule (the most accurate point on validation whose median fits) would have picked."""
    fastest = min(rows, key=lambda r: r["device_latency_ms"]["median"])
    edges = {r["label"]: upper_edge(r) for r in rows}
    at_edge = [r for r in rows if edges[r["label"]][0] is not None and edges[r["label"]][0] <= budget_ms]
    at_median = [r for r in rows if r["device_latency_ms"]["median"] <= budget_ms]
    old = previous_rule(rows, budget_ms)
    previous = {"rule": PREVIOUS_RULE, "point": old["label"] if old else None}
    if not at_median:
        return {"point": None, "budget_ms": budget_ms, "rule": RULE, "previous_rule": previous,
                "note": f"no operating point fits {budget_ms:g} ms; the fastest is {fastest['label']} at "
                        f"{fastest['device_latency_ms']['median']:.1f} ms ({fastest['device_latency_ms']['source']})",
                "fastest": fastest["label"]}
    pool, fit = (at_edge, "at the upper edge of its band") if at_edge else (at_median, "only at the estimate")
    best = max(pool, key=lambda r: (r["validation"]["cable_iou"], -r["device_latency_ms"]["median"]))
    within = noise(pool, best, resamples)
    chosen = min((r for r in pool if within[r["label"]]["within"]),
                 key=lambda r: (r["device_latency_ms"]["median"], -r["validation"]["cable_iou"]))
    edge, kind = edges[chosen["label"]]
    band = chosen["device_latency_ms"].get("error_band") or {}
    how = {"band": f"{edge:.1f} ms at the upper edge of its band (max held-out error {band.get('max_abs_pct', 0):.0f}%, "
                   f"{band.get('family', '?')} family)",
           "nearest": f"{edge:.1f} ms at the upper edge of its nearest bands (its own, {band.get('family', '?')} "
                      f"family at {band.get('precision', '?')}, is unchecked; widest nearest max "
                      f"{band.get('nearest_max_abs_pct', 0):.0f}%)",
           "measured": f"{edge:.1f} ms measured",
           "unchecked": "its band is unchecked (no held-out point like it)"}[kind]
    n = within[chosen["label"]]
    interval = (f"validation cable IoU {chosen['validation']['cable_iou']:.3f}, {n['delta']:+.3f} from the best "
                f"({best['label']})" + (f", 95% interval [{n['interval_95'][0]:+.3f}, {n['interval_95'][1]:+.3f}]"
                                       if n["interval_95"] else "") if chosen is not best else
                f"validation cable IoU {chosen['validation']['cable_iou']:.3f}, the best")
    note = (f"{chosen['label']}: {interval}; test {chosen['cable_iou']:.3f}; device pipeline "
            f"{chosen['device_latency_ms']['median']:.1f} ms ({chosen['device_latency_ms']['source']}), {how}; fits "
            f"{budget_ms:g} ms {fit}" + ("" if fit.startswith("at the upper") else
                                          " (no point fits at the upper edge of its band)"))
    if old is not None and old["label"] != chosen["label"]:
        note += (f". The previous rule ({PREVIOUS_RULE}) would pick {old['label']} "
                 f"({old['validation']['cable_iou']:.3f}, {old['device_latency_ms']['median']:.1f} ms)")
    return {"point": chosen["label"], "budget_ms": budget_ms, "rule": RULE, "fits": fit, "edge_ms": edge,
            "edge_kind": kind, "best_on_validation": best["label"],
            "within_noise": sorted(label for label, v in within.items() if v["within"]),
            "noise": {label: v for label, v in within.items()}, "previous_rule": previous, "note": note,
            "row": chosen}
