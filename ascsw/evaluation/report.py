"""The evaluation report in markdown, beside the paper's Table III (trained on the manipulator view, tested on
the mobile view), with pixel IoU and the obstacle metrics side by side."""
from __future__ import annotations

from typing import Any, Dict, List, Optional

PAPER_TABLE3 = [("DeepLabV3+", 0.5953), ("RT-DLO", 0.1817), ("ASCNet", 0.622), ("ASC-SW", 0.7405)]


MORPHOLOGY_NAMES = {"erode": "erosion", "dilate": "dilation", "close": "closing"}


def describe_sw(params: Dict[str, Any]) -> str:
    from ascsw.evaluation.scoring import MORPHOLOGY_ONLY, votes

    if not votes(params):  # the morphology alone: said so, not passed off as SW
        morph = MORPHOLOGY_NAMES.get(params.get("morph", "erode"), params.get("morph", "erode"))
        window = {k: params[k] for k in MORPHOLOGY_ONLY} != MORPHOLOGY_ONLY
        return f"{morph} only {tuple(params['kernel'])}, no vote" + (
            f" (window {params['window']}, tolerance {params['tolerance']})" if window else "")
    text = f"{tuple(params['kernel'])}, {params['window']}, {params['tolerance']}"
    if params.get("match_distance"):
        text += f", match {params['match_distance']:g} px"
    if params.get("morph", "erode") != "erode":
        text += f", {params['morph']}"
    return text


def markdown(report: Dict[str, Any]) -> str:
    from ascsw.evaluation import scoring

    lines = [f"# ascsw-eval on {report['data']} ({report['sequences']} sequences, {report['frames']} frames)\n",
             "| model | artifact | SW (kernel, window, tolerance[, match distance]) | cable IoU | 2-class mIoU | mean per-frame cable IoU |", "|---|---|---|---|---|---|"]
    for r in report["rows"]:
        sw = f"W/ {describe_sw(r['sw_params'])}" if r["sw"] else "W/O"
        lines.append(f"| {r['model']} | {r['artifact']} | {sw} | {r['cable_iou']:.4f} | "
                     f"{r['miou']:.4f} | {r['mean_frame_cable_iou']:.4f} |")
    lines += [f"\nNote: {note}" for note in report.get("label_notes", [])]
    lines += obstacle_lines(report)
    for e in report.get("sw_effect", []):
        lo, hi = e["interval_95"]
        lines.append(f"\nSW effect on {e['artifact']}: 2-class mIoU {e['delta_miou']:+.4f} pooled; better on "
                     f"{e['sequences_improved']} of {e['sequences']} sequences; mean per-sequence change "
                     f"{e['mean_sequence_delta']:+.4f}, 95% interval over sequences [{lo:+.4f}, {hi:+.4f}]; "
                     f"the morphology alone, without the vote: {e['morphology_only_delta_miou']:+.4f}")
        lines += effect_lines(e)
    lines += ["\nThe paper's \"Mean IoU\" is most likely the mean per-frame cable IoU: its Table I has values below "
              "0.5, which a 2-class mIoU cannot reach on thin cables.\n",
              "## Cross-view (Table III): trained on the manipulator view, tested on the mobile view\n",
              "| Model | Training View | Testing View | Mean IoU (per-frame cable) | 2-class mIoU | Source |",
              "|---|---|---|---|---|---|"]
    for name, v in PAPER_TABLE3:
        lines.append(f"| {name} | Manipulator | Mobile | {v} | - | paper (real data) |")
    for r in report["rows"]:
        label = ("ASC-SW" if r["model"] == "ascnet" else r["model"] + " + SW") if r["sw"] else r["model"]
        lines.append(f"| {label} | {r['training_view']} | {r['testing_view']} | {r['mean_frame_cable_iou']:.4f} | "
                     f"{r['miou']:.4f} | ours (synthetic) |")
    for name, rows in report.get("sweep", {}).items():
        best = max(rows, key=lambda r: r["miou"])
        lines.append(f"\nSW sweep for {name}: best pooled 2-class mIoU {best['miou']:.4f} at {describe_sw(best)}")
        without = next((r for r in report["rows"] if r["model"] == name and not r["sw"]), None)
        if without is not None:
            surest = scoring.most_consistent(rows, without)
            e = scoring.sw_effect(without, surest)
            lo, hi = e["interval_95"]
            lines.append(f"Surest gain across sequences at {describe_sw(surest)}: mIoU {surest['miou']:.4f}, "
                         f"better on {e['sequences_improved']} of {e['sequences']}, mean change in [{lo:+.4f}, {hi:+.4f}]")
    for name, choice in report.get("sweep_choice", {}).items():
        lines.append(f"\nSW chosen for {name} by the objective ({choice.get('rule', '')}): {choice.get('note', '')}"
                     + (f". {choice['objective_unavailable']}" if choice.get("objective_unavailable") else ""))
    for p in report.get("plots", []):
        lines.append(f"\nPlot: {p}")
    return "\n".join(lines) + "\n"


def fmt(v: Optional[float], digits: int = 3) -> str:
    """A figure for a report table; "-" where there is none."""
    return "-" if v is None else f"{v:.{digits}f}"


OBSTACLE_NOTE = ("Obstacle metrics (ascsw.evaluation.obstacles): the filtered mask through the robot's depth projector, "
                 "2 cm voxels, matched on the floor within the tolerance to each cable's own points. Recall: (cable, "
                 "frame) pairs in view in a band that have a detection within the tolerance; phantoms: detected voxels "
                 "near no cable, grouped into obstacles (8-connected 5 cm cells) per frame and followed over frames in "
                 "a world-fixed grid (events).")


def obstacle_lines(report: Dict[str, Any]) -> List[str]:
    """The obstacle table beside the IoU table: recall by band, voxel precision/recall, phantoms, persistence."""
    rows = [r for r in report.get("rows", []) if r.get("obstacles")]
    lines: List[str] = []
    for note in report.get("obstacle_notes", []):
        lines.append(f"\nNote: {note}")
    if not rows:
        return lines
    o0 = rows[0]["obstacles"]
    bands = list(o0["recall_by_band"])
    near = (report.get("objective") or {}).get("obstacles", {}).get("near_m", 2.0)
    tol = (report.get("objective") or {}).get("obstacles", {}).get("tolerance_m", 0.10)
    lines += [f"\n## What the robot gets: obstacles (tolerance {tol:g} m on the floor; {o0['frame']} frame; cables from "
              f"{o0['instances']})\n", OBSTACLE_NOTE + "\n",
              "| model | SW | cable IoU | " + " | ".join(f"recall {b}" for b in bands) +
              f" | recall within {near:g} m | voxel precision | voxel recall | phantom cells / frame | phantom obstacles / frame | "
              f"frames with a phantom | ... within {near:g} m | phantom events | median / p90 / max duration (frames) |",
              "|" + "---|" * (len(bands) + 12)]
    for r in rows:
        o = r["obstacles"]
        sw = f"W/ {describe_sw(r['sw_params'])}" if r["sw"] else "W/O"
        lines.append(f"| {r['model']} | {sw} | {r['cable_iou']:.4f} | " +
                     " | ".join(f"{fmt(o['recall_by_band'][b])} ({o['in_view_by_band'][b]})" for b in bands) +
                     f" | {fmt(o['near_recall'])} ({o['near_in_view']}) | {fmt(o['voxel_precision'])} | "
                     f"{fmt(o['voxel_recall'])} | {fmt(o['phantom_cells_per_frame'], 1)} | "
                     f"{fmt(o['phantom_obstacles_per_frame'], 2)} | "
                     f"{fmt(o['phantom_frame_rate'])} | {fmt(o['phantom_frame_rate_near'])} | {o['phantom_events']} | "
                     f"{fmt(o['phantom_duration_median'], 0)} / {fmt(o['phantom_duration_p90'], 0)} / "
                     f"{o['phantom_duration_max'] if o['phantom_duration_max'] is not None else '-'} |")
    lines.append("\n(n): (cable, frame) pairs in view in that band.")
    causes = [r for r in rows if r["obstacles"].get("phantom_events_by_cause")]
    if causes:
        lines += ["\nPhantom events by what they lie on (synthetic sequences: the renderer's distractors):\n",
                  "| model | SW | " + " | ".join(f"{c}: events, median / max frames" for c in
                                                 sorted(causes[0]["obstacles"]["phantom_events_by_cause"])) + " |",
                  "|" + "---|" * (2 + len(causes[0]["obstacles"]["phantom_events_by_cause"]))]
        for r in causes:
            by = r["obstacles"]["phantom_events_by_cause"]
            sw = f"W/ {describe_sw(r['sw_params'])}" if r["sw"] else "W/O"
            lines.append(f"| {r['model']} | {sw} | " + " | ".join(
                f"{by[c]['events']}, {by[c]['median_frames']:g} / {by[c]['max_frames']}" if c in by else "-"
                for c in sorted(causes[0]["obstacles"]["phantom_events_by_cause"])) + " |")
    for r in rows:
        c = r["obstacles"].get("cables") or {}
        if c.get("tracked"):
            sw = "with SW" if r["sw"] else "without SW"
            seconds = (f"; {fmt(c['median_delay_s_after_entering'], 2)} s median, {fmt(c['max_delay_s_after_entering'], 2)} s max"
                       if c.get("median_delay_s_after_entering") is not None else "")
            entered = (f"{c['entered_view']} came into view during a sequence, first detected after a median "
                       f"{fmt(c.get('median_delay_frames_after_entering'), 1)} frames (max "
                       f"{c.get('max_delay_frames_after_entering')}{seconds})") if c.get("entered_and_detected") else \
                f"{c['entered_view']} came into view during a sequence" + (", none of them detected" if c["entered_view"] else "")
            lines.append(f"\nCables, {r['model']} {sw}: {c['detected']} of {c['tracked']} detected while in view; {entered}"
                         + (f"; missed: {', '.join(str(m['cable']) for m in c['missed'][:6])}" if c["missed"] else ""))
    return lines


EFFECT_LABELS = (("near_recall", "recall within near range"), ("phantom_cells_per_frame", "phantom cells / frame"),
                 ("phantom_obstacles_per_frame", "phantom obstacles / frame"),
                 ("phantom_frame_rate", "frames with a phantom"), ("phantom_frame_rate_near", "frames with a phantom within near range"),
                 ("voxel_precision", "voxel precision"), ("voxel_recall", "voxel recall"))


def effect_lines(effect: Dict[str, Any]) -> List[str]:
    o = effect.get("obstacles")
    if not o:
        return []
    lines = ["\n| obstacle metric | without SW | with SW | pooled change | mean per-sequence change [95% interval] | "
             "sequences lower / higher | the morphology alone |", "|---|---|---|---|---|---|---|"]
    morph = effect.get("obstacles_morphology_only") or {}
    for key, label in EFFECT_LABELS:
        e = o.get(key)
        if not e or e["mean_sequence_delta"] is None:
            continue
        lo, hi = e["interval_95"]
        m = morph.get(key, {})
        lines.append(f"| {label} | {fmt(e['without'])} | {fmt(e['with'])} | {e['pooled_delta']:+.3f} | "
                     f"{e['mean_sequence_delta']:+.3f} [{lo:+.3f}, {hi:+.3f}] | {e['sequences_lower']} / "
                     f"{e['sequences_improved']} of {e['sequences']} | "
                     f"{'-' if m.get('pooled_delta') is None else format(m['pooled_delta'], '+.3f')} |")
    meets = effect.get("meets_objective")
    if meets is not None:
        lines.append("\nAgainst the robot objective: " + ("meets it" if meets["eligible"] else
                                                           "does not meet it: " + "; ".join(meets["reasons"])))
    return lines
