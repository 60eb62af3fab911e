"""The recorded Orin Nano frontier under the current estimator and the current recommendation rule.

Re-running ascsw-frontier re-exports and re-segments every operating point (about an hour on this machine's two
shared cores); the device latencies of its recorded report, though, are the estimator's inference plus the host
CPU stages of that run, and its accuracies do not depend on the estimator. So each recorded row gets the current
estimate for ASCNet's graph at its input size (built here from the architecture: the graph's costs do not depend
on the weights) and the band of its family, keeping the run's CPU stages, and ascsw.frontier.recommend picks from
them. The recorded report kept no per-sequence validation counts, so its noise is unknown here: only an exact tie
counts as within it. A later run that kept them (``--with RUN.json``, e.g. a partial re-run at the top sizes)
supplies its rows' counts, matched by label, and states the noise for those.
Run: python -m benchmarks.estimator_frontier [--with RUN.json]   (writes benchmarks/results/estimator_frontier_orin-nano.md/.json)
"""
import argparse
import datetime
import json
from pathlib import Path

from ascsw.bench import estimate
from ascsw.frontier.recommend import PREVIOUS_RULE, RULE, previous_rule, recommend, upper_edge
from ascsw.profiles import load_profile
from ascsw.runtime.documents import read_json
from benchmarks.common import RESULTS, command, quick, results_dir


def ascnet_nodes(size):
    from ascsw.export.fuse import fold_batchnorm
    from ascsw.models import create_model
    from benchmarks.make_reference_graphs import graph_of

    return graph_of(fold_batchnorm(create_model("ascnet")), tuple(size))[0]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--recorded", type=Path, default=RESULTS / "frontier_orin-nano.json")
    p.add_argument("--with", dest="run", type=Path, help="a later frontier JSON whose rows carry sequence counts")
    args = p.parse_args(argv)
    recorded = read_json(args.recorded, fix="give a frontier JSON a run wrote", what="--recorded frontier JSON")
    est = estimate.calibrated(load_profile(recorded["profile"]))
    counts = {}
    if args.run:
        run = read_json(args.run, fix="give a frontier JSON a run wrote", what="--with frontier JSON")
        counts = {r["label"]: r["validation"].get("sequence_counts") for r in run["rows"]}
    graphs, rows = {}, []
    measured = recorded["rows"]
    if quick():  # one input size: each size costs an export of ASCNet's graph
        measured = [r for r in measured if r["input_size"] == measured[0]["input_size"]]
    for r in measured:
        size = tuple(r["input_size"])
        if size not in graphs:
            graphs[size] = ascnet_nodes(size)
        nodes = graphs[size]
        d = r["device_latency_ms"]
        inference = est.predict(nodes, "tensorrt", r["precision"], estimate.io_bytes_of(size))
        cpu = d["median"] - d["inference"]
        rows.append({**r, "validation": {**r["validation"], "sequence_counts": counts.get(r["label"])},
                     "device_latency_ms": {**d, "median": inference + cpu, "inference": inference,
                                           "error_band": est.band_for(nodes, r["precision"]),
                                           "recorded_median": d["median"]}})
    budget = recorded["budget_ms"]
    rec = recommend(rows, budget)
    old = previous_rule(recorded["rows"], budget)
    date = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    out = {"date": date, "recorded": str(args.recorded), "recorded_date": recorded["date"],
           "counts_from": str(args.run) if args.run else None, "budget_ms": budget, "rule": RULE,
           "recommended": {k: v for k, v in rec.items() if k != "row"},
           "previous_rule_on_recorded_estimates": old["label"] if old else None, "rows": rows}
    folder = results_dir()
    (folder / "estimator_frontier_orin-nano.json").write_text(json.dumps(out, indent=1, default=str))
    lines = ["# The recorded Orin Nano frontier under the current estimator and recommendation rule\n",
             f"{date}. `python -m benchmarks.estimator_frontier" + (f" --with {args.run}" if args.run else "") + "`: "
             f"the rows of {args.recorded} (run {recorded['date']}; accuracy as recorded, validation for choosing, "
             "test reported) with the current TensorRT estimate of ASCNet's graph at each input size and the band "
             "of its family, plus that run's CPU stages. Per-sequence validation counts: "
             + (f"from {args.run} for the rows it re-ran, so the noise is resampled there; the other rows have none "
                "(only an exact tie is within the noise for them)." if args.run else
                "none were recorded, so only an exact tie is within the noise.") + "\n",
             f"Rule: {RULE}.\n",
             f"**Recommended** (budget {budget:g} ms): {rec['note']}\n",
             f"The previous rule ({PREVIOUS_RULE}) on the recorded estimates picked "
             f"{old['label'] if old else 'nothing'}; on the current ones it picks "
             f"{rec['previous_rule']['point'] or 'nothing'}.\n",
             "| point | validation cable IoU | test cable IoU | device pipeline ms, recorded | now | at the band's "
             "upper edge | band | validation IoU - best [95%] |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        d = r["device_latency_ms"]
        edge, kind = upper_edge(r)
        b = d["error_band"]
        band = (f"{b['family']} {b['precision']}: median {b['median_abs_pct']:.0f}%, max {b['max_abs_pct']:.0f}% "
                f"({b['points']} pts)" if b.get("points") else f"unchecked (nearest max {b.get('nearest_max_abs_pct', 0):.0f}%)")
        n = (rec.get("noise") or {}).get(r["label"])
        noise = "-" if not n else (f"{n['delta']:+.3f}" + (f" [{n['interval_95'][0]:+.3f}, {n['interval_95'][1]:+.3f}]"
                                                           if n["interval_95"] else "") + (" within" if n["within"] else ""))
        lines.append(f"| {r['label']} | {r['validation']['cable_iou']:.4f} | {r['cable_iou']:.4f} | "
                     f"{d['recorded_median']:.1f} | {d['median']:.1f} | "
                     f"{'-' if edge is None else f'{edge:.1f}'}{' (nearest)' if kind == 'nearest' else ''} | {band} | "
                     f"{noise} |")
    (folder / "estimator_frontier_orin-nano.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    command(main)
