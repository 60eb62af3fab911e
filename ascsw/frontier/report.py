"""The frontier's outputs: markdown table, JSON, CSV and the plot (accuracy against device latency)."""
from __future__ import annotations

import csv
import io
import json
from typing import Any, Dict, Optional


def _sw(sw: Optional[Dict[str, Any]]) -> str:
    if not sw:
        return "off"
    return f"({sw['kernel'][0]},{sw['kernel'][1]})/{sw['window']}/{sw['tolerance']}" + (
        f"/{sw['match_distance']:g} px" if sw.get("match_distance") else "")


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
             f"{report['checkpoint']['sha256'][:12]}...); host {host['cpu']} ({host['cores']} cores, "
             f"{report['threads']} inference threads{_measured_where(report)}). Command: `{report['command']}`\n",
             f"Validation (chooses SW and the recommendation): {d['validation']['path']}, {d['validation']['sequences']} "
             f"sequences, {d['validation']['frames']} frames. Test (reported only): {d['test']['path']}, "
             f"{d['test']['sequences']} sequences, {d['test']['frames']} frames. Camera {report['camera'][0]}x"
             f"{report['camera'][1]}.\n",
             f"**Recommended** (budget {report['budget_ms']:g} ms, {report['budget_source']}): {rec['note']}\n",
             f"Rule: {rec.get('rule', '')}. The previous rule ({(rec.get('previous_rule') or {}).get('rule', '-')}) "
             f"picks {(rec.get('previous_rule') or {}).get('point') or 'nothing'}.\n",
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


CSV_FIELDS = ("label", "input_h", "input_w", "resize", "precision", "backend", "sw", "cable_iou", "miou",
              "validation_cable_iou", "validation_miou", "sw_delta_miou", "sw_interval_low", "sw_interval_high",
              "host_median_ms", "host_p99_ms", "device_median_ms", "device_upper_edge_ms", "device_source", "fps",
              "pareto")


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
                    _edge(r), r["device_latency_ms"]["source"], r["fps"], r["pareto"]])
    return buf.getvalue()


def to_json(report: Dict[str, Any]) -> str:
    return json.dumps(report, indent=2, default=str)


def plot(report: Dict[str, Any], path: str) -> Optional[str]:
    """Test cable IoU against device pipeline latency, one series per precision/backend (SW off: hollow, on:
    filled; letterboxed points as squares), Pareto points ringed, the budget and the paper's 224x224 marked."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(8.5, 5.2))
    series = sorted({(r["precision"], r["backend"]) for r in report["rows"]})
    colours = ["#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2", "#edc948"]
    for (precision, backend), c in zip(series, colours):
        for sw_on in (False, True):
            pts = [r for r in report["rows"] if r["precision"] == precision and r["backend"] == backend
                   and bool(r["sw"]) == sw_on]
            if not pts:
                continue
            style = dict(color=c, markerfacecolor=c if sw_on else "white", markersize=7)
            line = sorted((r for r in pts if r["resize"] == "stretch"), key=lambda r: r["input_size"][0] * r["input_size"][1])
            ax.plot([r["device_latency_ms"]["median"] for r in line], [r["cable_iou"] for r in line],
                    linestyle="-" if sw_on else ":", marker="o", label=f"{precision} {backend}, SW {'on' if sw_on else 'off'}",
                    **style)
            boxed = [r for r in pts if r["resize"] != "stretch"]
            if boxed:
                ax.plot([r["device_latency_ms"]["median"] for r in boxed], [r["cable_iou"] for r in boxed], linestyle="",
                        marker="s", **style)
    # sizes are labelled along one series (the recommendation's, else the first): a label on every point
    # overprints its neighbours
    along = report["recommended"].get("row") or report["rows"][0]
    for r in report["rows"]:
        if (r["precision"], r["backend"], bool(r["sw"])) == (along["precision"], along["backend"], bool(along["sw"])):
            ax.annotate(f"{r['input_size'][0]}x{r['input_size'][1]}" + (" letterbox" if r["resize"] == "letterbox"
                                                                         else ""),
                        (r["device_latency_ms"]["median"], r["cable_iou"]), fontsize=8, xytext=(6, -10),
                        textcoords="offset points")
    par = [r for r in report["rows"] if r["pareto"]]
    ax.scatter([r["device_latency_ms"]["median"] for r in par], [r["cable_iou"] for r in par], s=180,
               facecolors="none", edgecolors="black", linewidths=1.2, label="Pareto")
    paper = [r for r in report["rows"] if r["paper_point"]]
    if paper:
        p = min(paper, key=lambda r: r["device_latency_ms"]["median"])
        ax.annotate("paper's 224x224", (p["device_latency_ms"]["median"], p["cable_iou"]), xytext=(24, -34),
                    textcoords="offset points", arrowprops={"arrowstyle": "->"}, fontsize=8)
    title = f"ascsw-frontier: {report['checkpoint']['name']} on {report['profile']}"
    if report["budget_ms"] <= 1.5 * max(r["device_latency_ms"]["median"] for r in report["rows"]):
        ax.axvline(report["budget_ms"], color="grey", linestyle="--", label=f"budget {report['budget_ms']:g} ms")
    else:  # a budget line far right of every point would squash them against the left edge
        title += f" (budget {report['budget_ms']:g} ms: every point fits)"
    rec = report["recommended"].get("row")
    if rec:
        ax.scatter([rec["device_latency_ms"]["median"]], [rec["cable_iou"]], marker="*", s=260, color="gold",
                   edgecolors="black", zorder=5, label="recommended")
    source = {r["device_latency_ms"]["source"] for r in report["rows"]}
    ax.set_xlabel(f"device pipeline latency, median (ms, {'/'.join(sorted(source))}) on {report['device']}")
    ax.set_ylabel("test cable IoU")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
