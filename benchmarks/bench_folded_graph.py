"""What the runtime's folded pre- and post-processing costs inside OpenVINO's compiled model, node by node.

On OpenVINO the runtime compiles the artifact with the frame's preprocessing (uint8 NHWC RGB in, colour order,
mean/std) and the cable mask (uint8 out) folded in (runtime/engines.py FrameProcessing). Those nodes run inside
the network's call, so ``bench_overhead`` sees them only as part of ``inference``, and on a CPU where the network
is slow (no VNNI) they drown in its noise. OpenVINO's own per-node counters (``PERF_COUNT``) show them apart.

Per precision, three compiled models of the same artifact with the runtime's settings, called in turn on real
frames (rotating order), each call profiled:

* ``bare``: the artifact as is, on the float tensor prepared once (what benchmark_app times);
* ``runtime``: the mask-only model the pipeline runs for frames at the network's size;
* ``previous``: the same, folded as it was before 2026-12-16: OpenVINO's PrePostProcessor for the input and a
  Split and Subtract for the score (kept here as the baseline of this change; its masks must be the runtime's).

Nodes are matched by name: those in every model are the network; the rest are each model's own input and output
work (the bare model's are its layout reorders of the float input and the logits). Per-call wall time is
reported beside it, its ratio to the bare call the same as ``bench_overhead``'s, but noisier per ms on slow CPUs.
Run: python -m benchmarks.bench_folded_graph [BUNDLE] [--out NAME]; writes benchmarks/results/folded_graph.{json,md,png}
(or NAME.*).
"""
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from ascsw.bench.device import host_label
from benchmarks.common import arguments, bundle_of, command, machine, results_dir, save, sized, stats

THREADS = 2
VARIANTS = ("bare", "runtime", "previous")


def previous_fold(fold):
    """The fold before 2026-12-16, for comparison: PrePostProcessor steps, then Split and Subtract, mask only."""
    import openvino as ov
    from openvino.preprocess import ColorFormat, PrePostProcessor

    from ascsw.runtime.engines import _opset

    def prepare(graph):
        ops = _opset()
        ppp = PrePostProcessor(graph)
        inp = ppp.input(0)
        inp.tensor().set_element_type(ov.Type.u8).set_layout(ov.Layout("NHWC")).set_color_format(ColorFormat.RGB)
        inp.model().set_layout(ov.Layout("NCHW"))
        steps = inp.preprocess().convert_element_type(ov.Type.f32)
        if fold.colour_order == "bgr":
            steps.convert_color(ColorFormat.BGR)
        steps.mean([255.0 * v for v in fold.mean]).scale([255.0 * v for v in fold.std])
        graph = ppp.build()
        parts = ops.split(graph.get_results()[0].input_value(0), ops.constant(np.int64(1)), 2)
        score = ops.subtract(parts.output(fold.cable_channel), parts.output(1 - fold.cable_channel))
        cable = ops.greater(score, ops.constant(np.float32(fold.threshold_score)))
        mask = ops.select(cable, ops.constant(np.uint8(255)), ops.constant(np.uint8(0)))
        return ov.Model([ops.result(mask)], graph.get_parameters(), "previous")

    return prepare


def compiled_variants(seg):
    """{variant: an infer request of its compiled model, made as the runtime makes it (same threads and precision
    hint) with PERF_COUNT on}: the bare one takes the float tensor, the others the uint8 frame."""
    from ascsw.runtime.sessions import create_openvino

    model, external = seg.bundle.read_artifact(seg.bundle.artifact("onnx", seg.precision))
    fold = seg.engine.frames
    prepares = {"bare": None, "runtime": fold.mask_only, "previous": previous_fold(fold)}
    return {name: create_openvino(model, name, THREADS, seg.engine.hint, external, prepare,
                                  {"PERF_COUNT": True})[0].create_infer_request()
            for name, prepare in prepares.items()}


def profile(bundle, precision, rgbs, rounds):
    from ascsw.runtime import Segmenter

    seg = Segmenter(bundle, precision=precision, backend="openvino", threads=THREADS)
    if not seg.engine.folds_mask:
        raise SystemExit(f"{bundle}: its {precision} model's mask is not folded into the graph (not 1 or 2 channels)")
    requests = compiled_variants(seg)
    feeds = [(seg.preprocess(rgb), np.ascontiguousarray(seg.frames.prepare(rgb))) for rgb in rgbs]
    wall = defaultdict(list)
    node_ms = {v: defaultdict(list) for v in VARIANTS}
    node_kind = {}
    masks_differ = 0
    for r in range(rounds + 1):  # the first round warms up and is not kept
        for i, (tensor, frame) in enumerate(feeds):
            order = VARIANTS[(i + r) % 3:] + VARIANTS[:(i + r) % 3]
            out = {}
            for v in order:
                request = requests[v]
                t0 = time.perf_counter()
                request.infer({0: tensor if v == "bare" else frame}, share_inputs=True, share_outputs=True)
                elapsed = time.perf_counter() - t0
                if r == 0:
                    continue
                wall[v].append(elapsed)
                for node in request.profiling_info:
                    node_ms[v][node.node_name].append(node.real_time.total_seconds() * 1e3)
                    node_kind[node.node_name] = f"{node.node_type} ({node.exec_type})"
                out[v] = request.get_output_tensor(0).data
            if r and not np.array_equal(out["runtime"], out["previous"]):
                masks_differ += 1
    medians = {v: {n: float(np.median(t)) for n, t in node_ms[v].items()} for v in VARIANTS}
    common = set.intersection(*(set(m) for m in medians.values()))
    result = {"precision": precision, "computes_in": seg.inference_precision, "calls": len(wall["bare"]),
              "masks_differing_runtime_vs_previous": masks_differ, "variants": {}}
    for v in VARIANTS:
        own = sorted(((n, t) for n, t in medians[v].items() if n not in common), key=lambda nt: -nt[1])
        result["variants"][v] = {
            "wall_ms": stats(wall[v]),
            "nodes_total_ms": round(sum(medians[v].values()), 4),
            "network_nodes_ms": round(sum(t for n, t in medians[v].items() if n in common), 4),
            "own_nodes_ms": round(sum(t for _, t in own), 4),
            "own_nodes": [{"node": n, "kind": node_kind[n], "ms": round(t, 4)} for n, t in own if t > 0]}
    bare = result["variants"]["bare"]
    for v in ("runtime", "previous"):
        got = result["variants"][v]
        got["wall_ratio_to_bare"] = got["wall_ms"]["p50"] / bare["wall_ms"]["p50"]
        got["own_minus_bare_own_ms"] = round(got["own_nodes_ms"] - bare["own_nodes_ms"], 4)
    return result


def plot(payload, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = payload["runs"]
    fig, axes = plt.subplots(1, len(runs), figsize=(4.2 * len(runs), 3.4), squeeze=False)
    for ax, run in zip(axes[0], runs):
        xs = np.arange(len(VARIANTS))
        own = [run["variants"][v]["own_nodes_ms"] for v in VARIANTS]
        ax.bar(xs, own, color=["#999999", "#1f77b4", "#ff7f0e"])
        for x, value in zip(xs, own):
            ax.text(x, value, f"{value:.2f}", ha="center", va="bottom", fontsize=8)
        ax.set_xticks(xs, ["bare\n(float in, logits out)", "runtime\n(uint8 in, mask out)", "previous fold"],
                      fontsize=7)
        ax.set_ylabel("ms per call outside the shared network nodes (p50)", fontsize=7)
        ax.set_title(f"{run['precision']} ({run['computes_in']})", fontsize=8)
    fig.suptitle(f"Input and output work inside OpenVINO's compiled model, {payload['machine']['cpu']}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main():
    from ascsw.data.oblique import render_sequence

    ap = arguments(__doc__, bundle="?")
    ap.add_argument("--out", default="folded_graph",
                    help="results name under benchmarks/results/ (default: folded_graph; e.g. NAME_CPU for a record "
                         "of another CPU class beside it)")
    args = ap.parse_args()
    bundle = bundle_of(args.bundle)
    rgbs = [f.rgb for f in render_sequence(42, 0, frames=sized(6, 2))]
    rounds = sized(4, 1)
    runs = []
    for precision in sized(("int8", "fp32"), ("int8",)):
        runs.append(profile(bundle, precision, rgbs, rounds))
        run = runs[-1]
        print(f"{precision}: own nodes bare {run['variants']['bare']['own_nodes_ms']:.2f} ms, runtime "
              f"{run['variants']['runtime']['own_nodes_ms']:.2f} ms, previous "
              f"{run['variants']['previous']['own_nodes_ms']:.2f} ms", flush=True)
        if run["masks_differing_runtime_vs_previous"]:
            raise SystemExit(f"{precision}: the runtime's masks differ from the previous fold's on "
                             f"{run['masks_differing_runtime_vs_previous']} calls")
    payload = {"machine": machine(), "bundle": str(bundle), "threads": THREADS, "frames": len(rgbs),
               "rounds": rounds, "runs": runs}
    plot(payload, results_dir() / f"{args.out}.png")
    m = payload["machine"]
    lines = [f"# The folded pre- and post-processing inside OpenVINO's compiled model, {host_label(m)}, {m['cores']} cores,"
             f" shared, {m['date']}\n",
             f"Bundle {Path(bundle).name}; {len(rgbs)} frames of the synthetic sequence (seed 42) x {rounds} rounds, "
             f"{THREADS} threads; the three models called in turn (rotating), every call profiled by OpenVINO "
             "(`PERF_COUNT`); node times are medians per node. Nodes in all three models are the network; the others "
             "are each model's own input and output work. The runtime's masks are the previous fold's on every "
             "call. `python -m benchmarks.bench_folded_graph`.\n",
             "| precision (computes in) | model | own nodes p50 ms | network nodes p50 ms | all nodes p50 ms | "
             "call p50 / p99 ms | call / bare |", "|---|---|---|---|---|---|---|"]
    for run in runs:
        for v in VARIANTS:
            got = run["variants"][v]
            ratio = f"{got['wall_ratio_to_bare']:.3f}x" if v != "bare" else "1"
            lines.append(f"| {run['precision']} ({run['computes_in']}) | {v} | {got['own_nodes_ms']:.3f} | "
                         f"{got['network_nodes_ms']:.2f} | {got['nodes_total_ms']:.2f} | {got['wall_ms']['p50']:.2f} / "
                         f"{got['wall_ms']['p99']:.2f} | {ratio} |")
    for run in runs:
        lines.append(f"\n## {run['precision']}: each model's own nodes (p50 ms)\n")
        for v in VARIANTS:
            nodes = ", ".join(f"{n['kind']} {n['ms']:.3f}" for n in run["variants"][v]["own_nodes"])
            lines.append(f"- {v}: {nodes or 'none'}")
        r, p = run["variants"]["runtime"], run["variants"]["previous"]
        lines.append(f"\nThe runtime's own nodes against the bare model's: {r['own_minus_bare_own_ms']:+.3f} ms a call "
                     f"(the previous fold: {p['own_minus_bare_own_ms']:+.3f} ms).")
    save(args.out, payload, "\n".join(lines) + "\n")


if __name__ == "__main__":
    command(main)
