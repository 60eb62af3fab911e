"""Re-make a recorded ascsw-bench report's estimated rows with the current estimator; its measured rows stay.

An estimated row is the estimator's inference for the bundle's graph plus the recorded run's own host CPU stages
(their medians times the profile's cpu_slowdown_vs_host), so recomputing it needs the recorded report and the
same bundle (checked by the sha256 of its model.onnx), not another measurement on a shared machine. The rows are
made by the functions ascsw-bench uses (ascsw.bench.estimate.device_pipeline, the same percentile spread);
the report's .md, .json, .csv and _stages.svg are rewritten in place, the JSON saying when and how.
Run: python -m benchmarks.reestimate_bench benchmarks/results/bench_orin-nano.json --bundle DIR [...]
"""
import argparse
import datetime
import json
import sys
from pathlib import Path

from ascsw.bench import estimate
from ascsw.bench import report as rep
from ascsw.errors import AscswError
from ascsw.fsutil import atomic_file
from ascsw.profiles import load_profile
from ascsw.runtime.bundle import Bundle
from ascsw.runtime.stats import fps


def reestimate(report: dict, bundle: Bundle) -> dict:
    sha = bundle.files["model.onnx"].sha256
    if sha != report["provenance"]["bundle_sha256"]:
        raise AscswError(f"{bundle.root}: model.onnx sha256 {sha[:12]}... is not the recorded report's "
                         f"{report['provenance']['bundle_sha256'][:12]}...: not the bundle it measured")
    profile = load_profile(report["profile"])
    est = estimate.calibrated(profile)
    nodes = list(bundle.manifest.graph_cost)
    meta = bundle.manifest.metadata
    measured = [r for r in report["rows"] if r["source"] == "measured"]
    base = next((r for r in measured if r["sw"]), measured[0])
    spread = {q: base["latency_ms"][q] / base["latency_ms"]["median"] for q in ("mean", "p90", "p95", "p99")}
    for r in report["rows"]:
        if r["source"] != "estimated":
            continue
        runtime = "tensorrt" if r["provider"].startswith("TensorRT") else "pytorch"
        e = estimate.device_pipeline(est, nodes, runtime, r["precision"], base["stages_ms"], r["sw"],
                                     estimate.io_bytes_of(meta.input_size, len(meta.classes)))
        if e is None:
            raise AscswError(f"the estimator no longer estimates {runtime} {r['precision']} on {profile.name}")
        r["latency_ms"] = {"median": e["total_ms"], **{q: e["total_ms"] * f for q, f in spread.items()}}
        r["fps"] = fps(r["latency_ms"])
        r["inference_ms"] = {"median": e["inference_ms"]}
        r["stages_ms"] = {s: {"median": v} for s, v in e["stages_ms"].items()}
        r["error_band"] = e["error_band"]
        r["note"] = e["note"] + "; percentiles: host dispersion applied"
    report["estimator"] = {"calibration": est.calibration, "held_out": est.held_out, "bands": est.bands,
                           "transferred_from": est.transferred_from, "kind_efficiency": estimate.KIND_EFFICIENCY,
                           "other_efficiency": estimate.OTHER_EFFICIENCY,
                           "memory_efficiency": estimate.MEMORY_EFFICIENCY}
    report["provenance"]["estimated_rows_remade"] = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "how": "python -m benchmarks.reestimate_bench: the current estimator on the recorded run's host stages"}
    return report


def write(report: dict, json_path: Path) -> None:
    mean_iou = {(m["model"], m["sw"]): m["mean_frame_cable_iou"] for m in report.get("mean_iou", [])}
    texts = {".md": rep.markdown({**report, "mean_iou": mean_iou}), ".csv": rep.to_csv(report["rows"]),
             ".json": json.dumps(report, indent=2, default=str)}
    stem = json_path.with_suffix("")
    for suffix, text in texts.items():
        with atomic_file(stem.with_suffix(suffix), force=True) as tmp:
            tmp.write_text(text)
    with atomic_file(Path(f"{stem}_stages.svg"), force=True) as tmp:
        tmp.write_text(rep.stage_svg(report["rows"], f"ascsw-bench {report['profile']}: median stage latency (ms)"))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("reports", nargs="+", type=Path, help="recorded ascsw-bench JSON reports")
    p.add_argument("--bundle", action="append", required=True,
                   help="the bundle(s) the reports measured (matched by model.onnx's sha256)")
    args = p.parse_args(argv)
    try:
        bundles = {}
        for b in args.bundle:
            bundle = Bundle(b)
            bundles[bundle.files["model.onnx"].sha256] = bundle
        for path in args.reports:
            report = json.loads(path.read_text())
            bundle = bundles.get(report["provenance"]["bundle_sha256"])
            if bundle is None:
                raise AscswError(f"{path}: none of --bundle {' '.join(args.bundle)} is the bundle it measured")
            write(reestimate(report, bundle), path)
            for r in report["rows"]:
                if r["source"] == "estimated":
                    print(f"{path.name}: {r['provider']} {r['precision']} {'W/' if r['sw'] else 'W/O'} SW: inference "
                          f"{r['inference_ms']['median']:.2f} ms, pipeline {r['latency_ms']['median']:.2f} ms; "
                          f"{rep.source_cell(r)}")
    except AscswError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
