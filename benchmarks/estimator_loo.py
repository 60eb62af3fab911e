"""The estimator's held-out tables: each published Jetson Orin TensorRT point predicted from fits without it.

Three ways to hold out: the point alone (the band an estimate quotes), its whole source (another lab's setup),
its whole family (a network unlike every fitted one: what the dense-only fit did to depthwise networks). Per
family (the likeness measure of ascsw.bench.estimate.family) and per source, against the targets (depthwise
family: >= 8 points from >= 2 sources, median <= 15%, max <= 35%; dense: median <= 10%). Also the spread where
two sources timed the same model, precision and clock, where the time of the fitted model goes for a few
networks, and the bundled ASCNet's estimates at 224x224 and 480x640 with the band each quotes. Regenerate the
graphs first when the architectures change (python -m benchmarks.make_reference_graphs).
Run: python -m benchmarks.estimator_loo   (writes benchmarks/results/estimator_loo.md, .json and .png)
"""
import datetime
import json

import numpy as np

from ascsw.bench import estimate
from ascsw.profiles import load_profile
from benchmarks.common import arguments, quick, results_dir, shipped, sized

TARGETS = {"depthwise": {"points": 8, "sources": 2, "median": 15.0, "max": 35.0}, "dense": {"median": 10.0}}


def summarise(rows):
    out = {}
    for fam in sorted({r["family"] for r in rows}):
        fr = [r for r in rows if r["family"] == fam]
        errs = [abs(r["error_pct"]) for r in fr]
        out[fam] = {"points": len(fr), "sources": len({r["source_id"] for r in fr}),
                    "median_abs_pct": float(np.median(errs)), "max_abs_pct": float(max(errs)),
                    "precisions": sorted({r["precision"] for r in fr})}
    return out


def per_source(rows):
    out = {}
    for src in sorted({r["source_id"] for r in rows}):
        sr = [r for r in rows if r["source_id"] == src]
        errs = [abs(r["error_pct"]) for r in sr]
        out[src] = {"points": len(sr), "median_abs_pct": float(np.median(errs)), "max_abs_pct": float(max(errs)),
                    "mean_signed_pct": float(np.mean([r["error_pct"] for r in sr]))}
    return out


def target_verdicts(summary):
    verdicts = []
    d = summary.get("depthwise")
    t = TARGETS["depthwise"]
    if d:
        ok = d["points"] >= t["points"] and d["sources"] >= t["sources"] and d["median_abs_pct"] <= t["median"] \
            and d["max_abs_pct"] <= t["max"]
        verdicts.append(f"depthwise family: {d['points']} points from {d['sources']} sources, median "
                        f"{d['median_abs_pct']:.1f}%, max {d['max_abs_pct']:.1f}% (target >= {t['points']} points, "
                        f">= {t['sources']} sources, median <= {t['median']:.0f}%, max <= {t['max']:.0f}%): "
                        f"{'met' if ok else 'MISSED'}")
    dn = summary.get("dense")
    if dn:
        ok = dn["median_abs_pct"] <= TARGETS["dense"]["median"]
        verdicts.append(f"dense family: {dn['points']} points, median {dn['median_abs_pct']:.1f}%, max "
                        f"{dn['max_abs_pct']:.1f}% (target median <= {TARGETS['dense']['median']:.0f}%): "
                        f"{'met' if ok else 'MISSED'}")
    return verdicts


def ascnet_graph(size):
    """ASCNet's graph at ``size`` (the shipped reference graph at 224x224; exported here otherwise)."""
    graphs = estimate.reference_graphs()
    if tuple(size) == (224, 224):
        return graphs["ascnet"]["nodes"]
    from ascsw.export.fuse import fold_batchnorm
    from ascsw.models import create_model
    from benchmarks.make_reference_graphs import graph_of

    return graph_of(fold_batchnorm(create_model("ascnet")), tuple(size))[0]


def plot(rows, path):
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8))
    markers = {"orin-nano-8gb": "o", "agx-orin-devkit": "^"}
    colours = {"dense": "#4e79a7", "depthwise": "#e15759", "mixed": "#59a14f"}
    for ax, by in zip(axes, ("point", "source")):
        rs = [r for r in rows if r["held_out_by"] == by]
        for fam in colours:
            for dev, m in markers.items():
                pts = [r for r in rs if r["family"] == fam and r["device"] == dev]
                if pts:
                    ax.scatter([r["published_ms"] for r in pts], [r["predicted_ms"] for r in pts], marker=m,
                               color=colours[fam], label=f"{fam}, {dev}", alpha=0.8)
        lo = min(r["published_ms"] for r in rs) * 0.8
        hi = max(r["published_ms"] for r in rs) * 1.2
        xs = np.array([lo, hi])
        ax.plot(xs, xs, color="grey", lw=1)
        for f in (0.85, 1.15, 0.65, 1.35):
            ax.plot(xs, xs * f, color="grey", lw=0.6, ls=":")
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlabel("published latency (ms)")
        ax.set_ylabel("predicted, held out (ms)")
        ax.set_title(f"held out by {by} (dotted: +-15%, +-35%)")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main():
    arguments(__doc__).parse_args()  # it takes none: --help says what it does
    profile = load_profile("orin-nano")
    # quick: the held-out tables of every third point (each leave-one-out fit takes a while)
    cal = estimate.Calibration(profile, estimate.published()["points"][::3] if quick() else None)
    rows = {by: cal.held_out(by) for by in ("point", "source", "family")}
    # the shipped fit ascsw-bench and ascsw-frontier use while these inputs hold
    estimate.FIT_CACHE = shipped(estimate.FIT_CACHE)
    estimate.write_calibration_cache([profile])
    est = estimate.Estimator(profile)
    est.calibrate()
    assert est.held_out and all(c.get("fit", "").startswith("estimator_fit.json") for c in est.calibration
                                if c["key"].startswith("tensorrt")), "the fit just written is not the one used"
    points = cal.points
    # the same model and precision at the same clock, timed by two sources (GPU compute vs framework/host)
    spread = []
    for p in points:
        for q in points:
            if p["id"] < q["id"] and p["model"] == q["model"] and p["precision"] == q["precision"] and \
                    p["gpu_clock_mhz"] == q["gpu_clock_mhz"] and p["source_id"] != q["source_id"]:
                spread.append({"a": p["id"], "b": q["id"], "a_ms": p["latency_ms"], "b_ms": q["latency_ms"],
                               "difference_pct": 100 * (q["latency_ms"] - p["latency_ms"]) / p["latency_ms"]})
    # where the time goes, at the full fit, for a few networks at their published points
    parts = []
    for pid in ("netspresso-nano-mobilenetv3_small", "netspresso-nano-mixnet_m", "netspresso-nano-resnet50",
                "efficientvit-agx-b1-r224", "hok-v8n-fp16-maxn", "the0807-v8x-fp16"):
        k = next((i for i, p in enumerate(points) if p["id"] == pid), None)
        if k is not None:
            parts.append({"id": pid, "published_ms": points[k]["latency_ms"],
                          **cal.terms[k].parts(*est.tensorrt[points[k]["precision"]])})
    ascnet = {}
    for size in sized(((224, 224), (480, 640)), ((224, 224),)):
        nodes = ascnet_graph(size)
        key = f"{size[0]}x{size[1]}"
        io = estimate.io_bytes_of(size)
        ascnet[key] = {p: {"ms": est.predict(nodes, "tensorrt", p, io), "band": est.band_for(nodes, p),
                           "parts": est.terms(nodes, p, io).parts(*est.tensorrt[p]) if p in est.tensorrt else None}
                       for p in ("fp32", "fp16", "int8")}
        ascnet[key]["likeness"] = estimate.likeness(nodes)
    summary = {by: summarise(r) for by, r in rows.items()}
    record = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "fit": {p: {"compute_scale": s, "depthwise_efficiency": e, "memory_efficiency": m, "per_kernel_ms": L}
                      for p, (s, e, m, L) in est.tensorrt.items()},
              "held_out": rows, "summary": summary, "per_source": {by: per_source(r) for by, r in rows.items()},
              "bands": est.bands, "targets": TARGETS, "verdicts": target_verdicts(summary["point"]),
              "spread": spread, "parts": parts, "ascnet_maxn_super": ascnet,
              "likeness_rule": {"measure": "share of convolutions that are depthwise",
                                "depthwise": estimate.DEPTHWISE_FAMILY_SHARE, "dense_below": estimate.DENSE_FAMILY_SHARE}}
    out = results_dir()
    (out / "estimator_loo.json").write_text(json.dumps(record, indent=1))
    plot([r for by in ("point", "source") for r in rows[by]], out / "estimator_loo.png")
    lines = ["# TensorRT estimator on Jetson Orin: held out by point, by source, by family\n",
             f"{record['date']}. `python -m benchmarks.estimator_loo`: ascsw/bench/estimate.py on the {len(points)} "
             "points of ascsw/bench/published_points.json (Orin Nano 8 GB and AGX Orin, each predicted at its own "
             "SM count, GPU clock and bandwidth). Each point is predicted from fits without it (by point), without "
             "its source, or without its family. Family (the likeness measure, ascsw.bench.estimate.family): "
             f"'depthwise' when >= {estimate.DEPTHWISE_FAMILY_SHARE:.0%} of the convolutions are depthwise, 'dense' "
             f"below {estimate.DENSE_FAMILY_SHARE:.0%}. An estimate quotes the held-out-by-point band of its own "
             "family and precision; plot: estimator_loo.png.\n",
             "## Targets (held out by point)\n"] + [f"- {v}" for v in record["verdicts"]]
    lines.append("\n## Per family\n")
    lines.append("| held out by | family | points | sources | median abs error | max abs error | precisions |")
    lines.append("|---|---|---|---|---|---|---|")
    for by in ("point", "source", "family"):
        for fam, s in summary[by].items():
            lines.append(f"| {by} | {fam} | {s['points']} | {s['sources']} | {s['median_abs_pct']:.1f}% | "
                         f"{s['max_abs_pct']:.1f}% | {', '.join(s['precisions'])} |")
    lines.append("\nBands an estimate quotes (held out by point, per family and precision):\n")
    for key, b in sorted(est.bands.items()):
        lines.append(f"- {key}: median {b['median_abs_pct']:.1f}%, max {b['max_abs_pct']:.1f}% over {b['points']} "
                     f"points from {b['sources']} sources")
    lines.append("\n## Per source\n")
    lines.append("| held out by | source | points | median abs error | max abs error | mean signed error |")
    lines.append("|---|---|---|---|---|---|")
    for by in ("point", "source"):
        for src, s in record["per_source"][by].items():
            lines.append(f"| {by} | {src} | {s['points']} | {s['median_abs_pct']:.1f}% | {s['max_abs_pct']:.1f}% | "
                         f"{s['mean_signed_pct']:+.1f}% |")
    lines.append("\n## Every point\n")
    lines.append("| point | model | family | device | precision | timed | power mode | published (ms) | held out: "
                 "point | source | family |")
    lines.append("|---|---|---|---|---|---|---|---|---|---|---|")
    index = {by: {r["id"]: r for r in rows[by]} for by in rows}
    for r in rows["point"]:
        cells = [f"{index[by][r['id']]['predicted_ms']:.2f} ({index[by][r['id']]['error_pct']:+.0f}%)"
                 if r["id"] in index[by] else "-" for by in ("point", "source", "family")]
        lines.append(f"| {r['id']} | {r['model']} | {r['family']} | {r['device']} | {r['precision']} | {r['measure']} | "
                     f"{r['power_mode'][:40]} | {r['published_ms']:.2f} | " + " | ".join(cells) + " |")
    lines.append("\n## Where two sources timed the same model, precision and GPU clock\n")
    for s in spread:
        lines.append(f"- {s['a']} {s['a_ms']} ms vs {s['b']} {s['b_ms']} ms: {s['difference_pct']:+.1f}%")
    lines.append("\n## Fitted parameters (all points)\n")
    for p, v in sorted(record["fit"].items()):
        lines.append(f"- {p}: compute scale {v['compute_scale']:.3f} (dense math at {1 / v['compute_scale']:.2f}x the "
                     f"profile's CUDA-core peak), depthwise at {v['depthwise_efficiency']:.3f} of the CUDA-core peak, "
                     f"kernels get {v['memory_efficiency']:.2f} of the bandwidth, {v['per_kernel_ms'] * 1000:.1f} us per "
                     "kernel at the top clock")
    lines.append("\n## Where the fitted model's time goes (ms)\n")
    lines.append("| point | published | dense math | depthwise | other kernels' memory | per-kernel overhead | copies | kernels |")
    lines.append("|---|---|---|---|---|---|---|---|")
    for q in parts:
        lines.append(f"| {q['id']} | {q['published_ms']:.2f} | {q['math']:.2f} | {q['depthwise']:.2f} | {q['memory']:.2f} "
                     f"| {q['overhead']:.2f} | {q['copies']:.2f} | {q['kernels']} |")
    lines.append("\n## The bundled ASCNet on Orin Nano 8 GB (MAXN_SUPER), TensorRT inference with host copies\n")
    for key, v in ascnet.items():
        like = v["likeness"]
        lines.append(f"- {key} ({like['depthwise_share']:.0%} of {like['convolutions']} convolutions depthwise, "
                     f"{like['depthwise_flop_share']:.1%} of their FLOPs):")
        for p in ("fp32", "fp16", "int8"):
            if v[p]["ms"] is None:
                continue
            q = v[p]["parts"]
            lines.append(f"  - {p} {v[p]['ms']:.2f} ms ({estimate.describe_band(v[p]['band'])}); dense math "
                         f"{q['math']:.2f}, depthwise {q['depthwise']:.2f}, other kernels {q['memory']:.2f}, overhead "
                         f"{q['overhead']:.2f} ({q['kernels']} kernels), copies {q['copies']:.2f}")
    (out / "estimator_loo.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
