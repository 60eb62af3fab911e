"""The estimator's leave-one-out table: each published Orin Nano TensorRT point predicted from a fit without it.

Also the spread where two sources measured the same model, precision and power mode differently (the floor of
what any estimate can promise), and the estimate for the bundled ASCNet. Regenerate the graphs first when the
architectures change (python -m benchmarks.make_reference_graphs). Run: python -m benchmarks.estimator_loo
Writes benchmarks/results/estimator_loo.md and .json.
"""
import datetime
import json
from pathlib import Path

import numpy as np

from ascsw.bench import estimate
from ascsw.profiles import load_profile

OUT = Path(__file__).resolve().parent / "results"


def main():
    profile = load_profile("orin-nano")
    rows = estimate.leave_one_out(profile)
    est = estimate.Estimator(profile)
    est.calibrate()
    points = estimate.published_points()
    # the same model and precision at the same clock, timed by two sources (GPU compute vs framework/host)
    spread = []
    for p in points:
        for q in points:
            if p["id"] < q["id"] and p["model"] == q["model"] and p["precision"] == q["precision"] and \
                    p["gpu_clock_mhz"] == q["gpu_clock_mhz"] and p["measure"] != q["measure"]:
                spread.append({"a": p["id"], "b": q["id"], "a_ms": p["latency_ms"], "b_ms": q["latency_ms"],
                               "difference_pct": 100 * (q["latency_ms"] - p["latency_ms"]) / p["latency_ms"]})
    graphs = estimate.reference_graphs()
    ascnet = {p: est.predict(graphs["ascnet"]["nodes"], "tensorrt", p, estimate.io_bytes_of((224, 224)))
              for p in ("fp32", "fp16", "int8")}
    record = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "fit": {p: {"compute_scale": s, "per_kernel_ms": L} for p, (s, L) in est.tensorrt.items()},
              "leave_one_out": rows, "bands": est.bands, "spread": spread, "ascnet_224_maxn_super_ms": ascnet}
    (OUT / "estimator_loo.json").write_text(json.dumps(record, indent=2))
    fp = [abs(r["error_pct"]) for r in rows if r["precision"] in ("fp16", "int8")]
    lines = ["# TensorRT estimator on Jetson Orin Nano 8 GB: leave-one-out\n",
             f"{record['date']}. Each point is predicted from the parameters fitted on the other points of its precision "
             "(ascsw/bench/estimate.py, points in ascsw/bench/published_points.json).\n",
             "| point | model | precision | timed | power mode | published (ms) | predicted (ms) | error |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['id']} | {r['model']} | {r['precision']} | {r['measure']} | {r['power_mode']} | "
                     f"{r['published_ms']:.2f} | {r['predicted_ms']:.2f} | {r['error_pct']:+.1f}% |")
    lines.append(f"\nfp16 and int8 together: {len(fp)} held-out points, median |error| {np.median(fp):.1f}%, max "
                 f"{max(fp):.1f}% (targets: 15% and 30%).")
    for p, b in sorted(est.bands.items()):
        lines.append(f"- {p}: median {b['median_abs_pct']:.1f}%, max {b['max_abs_pct']:.1f}% over {b['points']} points")
    lines.append("\nWhere two sources timed the same model and precision at the same GPU clock differently:\n")
    for s in spread:
        lines.append(f"- {s['a']} {s['a_ms']} ms vs {s['b']} {s['b_ms']} ms: {s['difference_pct']:+.1f}%")
    lines.append("\nFitted parameters: " + "; ".join(f"{p}: compute scale {v['compute_scale']:.3f}, per kernel "
                                                       f"{v['per_kernel_ms'] * 1000:.0f} us" for p, v in record["fit"].items()))
    lines.append("\nBundled ASCNet at 224x224 on Orin Nano 8 GB (MAXN_SUPER), TensorRT inference with host copies: "
                 + ", ".join(f"{p} {v:.2f} ms" for p, v in ascnet.items()))
    (OUT / "estimator_loo.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
