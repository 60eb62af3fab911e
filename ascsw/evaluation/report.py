"""The evaluation report in markdown, beside the paper's Table III (trained on the manipulator view, tested on
the mobile view)."""
from __future__ import annotations

from typing import Any, Dict

PAPER_TABLE3 = [("DeepLabV3+", 0.5953), ("RT-DLO", 0.1817), ("ASCNet", 0.622), ("ASC-SW", 0.7405)]


def describe_sw(params: Dict[str, Any]) -> str:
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
    for e in report.get("sw_effect", []):
        lo, hi = e["interval_95"]
        lines.append(f"\nSW effect on {e['artifact']}: 2-class mIoU {e['delta_miou']:+.4f} pooled; better on "
                     f"{e['sequences_improved']} of {e['sequences']} sequences; mean per-sequence change "
                     f"{e['mean_sequence_delta']:+.4f}, 95% interval over sequences [{lo:+.4f}, {hi:+.4f}]; "
                     f"the morphology alone, without the vote: {e['morphology_only_delta_miou']:+.4f}")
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
    for p in report.get("plots", []):
        lines.append(f"\nPlot: {p}")
    return "\n".join(lines) + "\n"
