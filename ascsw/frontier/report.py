"""The frontier's outputs: markdown table, JSON, CSV and the plot (accuracy against device latency)."""
from __future__ import annotations

import csv
import io
import json
from typing import Any, Dict, List, Optional

from ascsw.bench.device import host_label


def _sw(sw: Optional[Dict[str, Any]]) -> str:
    from ascsw.evaluation.scoring import votes

    if not sw:
        return "off"
    if not votes(sw):
        return f"erosion only ({sw['kernel'][0]},{sw['kernel'][1]}), no vote"
    return f"({sw['kernel'][0]},{sw['kernel'][1]})/{sw['window']}/{sw['tolerance']}" + (
        f"/{sw['match_distance']:g} px" if sw.get("match_distance") else "")


def _f(v: Optional[float], digits: int = 3) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def _effect(r: Dict[str, Any]) -> str:
    e = (r.get("sw_effect") or {}).get("test")
    if not e:
        return "-"
    lo, hi = e["interval_95"]
    return f"{e['delta_miou']:+.4f} [{lo:+.3f}, {hi:+.3f}] {e['sequences_improved']}/{e['sequences']}"


def _measured_where(report: Dict[str, Any]) -> str:
    where = report.get("latency_measured_on", "local")
    return "" if where == "local" else f"; host latency measured on cluster host {where}"


def _edge(r: Dict[str, Any]) -> str:
    from ascsw.frontier.recommend import upper_edge

    edge, kind = upper_edge(r)
    return {"band": lambda: f"{edge:.1f}", "nearest": lambda: f"{edge:.1f} (own band unchecked: nearest)",
            "measured": lambda: "measured"}.get(kind, lambda: "unchecked")()


def _noise(n: Optional[Dict[str, Any]]) -> str:
    """The row's validation cable IoU minus the best's, with its resampled interval; '(within)' inside the noise."""
    if not n:
        return "-"
    interval = f" [{n['interval_95'][0]:+.3f}, {n['interval_95'][1]:+.3f}]" if n.get("interval_95") else ""
    return f"{n['delta']:+.3f}{interval}" + (" (within)" if n["within"] else "")


def markdown(report: Dict[str, Any]) -> str:
    d = report["data"]
    rec = report["recommended"]
    host = report["host"]
    lines = [f"# ascsw-frontier: profile {report['profile']} ({report['device']})\n",
             f"Date {report['date']}; checkpoint {report['checkpoint']['name']} (sha256 "
             f"{report['checkpoint']['sha256'][:12]}...); host {host_label(host)}, {host['cores']} cores, "
             f"{report['threads']} inference threads{_measured_where(report)}. Command: `{report['command']}`\n",
             f"Validation (chooses SW and the recommendation): {d['validation']['path']}, {d['validation']['sequences']} "
             f"sequences, {d['validation']['frames']} frames. Test (reported only): {d['test']['path']}, "
             f"{d['test']['sequences']} sequences, {d['test']['frames']} frames. Camera {report['camera'][0]}x"
             f"{report['camera'][1]}.\n",
             f"Objective (profile {report['profile']} `[objective]`{_objective_source(report)}): "
             f"{(report.get('objective') or {}).get('rule', 'cable IoU')}. SW per point: "
             f"{(report.get('sw_grid') or {}).get('rule', '-')}.\n",
             f"**Recommended** (budget {report['budget_ms']:g} ms, {report['budget_source']}): {rec['note']}\n",
             f"Rule: {rec.get('rule', '')}. The previous rule ({(rec.get('previous_rule') or {}).get('rule', '-')}) "
             f"picks {(rec.get('previous_rule') or {}).get('point') or 'nothing'}"
             + (f"; by validation cable IoU ({rec['by_iou']['rule']}): {rec['by_iou']['point'] or 'nothing'}"
                if rec.get("by_iou") else "") + ".\n",
             "| point | input | resize | precision | backend | SW (kernel/window/tolerance/match) | test cable IoU | "
             "test mIoU | validation cable IoU | SW effect on test mIoU [95%] improved/sequences | host pipeline ms "
             "(p50 / p99) | device pipeline ms (p50) | device ms at the band's upper edge | validation IoU - best "
             "[95%] | device FPS | source | Pareto |",
             "|" + "---|" * 17]
    noise = rec.get("noise") or {}
    for r in report["rows"]:
        dl = r["device_latency_ms"]
        mark = " **(paper's size)**" if r["paper_point"] else ""
        lines.append(f"| {r['label']}{mark} | {r['input_size'][0]}x{r['input_size'][1]} | {r['resize']} | "
                     f"{r['precision']} | {r['backend']} | {_sw(r['sw'])} | {r['cable_iou']:.4f} | {r['miou']:.4f} | "
                     f"{r['validation']['cable_iou']:.4f} | {_effect(r)} | {r['latency_ms']['median']:.1f} / "
                     f"{r['latency_ms']['p99']:.1f} | {dl['median']:.1f} | {_edge(r)} | {_noise(noise.get(r['label']))} | "
                     f"{r['fps']:.1f} | {dl['source']} | {'yes' if r['pareto'] else ''} |")
    lines += robot_lines(report)
    lines += ["", "Accuracy is measured on this host with onnxruntime; each row says which artifact stood for its "
              "precision (`accuracy_from` in the JSON). Device latency is the device's pipeline: "
              + ("measured there." if report["on_target"] else
                 "estimated TensorRT inference from the exported graph plus the host's CPU stages scaled by the "
                 "profile's cpu_slowdown_vs_host (see ascsw-bench for the estimator's held-out checks)."
                 if report["profile"] != "host" else "measured on this host."),
              "Pareto: no other point is at least as accurate on test and at least as fast on the device. "
              "The recommendation uses validation accuracy only. The upper edge: the estimated inference times "
              "(1 + the max held-out error of networks of its family at its precision) plus the CPU stages; "
              "'unchecked' where no such network was held out.", ""]
    return "\n".join(lines) + "\n"


def _objective_source(report: Dict[str, Any]) -> str:
    return ", kind overridden by --objective" if report.get("objective_overridden") else ""


def _within(n: Optional[Dict[str, Any]], digits: int) -> str:
    if not n:
        return "-"
    interval = f" [{n['interval_95'][0]:+.{digits}f}, {n['interval_95'][1]:+.{digits}f}]" if n.get("interval_95") else ""
    return f"{n['delta']:+.{digits}f}{interval}" + (" (within)" if n["within"] else "")


def robot_lines(report: Dict[str, Any]) -> List[str]:
    """The obstacle metrics per point beside its cable IoU (where the data have depth and intrinsics), what each
    point's SW choice was and why, and the noise the robot recommendation was chosen within."""
    rows = [r for r in report["rows"] if r.get("obstacles")]
    lines: List[str] = []
    for note in report.get("obstacle_notes") or []:
        lines.append(f"\nNote: {note}")
    if not rows:
        return lines
    obj = report.get("objective") or {}
    near = (obj.get("obstacles") or {}).get("near_m", 2.0)
    metric = obj.get("phantom_metric", "phantom_cells_per_frame")
    rec = report["recommended"]
    rn, pn = rec.get("recall_noise") or {}, rec.get("phantom_noise") or {}
    bands = list(rows[0]["obstacles"]["recall_by_band"])
    lines += ["", "## What the robot gets, per point (test sequences; validation where marked)\n",
              "Obstacle metrics (ascsw.evaluation.obstacles; README \"What the robot gets\"): the filtered mask through "
              "the robot's depth projector (2 cm voxels), matched on the floor within "
              f"{(obj.get('obstacles') or {}).get('tolerance_m', 0.1):g} m to each cable's own points. (n): (cable, frame) "
              "pairs in view.\n",
              f"| point | SW | test cable IoU | test recall within {near:g} m (n) | " +
              " | ".join(f"test recall {b}" for b in bands) + " | test voxel precision | test phantom cells / frame | "
              "test phantom obstacles / frame | test frames with a phantom | longest phantom (frames) | "
              f"validation recall within {near:g} m | validation {metric} | validation recall - best [95%] | "
              f"validation {metric} - fewest [95%] |",
              "|" + "---|" * (13 + len(bands))]
    for r in rows:
        o, vo = r["obstacles"], (r["validation"].get("obstacles") or {})
        lines.append(f"| {r['label']} | {_sw(r['sw'])} | {r['cable_iou']:.4f} | {_f(o['near_recall'])} ({o['near_in_view']}) | "
                     + " | ".join(_f(o["recall_by_band"].get(b)) for b in bands) +
                     f" | {_f(o['voxel_precision'])} | {_f(o['phantom_cells_per_frame'], 1)} | "
                     f"{_f(o['phantom_obstacles_per_frame'], 2)} | {_f(o['phantom_frame_rate'])} | "
                     f"{o['phantom_duration_max'] if o.get('phantom_duration_max') is not None else '-'} | "
                     f"{_f(vo.get('near_recall'))} | {_f(vo.get(metric), 2)} | {_within(rn.get(r['label']), 3)} | "
                     f"{_within(pn.get(r['label']), 2)} |")
    lines.append("\nSW per point, chosen on validation:\n")
    seen = set()
    for r in report["rows"]:
        key = r["label"].rsplit(" SW", 1)[0].rsplit(" erosion", 1)[0]
        choice = r.get("sw_choice") or {}
        if key in seen or not choice:
            continue
        seen.add(key)
        lines.append(f"- {key}: {choice.get('note', '-')}" + (f" ({choice['objective_unavailable']})"
                                                             if choice.get("objective_unavailable") else ""))
    effects = [r for r in report["rows"] if ((r.get("sw_effect") or {}).get("test") or {}).get("obstacles")]
    if effects:
        lines += ["", "SW effect on the test sequences, per point (mean per-sequence change [95% interval]; against "
                      "the objective: whether the test sequences would have let it be chosen, reported only):\n",
                  f"| point | SW | recall within {near:g} m | {metric} | frames with a phantom | 2-class mIoU | "
                  "against the objective on test |", "|---|---|---|---|---|---|---|"]
        for r in effects:
            e = r["sw_effect"]["test"]
            cells = []
            for m in ("near_recall", metric, "phantom_frame_rate"):
                x = e["obstacles"][m]
                lo, hi = x["interval_95"]
                cells.append("-" if x["mean_sequence_delta"] is None else
                             f"{x['mean_sequence_delta']:+.3f} [{lo:+.3f}, {hi:+.3f}]")
            meets = e.get("meets_objective")
            lines.append(f"| {r['label']} | {_sw(r['sw'])} | " + " | ".join(cells) +
                         f" | {e['delta_miou']:+.4f} [{e['interval_95'][0]:+.3f}, {e['interval_95'][1]:+.3f}] | "
                         + ("-" if meets is None else "meets it" if meets["eligible"] else
                            "does not: " + "; ".join(meets["reasons"])) + " |")
    return lines


CSV_FIELDS = ("label", "input_h", "input_w", "resize", "precision", "backend", "sw", "cable_iou", "miou",
              "validation_cable_iou", "validation_miou", "sw_delta_miou", "sw_interval_low", "sw_interval_high",
              "host_median_ms", "host_p99_ms", "device_median_ms", "device_upper_edge_ms", "device_source", "fps",
              "pareto", "near_recall", "phantom_cells_per_frame", "phantom_frame_rate", "voxel_precision",
              "validation_near_recall", "validation_phantom_cells_per_frame")


def to_csv(report: Dict[str, Any]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(CSV_FIELDS)
    for r in report["rows"]:
        e = (r.get("sw_effect") or {}).get("test") or {}
        w.writerow([r["label"], r["input_size"][0], r["input_size"][1], r["resize"], r["precision"], r["backend"],
                    _sw(r["sw"]), r["cable_iou"], r["miou"], r["validation"]["cable_iou"], r["validation"]["miou"],
                    e.get("delta_miou"), (e.get("interval_95") or [None])[0], (e.get("interval_95") or [None, None])[1],
                    r["latency_ms"]["median"], r["latency_ms"]["p99"], r["device_latency_ms"]["median"],
                    _edge(r), r["device_latency_ms"]["source"], r["fps"], r["pareto"]] +
                   [(r.get("obstacles") or {}).get(k) for k in ("near_recall", "phantom_cells_per_frame",
                                                                "phantom_frame_rate", "voxel_precision")] +
                   [(r["validation"].get("obstacles") or {}).get(k) for k in ("near_recall", "phantom_cells_per_frame")])
    return buf.getvalue()


def to_json(report: Dict[str, Any]) -> str:
    return json.dumps(report, indent=2, default=str)


def plot(report: Dict[str, Any], path: str) -> Optional[str]:
    """Test cable IoU against device pipeline latency, one series per precision/backend (SW off: hollow, on:
    filled; letterboxed points as squares), Pareto points ringed, the budget and the paper's 224x224 marked; where
    the data have obstacle metrics, two more panels beside it: test recall within the near range and the
    objective's phantom measure against the same latency."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    obj = report.get("objective") or {}
    near = (obj.get("obstacles") or {}).get("near_m", 2.0)
    metric = obj.get("phantom_metric", "phantom_cells_per_frame")
    panels = [("test cable IoU", lambda r: r["cable_iou"])]
    if all(r.get("obstacles") for r in report["rows"]):
        panels += [(f"test cable recall within {near:g} m", lambda r: r["obstacles"]["near_recall"]),
                   (f"test {metric.replace('_', ' ')} (fewer is better)", lambda r: r["obstacles"][metric])]
    fig, axes = plt.subplots(1, len(panels), figsize=(8.5 if len(panels) == 1 else 6.2 * len(panels), 5.2))
    axes = list(axes) if len(panels) > 1 else [axes]
    series = sorted({(r["precision"], r["backend"]) for r in report["rows"]})
    colours = ["#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948"]
    rec = report["recommended"].get("row")
    source = {r["device_latency_ms"]["source"] for r in report["rows"]}
    fits = report["budget_ms"] <= 1.5 * max(r["device_latency_ms"]["median"] for r in report["rows"])
    for n, (ax, (ylabel, y)) in enumerate(zip(axes, panels)):
        rows = [r for r in report["rows"] if y(r) is not None]
        for (precision, backend), c in zip(series, colours):
            for kind, fill, line_style in (("off", "white", ":"), ("sw", c, "-"), ("erosion only", "#dddddd", "--")):
                pts = [r for r in rows if r["precision"] == precision and r["backend"] == backend
                       and r.get("sw_kind", "sw" if r["sw"] else "off") == kind]
                if not pts:
                    continue
                style = dict(color=c, markerfacecolor=fill, markersize=7)
                line = sorted((r for r in pts if r["resize"] == "stretch"), key=lambda r: r["input_size"][0] * r["input_size"][1])
                ax.plot([r["device_latency_ms"]["median"] for r in line], [y(r) for r in line], linestyle=line_style,
                        marker="o" if kind != "erosion only" else "D",
                        label=f"{precision} {backend}, {'SW ' + kind if kind != 'erosion only' else kind}", **style)
                boxed = [r for r in pts if r["resize"] != "stretch"]
                if boxed:
                    ax.plot([r["device_latency_ms"]["median"] for r in boxed], [y(r) for r in boxed], linestyle="",
                            marker="s", **style)
        # sizes are labelled along one series (the recommendation's, else the first): a label on every point
        # overprints its neighbours
        along = rec or rows[0]
        for r in rows:
            if (r["precision"], r["backend"], r.get("sw_kind")) == (along["precision"], along["backend"],
                                                                   along.get("sw_kind")):
                ax.annotate(f"{r['input_size'][0]}x{r['input_size'][1]}" + (" letterbox" if r["resize"] == "letterbox"
                                                                             else ""),
                            (r["device_latency_ms"]["median"], y(r)), fontsize=8, xytext=(6, -10),
                            textcoords="offset points")
        if n == 0:
            par = [r for r in rows if r["pareto"]]
            ax.scatter([r["device_latency_ms"]["median"] for r in par], [y(r) for r in par], s=180,
                       facecolors="none", edgecolors="black", linewidths=1.2, label="Pareto (test cable IoU)")
            paper = [r for r in rows if r["paper_point"]]
            if paper:
                p = min(paper, key=lambda r: r["device_latency_ms"]["median"])
                ax.annotate("paper's 224x224", (p["device_latency_ms"]["median"], y(p)), xytext=(30, 24),
                            textcoords="offset points", arrowprops={"arrowstyle": "->"}, fontsize=8)
        if fits:
            ax.axvline(report["budget_ms"], color="grey", linestyle="--", label=f"budget {report['budget_ms']:g} ms")
        if rec and y(rec) is not None:
            ax.scatter([rec["device_latency_ms"]["median"]], [y(rec)], marker="*", s=260, color="gold",
                       edgecolors="black", zorder=5, label="recommended")
        ax.set_xlabel(f"device pipeline latency, median (ms, {'/'.join(sorted(source))}) on {report['device']}")
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right" if n < 2 else "best")
    title = f"ascsw-frontier: {report['checkpoint']['name']} on {report['profile']}"
    if not fits:  # a budget line far right of every point would squash them against the left edge
        title += f" (budget {report['budget_ms']:g} ms: every point fits)"
    fig.suptitle(title + (f"; recommended by {report['recommended'].get('objective', 'iou')}"
                          if len(panels) > 1 else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
