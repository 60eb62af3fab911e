"""The SW filter on noisy masks: time per frame against the number of components, and on the default model's masks.

Noisy frames: N isolated single pixels (on the even-row, even-column lattice, so that none touch and there are
exactly N components) drawn afresh every frame at 640x480, which is the hard case for Algorithm 2: nothing
persists, every component competes for the previous frame's centroids. Each N runs a sequence of frames through
the filter as it is (where numba is installed, compiled matching at every size and compiled labelling; without,
the k-d tree above runtime.filter.DENSE_PAIRS pairs) and, up to a few thousand components, through numpy's full
distance-table scan (the matching the filter keeps for small frames without numba), in the same process,
alternating frame by frame; they must give the same masks (checked). With numba, the filter without it (the k-d
tree, OpenCV's labelling) is timed beside them too (same masks, checked). All run the spec exactly
(max_matched=None); the filter with
its default bound (runtime.filter.MAX_MATCHED: above it the smallest components start new ids unmatched) is timed
beside them, its masks checked equal to the exact ones wherever a frame is under the bound.
Then the default bundle's own masks (int8, onnxruntime) of a test sequence, through both, for "no slower than
before where the model's masks are". Run: python -m benchmarks.bench_sw_noisy [BUNDLE];
writes benchmarks/results/sw_noisy.{json,md,png}.
"""
import time

import numpy as np

from ascsw.bench.device import host_label
from benchmarks.common import arguments, checked_bundle, command, machine, results_dir, save, sized, stats

H, W = 480, 640


def noisy_frames(n, frames, seed):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(frames):
        m = np.zeros((H, W), np.uint8)
        cells = rng.choice((H // 2) * (W // 2), n, replace=False)
        m[(cells // (W // 2)) * 2, (cells % (W // 2)) * 2] = 255
        out.append(m)
    return out


def load_before(path):
    """The SlidingWindowFilter class of another version of runtime/filter.py (e.g. from before this change)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("sw_before", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.SlidingWindowFilter


def run_pair(frames, settings, dense, before=None):
    """Per-frame seconds of the filter as it is, of the full-table scan (when ``dense``) and of an earlier filter
    class (``before``), interleaved frame by frame; all must give the same masks. The filter's CPU seconds go in
    ``run_pair.cpu``, the earlier filter's seconds in ``run_pair.before``, the bounded filter's (the default
    max_matched) in ``run_pair.bounded`` and ``run_pair.bounded_cpu``."""
    from ascsw.runtime import SlidingWindowFilter
    from ascsw.runtime import filter as sw

    fast, slow = SlidingWindowFilter(**settings, max_matched=None), SlidingWindowFilter(**settings, max_matched=None)
    bounded = SlidingWindowFilter(**settings)
    # the full scan is numpy's (the compiled matcher, where numba is installed, would take every size itself)
    slow._compiled = slow._assign_small = slow._components = None
    tree = None
    if fast._compiled is not None:  # numba installed: the exact filter matches compiled; time the k-d tree beside it
        tree = SlidingWindowFilter(**settings, max_matched=None)
        tree._compiled = tree._assign_small = tree._components = None  # the filter without numba
    old = before(**settings) if before is not None else None
    t_fast, t_slow, cpu, t_old, t_bounded, cpu_bounded, t_tree = [], [], [], [], [], [], []
    limit = sw.DENSE_PAIRS
    for i, m in enumerate(frames):
        out = {}

        def run_fast():
            c0, t0 = time.process_time(), time.perf_counter()
            out["fast"] = fast.update(m)
            t_fast.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)

        def run_slow():
            sw.DENSE_PAIRS = 10 ** 18
            try:
                t0 = time.perf_counter()
                out["slow"] = slow.update(m)
                t_slow.append(time.perf_counter() - t0)
            finally:
                sw.DENSE_PAIRS = limit

        def run_old():
            t0 = time.perf_counter()
            out["old"] = old.update(m)
            t_old.append(time.perf_counter() - t0)

        def run_bounded():
            c0, t0 = time.process_time(), time.perf_counter()
            over = bounded.frames_over_bound
            out["bounded"] = bounded.update(m)
            t_bounded.append(time.perf_counter() - t0)
            cpu_bounded.append(time.process_time() - c0)
            out["bounded_exact"] = bounded.frames_over_bound == over == 0  # never over the bound so far

        def run_tree():
            t0 = time.perf_counter()
            out["tree"] = tree.update(m)
            t_tree.append(time.perf_counter() - t0)

        calls = [run_fast, run_bounded] + ([run_slow] if dense else []) + ([run_old] if old is not None else []) \
            + ([run_tree] if tree is not None else [])
        for k in range(len(calls)):  # the order rotates frame by frame: whoever runs first pays the cold cache
            calls[(i + k) % len(calls)]()
        if "slow" in out and not np.array_equal(out["fast"], out["slow"]):
            raise SystemExit("the filter (compiled matcher or k-d tree) and the full scan disagree: the benchmark is void")
        if "tree" in out and not np.array_equal(out["fast"], out["tree"]):
            raise SystemExit("the compiled matcher and the k-d tree disagree: the benchmark is void")
        if "old" in out and not np.array_equal(out["fast"], out["old"]):
            raise SystemExit("the earlier filter and this one disagree: the benchmark is void")
        if out["bounded_exact"] and not np.array_equal(out["fast"], out["bounded"]):
            raise SystemExit("the bounded filter differs from the exact one under its bound: the benchmark is void")
    run_pair.cpu, run_pair.before, run_pair.bounded, run_pair.bounded_cpu = cpu, t_old, t_bounded, cpu_bounded
    run_pair.compiled, run_pair.tree = fast._compiled is not None, t_tree
    return t_fast, t_slow


def plot(payload, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = payload["noisy"]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    n = [r["components"] for r in rows]
    matcher = "compiled matcher" if payload["compiled"] else "k-d tree"
    ax.loglog(n, [r["filter_ms"]["p50"] for r in rows], "o-", label=f"exact, the spec ({matcher} above "
                                                                     f"{payload['dense_pairs']} pairs)")
    t = [r for r in rows if r.get("tree_ms")]
    if t:
        ax.loglog([r["components"] for r in t], [r["tree_ms"]["p50"] for r in t], "v-.", label="exact, k-d tree")
    ax.loglog(n, [r["bounded_ms"]["p50"] for r in rows], "^-", label=f"default: at most {payload['max_matched']} "
                                                                      "matched")
    d = [r for r in rows if r.get("full_scan_ms")]
    ax.loglog([r["components"] for r in d], [r["full_scan_ms"]["p50"] for r in d], "s--", label="full-table scan")
    ax.axhline(50, color="grey", lw=0.8, ls=":")
    ax.text(n[0], 55, "50 ms", fontsize=8, color="grey")
    ax.set_xlabel("components per frame (isolated pixels, fresh every frame, 640x480)")
    ax.set_ylabel("ms per frame (p50)")
    ax.set_title(f"SW on noisy masks, {payload['machine']['cpu']} (shared)", fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    from ascsw.runtime import filter as sw
    from ascsw.runtime.contract import PAPER_SW

    ap = arguments(__doc__)
    ap.add_argument("bundle", nargs="?", default=None, metavar="BUNDLE",
                    help="an ascsw-export folder whose own masks to time as well (default: none)")
    ap.add_argument("--before", default=None, help="an earlier runtime/filter.py to time beside this one")
    ap.add_argument("--before-label", default="before")
    ap.add_argument("--before-up-to", type=int, default=1000,
                    help="components per frame up to which the earlier filter runs (a quadratic one: 1000)")
    ap.add_argument("--out", default="sw_noisy",
                    help="results name under benchmarks/results/ (default: sw_noisy; e.g. NAME_CPU for a record of "
                         "another CPU class beside it)")
    args = ap.parse_args()
    bundle = str(checked_bundle(args.bundle, default="")) if args.bundle else None
    before = load_before(args.before) if args.before else None
    paper = PAPER_SW.filter_options()
    rows = []
    for n, frames, dense in sized(((100, 30, True), (1000, 20, True), (3000, 8, True), (10000, 12, False),
                                   (30000, 6, False), (76800, 4, False)), ((100, 3, True), (1000, 3, False))):
        run_pair(noisy_frames(n, 2, n + 1), paper, False)  # warm-up: the first call imports scipy
        noisy = noisy_frames(n, frames, n)
        # an earlier quadratic filter takes seconds and gigabytes above 1000 components: --before-up-to
        t_fast, t_slow = run_pair(noisy, paper, dense, before if n <= args.before_up_to else None)
        row = {"components": n, "frames": frames, "filter_ms": stats(t_fast[1:]),
               "filter_cpu_ms": stats(run_pair.cpu[1:]), "bounded_ms": stats(run_pair.bounded[1:]),
               "bounded_cpu_ms": stats(run_pair.bounded_cpu[1:])}
        if t_slow:
            row["full_scan_ms"] = stats(t_slow[1:])
        if run_pair.before:
            row["before_ms"] = stats(run_pair.before[1:])
        if run_pair.tree:
            row["tree_ms"] = stats(run_pair.tree[1:])
        rows.append(row)
        print(n, row, flush=True)
    model = None
    if bundle:
        from ascsw.data.oblique import render_sequence
        from ascsw.runtime import Segmenter
        from ascsw.runtime.bundle import Bundle

        seg = Segmenter(bundle, precision="int8", backend="onnxruntime", threads=2)
        masks = [seg.segment(f.rgb) for f in render_sequence(2026, 0, frames=sized(60, 3))]
        settings = Bundle(bundle).manifest.metadata.sw_settings.filter_options()
        runs = {}
        for name, s in (("bundle's setting", settings), ("paper's setting", paper)):
            t_fast, t_slow = run_pair(masks * 3, s, True, before)
            runs[name] = {"settings": s, "filter_ms": stats(t_fast), "full_scan_ms": stats(t_slow),
                          "bounded_ms": stats(run_pair.bounded)}
            if run_pair.before:
                runs[name]["before_ms"] = stats(run_pair.before)
        comps = [int(__import__("cv2").connectedComponents((m > 0).astype(np.uint8))[0] - 1) for m in masks]
        model = {"frames": len(masks), "components_mean": float(np.mean(comps)), "components_max": int(max(comps)),
                 "runs": runs}
    m = machine()
    payload = {"machine": m, "shared_machine": True, "dense_pairs": sw.DENSE_PAIRS, "neighbours": sw.NEIGHBOURS,
               "max_matched": sw.MAX_MATCHED, "compiled": run_pair.compiled,
               "settings": paper, "noisy": rows, "model_masks": model}
    lines = [f"# SW on noisy masks, {host_label(m)}, {m['cores']} cores, shared with other jobs, {m['date']}\n",
             "640x480 masks of N isolated pixels drawn afresh every frame (nothing persists: every component "
             "competes for the previous frame's centroids), the paper's setting (kernel 1x1, window 55, "
             "tolerance 10, match distance 5% of the diagonal = 40 px). The filter run exactly as the spec says "
             "(max_matched=None) against the full-table scan, frame by frame in one process; both give the same "
             f"masks (checked per frame). Beside them the filter as the runtime builds it, matching at most "
             f"{sw.MAX_MATCHED} components a frame (the largest; the rest start new ids): its masks equal the exact "
             "ones under the bound (checked). 640x480 with 8-connectivity holds at most 76,800 isolated pixels. "
             "`python -m benchmarks.bench_sw_noisy BUNDLE`.\n",
             ("Matching above the full scan's size: the compiled matcher (numba installed, runtime/greedy_compiled.py) "
              "in the exact and bounded columns; the k-d tree path (the filter without numba) timed beside them, "
              "its masks checked equal.\n" if run_pair.compiled else
              "Matching above the full scan's size: the k-d tree path (numba not installed).\n"),
             *([f"Earlier filter ({args.before_label}): on the same frames, interleaved, its masks checked equal.\n"]
               if before is not None else []),
             "| components | frames | exact p50 / p99 ms | exact CPU p50 ms | bounded (default) p50 / p99 ms | "
             f"bounded CPU p50 ms | exact, k-d tree p50 / p99 ms | full-table scan p50 / p99 ms | "
             f"{args.before_label} p50 / p99 ms |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        full = f"{r['full_scan_ms']['p50']:.1f} / {r['full_scan_ms']['p99']:.1f}" if "full_scan_ms" in r else "not run (quadratic)"
        old = f"{r['before_ms']['p50']:.1f} / {r['before_ms']['p99']:.1f}" if "before_ms" in r else "not run"
        tree = f"{r['tree_ms']['p50']:.1f} / {r['tree_ms']['p99']:.1f}" if "tree_ms" in r else "not run"
        lines.append(f"| {r['components']} | {r['frames']} | {r['filter_ms']['p50']:.1f} / {r['filter_ms']['p99']:.1f} | "
                     f"{r['filter_cpu_ms']['p50']:.1f} | {r['bounded_ms']['p50']:.1f} / {r['bounded_ms']['p99']:.1f} | "
                     f"{r['bounded_cpu_ms']['p50']:.1f} | {tree} | {full} | {old} |")
    if model:
        lines += ["", f"The default bundle's own masks (int8, onnxruntime; test sequence 2026/0, {model['frames']} "
                  f"frames, {model['components_mean']:.1f} components on average, at most {model['components_max']}):", "",
                  f"| setting | filter p50 / p99 ms | full-table scan p50 / p99 ms | {args.before_label} p50 / p99 ms |",
                  "|---|---|---|---|"]  # under the bound: the bounded filter is the exact one (checked)
        for name, r in model["runs"].items():
            old = f"{r['before_ms']['p50']:.3f} / {r['before_ms']['p99']:.3f}" if "before_ms" in r else "not run"
            lines.append(f"| {name} | {r['filter_ms']['p50']:.3f} / {r['filter_ms']['p99']:.3f} | "
                         f"{r['full_scan_ms']['p50']:.3f} / {r['full_scan_ms']['p99']:.3f} | {old} |")
    save(args.out, payload, "\n".join(lines) + "\n")
    plot(payload, results_dir() / f"{args.out}.png")


if __name__ == "__main__":
    command(main)
