"""Reports: the paper's Table II and Table I with our rows beside theirs; JSON, CSV, markdown and an SVG plot."""
from __future__ import annotations

import csv
import io
from typing import Any, Dict, List, Sequence

from ascsw.bench.device import host_label
from ascsw.runtime.pipeline import STAGES

BACKBONE = "MobileNetV2"
MODEL_NAMES = {"ascnet": "ASCNet", "deeplabv3plus_mobilenetv2": "DeepLabV3+"}

# The paper's Table I rows for the MobileNetV2 models (RTX 3070, PyTorch, 224x224)
PAPER_TABLE1 = [
    {"model": "DeepLabV3+", "sw": False, "params": "6.8M", "flops_g": 6.34, "latency_ms": 3.7, "fps": 268, "miou": 0.5953},
    {"model": "DeepLabV3+", "sw": True, "params": "6.8M", "flops_g": 6.38, "latency_ms": 3.8, "fps": 266, "miou": 0.6165},
    {"model": "ASC-SW", "sw": True, "params": "6.9M", "flops_g": 6.39, "latency_ms": 4.1, "fps": 245, "miou": 0.7405},
    {"model": "ASCNet", "sw": False, "params": "6.9M", "flops_g": 6.36, "latency_ms": 3.8, "fps": 261, "miou": 0.6220},
]


def _ms(x: Any) -> str:
    return "-" if x is None else f"{x:.2f}"


def table2(rows: Sequence[Dict[str, Any]]) -> str:
    head = ("| Model | Backbone | SW | Resolution | Latency (ms) | Inference FPS | Device | Precision | Runtime / provider "
            "| Source | p99 (ms) | Inference only (ms) |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        lat = r["latency_ms"]
        inf = r.get("inference_ms") or {}
        lines.append(f"| {MODEL_NAMES.get(r['model'], r['model'])} | {r['backbone']} | {'W/' if r['sw'] else 'W/O'} | "
                     f"{r['resolution']} | {_ms(lat.get('median'))} | {r['fps']:.2f} | {r['device']} | {r['precision']} | "
                     f"{r['provider']} | {source_cell(r)} | {_ms(lat.get('p99'))} | {_ms(inf.get('median'))} |")
    return "\n".join(lines)


def source_cell(r: Dict[str, Any]) -> str:
    """'estimated' with the held-out error band that applies to the row: held-out points of networks of the same
    family (by the share of depthwise convolutions) at the same precision, or 'unchecked' without any."""
    b = r.get("error_band")
    if r["source"] != "estimated" or not b:
        return r["source"]
    transferred = f", transferred from {b['transferred_from']}" if b.get("transferred_from") else ""
    if not b.get("points"):
        return f"estimated (unchecked: no held-out {b.get('family', '?')}-family {b.get('precision', '')} point{transferred})"
    return (f"estimated (held-out error, {b.get('family', '?')} family: median {b['median_abs_pct']:.0f}%, max "
            f"{b['max_abs_pct']:.0f}%, {b['points']} pts{transferred})")


def table1(rows: Sequence[Dict[str, Any]], complexity: Dict[str, Any], mean_iou: Dict[Any, float]) -> str:
    lines = ["| Model | SW | Parameters | Backbone | Resolution | FLOPS (G) | Latency (ms) | Inference FPS | Mean IoU | Source |",
             "|" + "---|" * 10]
    for p in PAPER_TABLE1:
        lines.append(f"| {p['model']} | {'W/' if p['sw'] else 'W/O'} | {p['params']} | {BACKBONE} | 224x224 | "
                     f"{p['flops_g']:.2f} | {p['latency_ms']:.1f} | {p['fps']} | {p['miou']:.4f} | paper (RTX 3070) |")
    params = f"{complexity.get('params_paper', 0) / 1e6:.2f}M ({complexity.get('params_used', 0) / 1e6:.2f}M used)"
    flops = complexity.get("flops", 0) / 1e9
    for r in rows:
        if r["source"] != "measured":
            continue
        m = mean_iou.get((r["model"], r["sw"]))
        lines.append(f"| {MODEL_NAMES.get(r['model'], r['model'])}{' (' + r['precision'] + ')'} | "
                     f"{'W/' if r['sw'] else 'W/O'} | {params} | {BACKBONE} | {r['resolution']} | {flops:.2f} | "
                     f"{_ms(r['latency_ms']['median'])} | {r['fps']:.1f} | {'-' if m is None else f'{m:.4f}'} | "
                     f"measured ({r['device']}) |")
    if mean_iou:
        lines.append("\nMean IoU of our rows: the mean per-frame cable IoU from the evaluation file (synthetic oblique "
                     "sequences), the likeliest reading of the paper's column; the 2-class mIoU is in that file.")
    return "\n".join(lines)


def markdown(report: Dict[str, Any]) -> str:
    prov = report["provenance"]
    est = report.get("estimator", {})
    parts = [f"# ascsw-bench: profile {report['profile']}\n",
             f"Date {prov['date']}; host {host_label(prov['host'])}, {prov['host']['cores']} cores, {prov['threads']} "
             f"inference threads; onnxruntime {prov['versions']['onnxruntime']}; bundle {prov['bundle']} "
             f"(sha256 of model.onnx {prov['bundle_sha256'][:12]}...). Camera frames {report['frame_resolution']}, "
             f"network input {report.get('network_input', '?')}.\n"]
    for w in report.get("warnings", []):
        parts.append(f"> warning: {w}\n")
    parts += ["## Table II (edge devices), with our rows\n",
              "Latency is the end-to-end pipeline (preprocess, inference, resize back, SW when W/, projection); "
              "FPS = 1000 / median latency. Rows marked *estimated* were not measured on that device.\n",
              table2(report["rows"]), "\n## Table I layout\n",
              table1(report["rows"], report.get("complexity", {}), report.get("mean_iou", {})),
              "\n## Stages (measured rows, median ms)\n", stage_table(report["rows"])]
    backends = backend_table(report["rows"])
    if backends:
        parts += ["\n## Backends on this machine (interleaved in one run)\n", backends]
    if est:
        parts += ["\n## Estimator\n", "Calibration:\n"]
        for c in est.get("calibration", []):
            if c.get("transferred_from"):
                what = f"transferred from {c['transferred_from']} (unconfirmed on this device)"
            elif c.get("points"):
                what = f"fitted on {c['points']} published points ({c.get('source')})"
            else:
                what = f"{c.get('model')} {c.get('published_ms')} ms ({c.get('source')})"
            extra = f", per-kernel {c['per_kernel_ms']:.3f} ms" if "per_kernel_ms" in c else ""
            extra += f", depthwise efficiency {c['depthwise_efficiency']:.3f}" if "depthwise_efficiency" in c else ""
            extra += f", memory efficiency {c['memory_efficiency']:.2f}" if "memory_efficiency" in c else ""
            parts.append(f"- {c['key']}: compute scale {c['compute_scale']:.3f}{extra}; {what}")
        bands = est.get("bands") or {}
        if bands:
            parts.append("\nHeld-out error bands per family and precision (each published point predicted from a "
                         "fit without it; an estimate quotes its own family's):\n")
            for p, b in sorted(bands.items()):
                parts.append(f"- TensorRT {p}: median |error| {b['median_abs_pct']:.1f}%, max {b['max_abs_pct']:.1f}% "
                             f"over {b['points']} points from {b.get('sources', '?')} sources"
                             + (f" (transferred from {est['transferred_from']}: no held-out point on this device)"
                                if est.get("transferred_from") else ""))
        parts.append("\nHeld-out points:\n")
        if not est.get("held_out"):
            parts.append("- none for this profile: its estimates are unchecked")
        for h in est.get("held_out", []):
            parts.append(f"- {h['model']} {h['runtime']} {h['precision']}"
                         + (f" ({h.get('family', '')} family, {h.get('device', '')}, {h['measure']}, {h['power_mode']})"
                            if "measure" in h else "")
                         + f": predicted {h['predicted_ms']:.2f} ms, published {h['published_ms']} ms, error "
                         f"{h['error_pct']:+.1f}% ({h['source']})")
    return "\n".join(parts) + "\n"


def backend_table(rows: Sequence[Dict[str, Any]]) -> str:
    """Median pipeline and inference per backend for each precision and SW mode, with the ratio to onnxruntime."""
    measured = [r for r in rows if r["source"] == "measured" and r.get("backend")]
    if len({r["backend"] for r in measured}) < 2:
        return ""
    lines = ["| precision | SW | backend (computes in) | pipeline p50 (ms) | p99 | inference p50 (ms) | speed-up vs "
             "onnxruntime (pipeline / inference) |", "|" + "---|" * 7]
    for r in measured:
        base = next((b for b in measured if b["backend"] == "onnxruntime" and b["precision"] == r["precision"]
                     and b["sw"] == r["sw"]), None)
        ratio = "-" if base is None else (f"{base['latency_ms']['median'] / r['latency_ms']['median']:.2f}x / "
                                         f"{base['inference_ms']['median'] / r['inference_ms']['median']:.2f}x")
        lines.append(f"| {r['precision']} | {'W/' if r['sw'] else 'W/O'} | {r['backend']} ({r.get('inference_precision')}) | "
                     f"{_ms(r['latency_ms']['median'])} | {_ms(r['latency_ms'].get('p99'))} | "
                     f"{_ms(r['inference_ms']['median'])} | {ratio} |")
    return "\n".join(lines)


def stage_table(rows: Sequence[Dict[str, Any]]) -> str:
    stages = STAGES
    lines = ["| backend | precision | SW | " + " | ".join(stages) + " | session create (ms) | first inference (ms) | "
             "power, input rail W (mean / peak) | FPS per W |",
             "|" + "---|" * (len(stages) + 7)]
    for r in rows:
        if r["source"] != "measured":
            continue
        s = r["stages_ms"]
        lines.append(f"| {r.get('backend', 'onnxruntime')} | {r['precision']} | {'W/' if r['sw'] else 'W/O'} | "
                     + " | ".join(_ms(s[k].get("median")) if s.get(k) else "-" for k in stages)
                     + f" | {r.get('session_create_ms', 0):.0f} | {r.get('first_inference_ms', 0):.0f} | "
                     + power_cells(r.get("power")) + " |")
    return "\n".join(lines)


def power_cells(power) -> str:
    if not power or not power.get("measured"):
        return "not measured | not measured"
    rail = power["rails"].get(power.get("input_rail") or "", {})
    w = f"{rail['mean_w']:.2f} / {rail['peak_w']:.2f} ({power['input_rail']})" if rail else "-"
    return f"{w} | {power['fps_per_watt']:.1f}" if "fps_per_watt" in power else f"{w} | -"


def to_csv(rows: Sequence[Dict[str, Any]]) -> str:
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow(["model", "backbone", "sw", "resolution", "precision", "provider", "device", "source", "median_ms",
                "mean_ms", "p90_ms", "p95_ms", "p99_ms", "fps"])
    for r in rows:
        lat = r["latency_ms"]
        w.writerow([r["model"], r["backbone"], r["sw"], r["resolution"], r["precision"], r["provider"], r["device"],
                    r["source"]] + [lat.get(k) for k in ("median", "mean", "p90", "p95", "p99")] + [round(r["fps"], 3)])
    return buf.getvalue()


def stage_svg(rows: Sequence[Dict[str, Any]], title: str) -> str:
    """Stacked horizontal bars of median stage latency per row (dependency-free SVG)."""
    stages = STAGES[:-1]  # stacked: every stage but the total
    colours = ("#4e79a7", "#f28e2b", "#59a14f", "#e15759", "#76b7b2")
    bars: List[tuple] = []
    for r in rows:
        if r.get("stages_ms"):
            label = f"{r['precision']} {'W/' if r['sw'] else 'W/O'} SW ({r['source']}, {r['provider']})"
            bars.append((label, [(r["stages_ms"].get(s) or {}).get("median", 0.0) or 0.0 for s in stages]))
    width, left, bar_h, top = 900, 330, 22, 50
    scale = (width - left - 60) / max([sum(v) for _, v in bars] + [1e-9])
    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{top + bar_h * 1.6 * len(bars) + 70}" '
           'font-family="sans-serif" font-size="12">', f'<text x="10" y="20" font-size="15">{title}</text>']
    for i, (label, vals) in enumerate(bars):
        y = top + i * bar_h * 1.6
        out.append(f'<text x="10" y="{y + 15}">{label}</text>')
        x = left
        for v, c, s in zip(vals, colours, stages):
            out.append(f'<rect x="{x:.1f}" y="{y}" width="{v * scale:.1f}" height="{bar_h}" fill="{c}"><title>{s} {v:.2f} ms</title></rect>')
            x += v * scale
        out.append(f'<text x="{x + 5:.1f}" y="{y + 15}">{sum(vals):.2f} ms</text>')
    ly = top + len(bars) * bar_h * 1.6 + 20
    for j, (c, s) in enumerate(zip(colours, stages)):
        out.append(f'<rect x="{10 + j * 150}" y="{ly}" width="12" height="12" fill="{c}"/>'
                   f'<text x="{26 + j * 150}" y="{ly + 11}">{s}</text>')
    out.append("</svg>")
    return "\n".join(out)
