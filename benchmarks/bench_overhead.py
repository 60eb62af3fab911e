"""What the pipeline costs beyond the network: the bare backend call and the runtime, interleaved in one process.

Per backend (OpenVINO, onnxruntime) and precision (int8, fp32), on the same model file and the same threads:

* ``bare``: the backend's own call on a tensor prepared once, what OpenVINO's benchmark_app and onnxruntime's
  perf_test time: an OpenVINO infer request compiled from the artifact's bytes with the runtime's settings and
  its input tensor filled beforehand (``request.infer()``); an onnxruntime session with the input and output
  bound once (``run_with_iobinding``).
* ``score``: ``Segmenter.score(rgb)`` on real camera frames (preprocessing, network, cable score).
* ``process``: ``Pipeline.process(rgb, depth)`` on the same frames, with the bundle's SW setting and a depth
  projector (the robot's whole per-frame work).

The three run in one loop, one call each per iteration, in an order that rotates every iteration, so that load
from the shared machine falls on all of them alike; medians and p99 per variant, and the ratios of the medians.
Then OpenVINO's own ``benchmark_app`` (when the installed wheel has it) on the same file, alone, for reference.
Run: python -m benchmarks.bench_overhead [BUNDLE] [--iterations N]; writes benchmarks/results/overhead.{json,md,png}.

``--lighter-network`` measures the same way around a lighter stand-in for the bundle's network (benchmarks/
lighter_network.py: the same architecture, input size, preprocessing and SW; a quarter of the width, random
weights, masks covering what the bundle's cover): for CPUs on which the bundle's own network is so slow that the
milliseconds around it vanish in the noise. Writes overhead_lighter.{json,md,png}.
"""
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ascsw.bench.device import host_label
from benchmarks.common import arguments, bundle_of, command, compiled_paths, machine, results_dir, save, sized, stats

VARIANTS = ("bare", "score", "process")
THREADS = 2


class BareOpenVino:
    """The artifact compiled by OpenVINO as the runtime compiles it (same threads and precision hint), without the
    runtime's pre/post-processing; its input tensor filled once. Calling it is one ``request.infer()``."""

    def __init__(self, seg, x):
        from ascsw.runtime.sessions import create_openvino

        model, external = seg.bundle.read_artifact(seg.bundle.artifact("onnx", seg.precision))
        # the engine's own settings (an engine from before they were kept on it: the defaults it was made with)
        compiled, _ = create_openvino(model, "bare", getattr(seg.engine, "threads", THREADS),
                                      getattr(seg.engine, "hint", None), external)
        self.request = compiled.create_infer_request()
        self.request.get_input_tensor(0).data[...] = x

    def __call__(self):
        self.request.infer(share_outputs=True)  # as benchmark_app: the output left in OpenVINO's buffer, not copied

    def output(self):
        return self.request.get_output_tensor(0).data


class BareOnnxruntime:
    """An onnxruntime session made as the runtime makes it, its input and output bound once; calling it is one
    ``run_with_iobinding``."""

    def __init__(self, seg, x):
        from ascsw.runtime.sessions import create_session

        model, external = seg.bundle.read_artifact(seg.bundle.artifact("onnx", seg.precision))
        self.session, _ = create_session(model, "bare", ["CPUExecutionProvider"], getattr(seg.engine, "threads", THREADS),
                                         False, external)
        self.x = np.ascontiguousarray(x)
        self.binding = self.session.io_binding()
        self.binding.bind_cpu_input(self.session.get_inputs()[0].name, self.x)
        self.binding.bind_output(self.session.get_outputs()[0].name, "cpu")
        self.session.run_with_iobinding(self.binding)  # allocates the output once
        out = self.binding.get_outputs()[0]
        self.binding.bind_ortvalue_output(self.session.get_outputs()[0].name, out)

    def __call__(self):
        self.session.run_with_iobinding(self.binding)

    def output(self):
        return self.binding.get_outputs()[0].numpy()


def bare_call(pipe, frames):
    """The pipeline's backend called bare (BareOpenVino or BareOnnxruntime), its input the first frame's tensor."""
    seg = pipe.segmenter
    return (BareOpenVino if seg.backend == "openvino" else BareOnnxruntime)(seg, seg.preprocess(frames[0].rgb))


def process_frame(pipe, frames, i):
    """``Pipeline.process`` on the ``i``-th frame of the cycled sequence; SW starts over where the sequence does."""
    if i % len(frames) == 0:
        pipe.reset()  # SW state does not carry across the wrap
    f = frames[i % len(frames)]
    return pipe.process(f.rgb, f.depth)


def plain_twin(pipe, k):
    """A pipeline on the same segmenter whose SW filter and projector run without the fast-sw extra's compiled
    paths (``ASCSW_SW_COMPILED=0``: OpenCV's labelling, numpy's sums, matching and projection), or None where
    ``pipe``'s own do not use them (numba not installed)."""
    from ascsw.runtime import DepthProjector, Pipeline, SlidingWindowFilter

    if pipe.sw is None or pipe.sw._components is None:
        return None
    with compiled_paths(False):
        s = pipe.sw.settings()
        sw = SlidingWindowFilter(s.kernel, s.window, s.tolerance, s.match_distance, s.morph, s.connectivity)
        projector = DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"])
    return Pipeline(pipe.segmenter, sw, projector)


def measure(pipe, frames, iterations, warmup=10, plain=None):
    """Call by call: the bare call, Segmenter.score and Pipeline.process (and ``plain``'s process, the same pipeline
    without the compiled paths, when given), one each per iteration, their order rotating."""
    seg = pipe.segmenter
    bare = bare_call(pipe, frames)
    calls = {"bare": lambda f: bare(), "score": lambda f: seg.score(f.rgb),
             "process": lambda f: pipe.process(f.rgb, f.depth)}
    if plain is not None:
        calls["process_plain"] = lambda f: plain.process(f.rgb, f.depth)
    variants = list(calls)
    times = {v: [] for v in variants}
    stages = {"process": {}, "process_plain": {}}
    for i in range(warmup + iterations):
        f = frames[i % len(frames)]
        if i % len(frames) == 0:
            pipe.reset()  # the sequence starts over: SW state does not carry across the wrap
            if plain is not None:
                plain.reset()
        for j in range(len(variants)):
            v = variants[(i + j) % len(variants)]
            t0 = time.perf_counter()
            r = calls[v](f)
            dt = time.perf_counter() - t0
            if i >= warmup:
                times[v].append(dt)
                if v in stages:
                    for k, ms in r.timings.items():
                        stages[v].setdefault(k, []).append(ms / 1e3)
    res = {v: stats(t) for v, t in times.items()}
    out = {"variants": res, "stages_ms": {k: stats(v) for k, v in stages["process"].items()},
           "ratio_process_to_bare": res["process"]["p50"] / res["bare"]["p50"],
           "ratio_score_to_bare": res["score"]["p50"] / res["bare"]["p50"],
           "segmenter": seg.describe(), "inference_precision": seg.inference_precision}
    if plain is not None:
        out["stages_plain_ms"] = {k: stats(v) for k, v in stages["process_plain"].items()}
        out["ratio_process_plain_to_bare"] = res["process_plain"]["p50"] / res["bare"]["p50"]
    return out


def in_blocks(pipe, frames, rounds, length=20):
    """Back-to-back runs, as benchmark_app makes them, without leaving the process: per round a block of
    ``length`` bare calls, one of ``Pipeline.process`` and one of ``Pipeline.stream`` (the network one frame ahead on
    a worker thread while SW and the projector work on the frame before), the blocks' order rotating round by round.
    A streamed frame's time is the interval between results, what a caller with frames waiting sees; its own work
    (its network, SW and projection, each slowed by what runs beside it) is its ``total``. The network's time inside the pipeline loop (its
    ``inference`` stage) against the bare call tells whether the work between frames slows the network itself
    (caches, idle workers)."""
    bare = bare_call(pipe, frames)
    times = {"bare": [], "process": [], "inference": [], "stream": [], "stream_work": []}
    steps = ("bare", "process", "stream")
    i = 0
    for r in range(rounds):
        for step in steps[r % 3:] + steps[:r % 3]:
            if step == "stream":
                pipe.reset()  # a block's frames are one sequence; SW starts over with it
                block = [(f.rgb, f.depth, None) for f in (frames[(i + j) % len(frames)] for j in range(length))]
                i += length
                t0 = time.perf_counter()
                for j, result in enumerate(pipe.stream(block, overlap=True)):
                    t1 = time.perf_counter()
                    if j >= 2:  # the first results pay for the switch and for filling the pipeline
                        times["stream"].append(t1 - t0)
                        times["stream_work"].append(result.timings["total"] / 1e3)
                    t0 = t1
                continue
            for j in range(length):
                t0 = time.perf_counter()
                result = bare() if step == "bare" else process_frame(pipe, frames, i)
                dt = time.perf_counter() - t0
                i += 1
                if j >= 2:  # the first calls of a block pay for the switch
                    times[step].append(dt)
                    if step == "process":
                        times["inference"].append(result.timings["inference"] / 1e3)
    res = {k: stats(v) for k, v in times.items()}
    return {"variants": res, "rounds": rounds, "length": length,
            "ratio_process_to_bare": res["process"]["p50"] / res["bare"]["p50"],
            "ratio_stream_to_bare": res["stream"]["p50"] / res["bare"]["p50"],
            "ratio_inference_to_bare": res["inference"]["p50"] / res["bare"]["p50"]}


def benchmark_app(model_path, threads, seconds=15):
    """OpenVINO's benchmark_app on the file, alone: its median latency (ms), or why there is none."""
    exe = shutil.which("benchmark_app") or str(Path(sys.executable).parent / "benchmark_app")
    if not Path(exe).exists():
        return {"available": False, "why": "benchmark_app is not in this openvino installation"}
    # the runtime's settings: one stream (what the latency hint gives) on a fixed thread count; benchmark_app wants
    # -hint none to take -nthreads
    cmd = [exe, "-m", str(model_path), "-d", "CPU", "-hint", "none", "-nstreams", "1", "-api", "sync", "-nthreads", str(threads),
           "-t", str(seconds)]
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 10 + 120)
    text = out.stdout + out.stderr
    found = {k: re.search(rf"{k}:\s+([\d.]+) ms", text) for k in ("Median", "Average", "Min", "Max")}
    if out.returncode != 0 or not found["Median"]:
        return {"available": True, "failed": text.strip().splitlines()[-3:], "command": " ".join(cmd[1:])}
    shown = [Path(c).name if c == str(model_path) else c for c in cmd[1:]]  # not the temporary folder
    return {"available": True, "command": "benchmark_app " + " ".join(shown),
            **{k.lower() + "_ms": float(m.group(1)) for k, m in found.items() if m}}


def against_benchmark_app(pipe, frames, model_path, threads, rounds, seconds):
    """``Pipeline.process``, ``Pipeline.stream`` and the in-process bare call against benchmark_app on the same file,
    in rounds of ``seconds`` each, the order of the four rotating round by round, so that all see the same load:
    each round's four medians and their ratios (a streamed frame's time is the interval between its results).
    benchmark_app is a process of its own; it cannot be interleaved call by call as the in-process bare call is, so
    on a shared machine short rounds and the median of many are what hold."""
    bare = bare_call(pipe, frames)

    def loop(call):
        times, i, end = [], 0, time.perf_counter() + seconds
        while time.perf_counter() < end:
            t0 = time.perf_counter()
            call(i)
            times.append(time.perf_counter() - t0)
            i += 1
        return float(np.median(times[3:] or times)) * 1e3

    def streamed():
        end = time.perf_counter() + seconds

        def feed():
            i = 0
            while time.perf_counter() < end:
                f = frames[i % len(frames)]
                i += 1
                yield f.rgb, f.depth, None

        pipe.reset()
        intervals, t0 = [], time.perf_counter()
        for _ in pipe.stream(feed(), overlap=True):
            t1 = time.perf_counter()
            intervals.append(t1 - t0)
            t0 = t1
        return float(np.median(intervals[3:] or intervals)) * 1e3

    steps = ("app", "bare", "process", "stream")
    out = []
    for r in range(rounds):
        got = {}
        for step in steps[r % 4:] + steps[:r % 4]:
            if step == "app":
                app = benchmark_app(model_path, threads, seconds)
                if not app.get("median_ms"):
                    return {"failed": app}
                got["benchmark_app_ms"] = app["median_ms"]
            elif step == "bare":
                got["bare_ms"] = loop(lambda i: bare())
            elif step == "process":
                got["process_ms"] = loop(lambda i: process_frame(pipe, frames, i))
            else:
                got["stream_ms"] = streamed()
        got["ratio"] = got["process_ms"] / got["benchmark_app_ms"]
        got["stream_ratio"] = got["stream_ms"] / got["benchmark_app_ms"]
        got["bare_ratio"] = got["bare_ms"] / got["benchmark_app_ms"]
        out.append(got)
        print(f"round {r + 1}: benchmark_app {got['benchmark_app_ms']:.2f} ms, bare call {got['bare_ms']:.2f} ms, "
              f"Pipeline.process {got['process_ms']:.2f} ms ({got['ratio']:.3f}x), Pipeline.stream "
              f"{got['stream_ms']:.2f} ms ({got['stream_ratio']:.3f}x)", flush=True)
    summary = {"rounds": out, "seconds": seconds, "command": app.get("command")}
    for key, name in (("ratio", "ratio"), ("stream_ratio", "stream_ratio"), ("bare_ratio", "bare_ratio")):
        values = [o[key] for o in out]
        summary[f"{name}_median"] = float(np.median(values))
        summary[f"{name}_range"] = [min(values), max(values)]
    return summary


def stand_in(bundle, frames, cover, work, precisions):
    """(the lighter stand-in's bundle, exported under ``work`` in ``precisions``, and what describes it) for
    ``bundle``'s network; its masks cover ``cover`` of the first frame, or what the bundle's fp32 masks cover of the
    first frames."""
    from ascsw.runtime import Segmenter
    from ascsw.runtime.bundle import Bundle
    from benchmarks.lighter_network import HEAD_CHANNELS, WIDTH, lighter_bundle

    seg = Segmenter(bundle, precision="fp32", threads=THREADS)
    reference_cover = float(np.mean([(seg.segment(f.rgb) > 0).mean() for f in frames[:3]]))
    del seg
    cover = reference_cover if cover is None else cover
    if not 0 < cover < 1:
        raise SystemExit(f"bench_overhead: the stand-in's masks would cover {cover:.2%} of the frame (the bundle's "
                         f"cover {reference_cover:.2%}); give --cover, a fraction between 0 and 1")
    print(f"exporting a lighter stand-in for {bundle}'s network (masks covering {cover:.2%})", flush=True)
    lighter = lighter_bundle(bundle, work / "lighter", cover, frames[0].rgb, precisions)
    ref, light = Bundle(bundle).manifest, Bundle(lighter).manifest
    return lighter, {"reference": str(bundle), "architecture": ref.metadata.architecture,
                     "width_mult": WIDTH, "head_channels": HEAD_CHANNELS, "macs": light.complexity.get("macs", 0),
                     "reference_macs": ref.complexity.get("macs", 0), "cover": cover, "reference_cover": reference_cover}


def plot(payload, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = payload["runs"]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 3.8))
    names = [f"{r['backend']}\n{r['precision']} ({r['inference_precision']})" for r in rows]
    xs = np.arange(len(rows))
    for k, (v, colour) in enumerate(zip(VARIANTS, ("#999999", "#4c72b0", "#dd8452"))):
        vals = [r["variants"][v]["p50"] for r in rows]
        ax.bar(xs + (k - 1) * 0.27, vals, 0.27, label={"bare": "bare backend call", "score": "Segmenter.score",
                                                         "process": "Pipeline.process"}[v], color=colour)
    for x, r in zip(xs, rows):
        ax.text(x + 0.27, r["variants"]["process"]["p50"], f"{r['ratio_process_to_bare']:.2f}x", ha="center",
                va="bottom", fontsize=8)
    ax.set_xticks(xs, names, fontsize=8)
    ax.set_ylabel("ms per frame (p50)")
    ax.set_title("call by call, interleaved", fontsize=9)
    ax.legend(fontsize=8)
    for k, (v, colour, label) in enumerate((("bare", "#999999", "bare backend call"),
                                            ("process", "#dd8452", "Pipeline.process"),
                                            ("stream", "#55a868", "Pipeline.stream (interval)"))):
        vals = [r["blocks"]["variants"][v]["p50"] for r in rows]
        bx.bar(xs + (k - 1) * 0.27, vals, 0.27, label=label, color=colour)
    for x, r in zip(xs, rows):
        for k, v in ((0, "process"), (1, "stream")):
            bx.text(x + k * 0.27, r["blocks"]["variants"][v]["p50"], f"{r['blocks'][f'ratio_{v}_to_bare']:.2f}x",
                    ha="center", va="bottom", fontsize=8)
    bx.set_xticks(xs, names, fontsize=8)
    bx.set_title("in blocks of 20, back to back", fontsize=9)
    bx.legend(fontsize=8)
    fig.suptitle(f"Pipeline vs bare backend call ({payload['machine']['cpu']}, shared)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    ap = arguments(__doc__, bundle="?")
    ap.add_argument("--iterations", type=int, default=sized(150, 3))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--precisions", nargs="+", default=["int8", "fp32"])
    ap.add_argument("--backends", nargs="+", default=["openvino", "onnxruntime"])
    ap.add_argument("--app-seconds", type=int, default=sized(15, 1))
    ap.add_argument("--app-rounds", type=int, default=sized(18, 3),
                    help="rounds of benchmark_app, the bare call and Pipeline.process (OpenVINO int8), in turn")
    ap.add_argument("--round-seconds", type=int, default=sized(2, 1), help="seconds of each of the three per round")
    ap.add_argument("--lighter-network", action="store_true",
                    help="measure around a lighter stand-in for the bundle's network (benchmarks/lighter_network.py)")
    ap.add_argument("--cover", type=float, default=None,
                    help="with --lighter-network: the fraction of a frame its masks cover (default: the bundle's "
                         "fp32 masks' on the first frames)")
    ap.add_argument("--out", default=None,
                    help="results name under benchmarks/results/ (default: overhead, or overhead_lighter)")
    ap.add_argument("--code-label", default=None, help="which runtime code ran (e.g. a commit before the change)")
    args = ap.parse_args()
    global THREADS
    THREADS = args.threads
    from ascsw.data.oblique import render_sequence
    from ascsw.runtime import DepthProjector, Pipeline
    from ascsw.runtime.sessions import openvino_available

    bundle = bundle_of(args.bundle)
    seq = render_sequence(42, 0, frames=sized(60, 3))
    frames, k = list(seq), seq.info["intrinsics"]
    out = args.out or ("overhead_lighter" if args.lighter_network else "overhead")
    scratch = tempfile.TemporaryDirectory()
    network = None
    if args.lighter_network:
        bundle, network = stand_in(bundle, frames, args.cover, Path(scratch.name), args.precisions)
    runs = []
    for backend in args.backends:
        if backend == "openvino" and not openvino_available():
            continue
        for precision in args.precisions:
            pipe = Pipeline.from_bundle(bundle, precision=precision, backend=backend, threads=args.threads,
                                        projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"]))
            r = measure(pipe, frames, args.iterations, warmup=sized(10, 1), plain=plain_twin(pipe, k))
            r["blocks"] = in_blocks(pipe, frames, sized(16, 2), sized(20, 3))
            r.update(backend=backend, precision=precision, model_file=pipe.segmenter.model_file)
            runs.append(r)
            print(f"{backend} {precision}: bare {r['variants']['bare']['p50']:.2f} ms, score "
                  f"{r['variants']['score']['p50']:.2f} ms, process {r['variants']['process']['p50']:.2f} ms "
                  f"({r['ratio_process_to_bare']:.3f}x); in blocks: process {r['blocks']['ratio_process_to_bare']:.3f}x,"
                  f" stream {r['blocks']['ratio_stream_to_bare']:.3f}x", flush=True)
            del pipe
    app = {}
    from ascsw.runtime.bundle import Bundle

    b = Bundle(bundle)
    if openvino_available() and "int8" in b.precisions():  # the stand-in has only the precisions measured
        with tempfile.TemporaryDirectory() as tmp:  # the checked bytes, as the runtime reads them
            a = b.artifact("onnx", "int8")
            model, _ = b.read_artifact(a)
            path = Path(tmp) / a.file
            path.write_bytes(model)
            app = benchmark_app(path, args.threads, args.app_seconds)
            if app.get("median_ms") and args.app_rounds > 0:
                pipe = Pipeline.from_bundle(bundle, precision="int8", backend="openvino", threads=args.threads,
                                            projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"]))
                app["alternating"] = against_benchmark_app(pipe, frames, path, args.threads, args.app_rounds,
                                                           args.round_seconds)
                del pipe
    m = machine()
    payload = {"machine": m, "shared_machine": True, "bundle": str(bundle), "frames": "640x480 synthetic oblique "
               "(render_sequence(42, 0), 60 frames, cycled), depth projected", "iterations": args.iterations,
               "threads": args.threads, "runs": runs, "benchmark_app": app, "code": args.code_label or "this checkout"}
    lines = [f"# Pipeline overhead over the bare backend call, {host_label(m)}, {m['cores']} cores, shared with other "
             f"jobs, {m['date']}\n",
             f"Bundle {bundle.name if network is None else 'the stand-in (below)'}; 640x480 frames; {args.threads} "
             f"threads; {args.iterations} interleaved iterations "
             "(bare call, Segmenter.score, Pipeline.process and, with the fast-sw extra, Pipeline.process without its "
             "compiled paths; one each per iteration, rotating order). "
             "Ratios are of the medians. `python -m benchmarks.bench_overhead`.\n",
             "| backend | precision (computes in) | bare p50 / p99 ms | score p50 / p99 ms | process p50 / p99 ms | "
             "score / bare | process / bare |", "|---|---|---|---|---|---|---|"]
    for r in runs:
        v = r["variants"]
        lines.append(f"| {r['backend']} | {r['precision']} ({r['inference_precision']}) | "
                     f"{v['bare']['p50']:.2f} / {v['bare']['p99']:.2f} | {v['score']['p50']:.2f} / {v['score']['p99']:.2f} | "
                     f"{v['process']['p50']:.2f} / {v['process']['p99']:.2f} | {r['ratio_score_to_bare']:.3f}x | "
                     f"**{r['ratio_process_to_bare']:.3f}x** |")
    plain_runs = [r for r in runs if "ratio_process_plain_to_bare" in r]
    if plain_runs:
        lines += ["", "In the same loop, Pipeline.process on the same segmenter with SW and the projector off the fast-sw "
                  "extra's compiled paths (`ASCSW_SW_COMPILED=0`: OpenCV's labelling, numpy's sums, matching and "
                  "projection; the same masks and points):", "",
                  "| backend | precision | process p50 / p99 ms | process without compiled paths p50 / p99 ms | "
                  "sw + projection p50 ms, compiled / without | process / bare | without / bare |",
                  "|---|---|---|---|---|---|---|"]
        for r in plain_runs:
            v, st, sp = r["variants"], r["stages_ms"], r["stages_plain_ms"]
            lines.append(f"| {r['backend']} | {r['precision']} | {v['process']['p50']:.2f} / {v['process']['p99']:.2f} | "
                         f"{v['process_plain']['p50']:.2f} / {v['process_plain']['p99']:.2f} | "
                         f"{st['sw']['p50'] + st['projection']['p50']:.2f} / {sp['sw']['p50'] + sp['projection']['p50']:.2f} | "
                         f"**{r['ratio_process_to_bare']:.3f}x** | {r['ratio_process_plain_to_bare']:.3f}x |")
    lines += ["", "Back to back, in blocks (per round 20 bare calls, 20 Pipeline.process calls and 20 frames through "
              "Pipeline.stream, the order rotating; the network's own time inside the process loop beside the bare "
              "call's; a streamed frame's time is the interval between results, its own work its network, SW and "
              "projection, each slowed by what runs beside it):", "",
              "| backend | precision | bare p50 ms | process p50 ms | network inside the loop p50 ms | "
              "stream p50 / p99 ms per frame | a streamed frame's own work p50 ms | process / bare | stream / bare | "
              "network inside / bare |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in runs:
        b, v = r["blocks"], r["blocks"]["variants"]
        lines.append(f"| {r['backend']} | {r['precision']} | {v['bare']['p50']:.2f} | {v['process']['p50']:.2f} | "
                     f"{v['inference']['p50']:.2f} | {v['stream']['p50']:.2f} / {v['stream']['p99']:.2f} | "
                     f"{v['stream_work']['p50']:.2f} | **{b['ratio_process_to_bare']:.3f}x** | "
                     f"**{b['ratio_stream_to_bare']:.3f}x** | {b['ratio_inference_to_bare']:.3f}x |")
    lines += ["", "Stages inside Pipeline.process (p50 ms):", "",
              "| backend | precision | " + " | ".join(k for k in runs[0]["stages_ms"]) + " |",
              "|---|---|" + "---|" * len(runs[0]["stages_ms"])] if runs else []
    for r in runs:
        lines.append(f"| {r['backend']} | {r['precision']} | " + " | ".join(f"{s['p50']:.2f}" for s in r["stages_ms"].values()) + " |")
    if app.get("median_ms"):
        ov = next((r for r in runs if r["backend"] == "openvino" and r["precision"] == "int8"), None)
        lines += ["", f"OpenVINO's benchmark_app on the same int8 file, run alone afterwards: median {app['median_ms']:.2f} ms "
                  f"(`{app['command']}`)" + (f"; Pipeline.process / benchmark_app = "
                                             f"{ov['variants']['process']['p50'] / app['median_ms']:.3f}x (not interleaved: "
                                             "the machine's load differs between the two)" if ov else "") + "."]
        alt = app.get("alternating", {})
        if alt.get("rounds"):
            lines += ["", f"The same, in turn: {len(alt['rounds'])} rounds of {alt['seconds']} s each of benchmark_app, "
                      "the in-process bare call, Pipeline.process and Pipeline.stream (OpenVINO int8), their order "
                      "rotating, so that all see the same load:", "",
                      "| round | benchmark_app median ms | bare call median ms | Pipeline.process median ms | "
                      "Pipeline.stream median ms per frame | bare / benchmark_app | process / benchmark_app | "
                      "stream / benchmark_app |", "|---|---|---|---|---|---|---|---|"]
            lines += [f"| {i + 1} | {r['benchmark_app_ms']:.2f} | {r['bare_ms']:.2f} | {r['process_ms']:.2f} | "
                      f"{r['stream_ms']:.2f} | {r['bare_ratio']:.3f}x | {r['ratio']:.3f}x | {r['stream_ratio']:.3f}x |"
                      for i, r in enumerate(alt["rounds"])]
            lines += ["", f"Pipeline.process / benchmark_app: median of the rounds **{alt['ratio_median']:.3f}x** "
                      f"(rounds {alt['ratio_range'][0]:.3f}x to {alt['ratio_range'][1]:.3f}x); Pipeline.stream / "
                      f"benchmark_app **{alt['stream_ratio_median']:.3f}x** ({alt['stream_ratio_range'][0]:.3f}x to "
                      f"{alt['stream_ratio_range'][1]:.3f}x); the bare call / "
                      f"benchmark_app {alt['bare_ratio_median']:.3f}x ({alt['bare_ratio_range'][0]:.3f}x to "
                      f"{alt['bare_ratio_range'][1]:.3f}x): how far apart the rounds' loads were, next to the "
                      "call-by-call interleaved ratios above."]
        elif alt:
            lines += ["", f"Alternating rounds: benchmark_app failed: {alt.get('failed')}"]
    elif app:
        lines += ["", f"benchmark_app: {app.get('why') or app.get('failed')}"]
    if args.code_label:
        lines.insert(2, f"Runtime code: {args.code_label}.\n")
    else:
        lines += ["", "What the runtime does around the network (see runtime/segmenter.py FramePath): on OpenVINO the "
                  "frame's layout, colour order and mean/std are folded into the compiled model (graph operations: "
                  "runtime/engines.py FrameProcessing; uint8 NHWC frames passed in shared memory) and the cable mask comes out of the same graph (frames at the "
                  "network's size run a compiled model whose only output is the mask; outputs are read in "
                  "OpenVINO's buffers, not copied), so `inference` above includes them and `preprocess` / "
                  "`resize_back` are a view and a mask copy; a camera size other than the network's is resized on "
                  "uint8 with OpenCV first and its mask made from the logits. The bare call leaves its output "
                  "uncopied too, as benchmark_app does. SW and the projector share the mask's pixels (one scan). On "
                  "onnxruntime the input tensor is reused and the output bound once (IOBinding). Outputs are "
                  "unchanged: pipeline_outputs.md (every mask and point identical on the test sequences, every "
                  "backend and precision). Thresholding at the network's resolution and resizing the mask with "
                  "nearest was measured and left out: beyond the fp32 parity tolerance (mask_resize.md). SW on "
                  "noisy masks: sw_noisy.md. The same benchmark on the code before this change: overhead_before.md."]
    if network is not None:
        payload["network"] = network
        lines.insert(2, f"Network: a lighter stand-in for {network['reference']}'s (benchmarks/lighter_network.py: "
                        f"{network['architecture']} at width {network['width_mult']}, head {network['head_channels']}, "
                        f"random weights, {network['macs'] / 1e9:.1f} GMACs against the bundle's "
                        f"{network['reference_macs'] / 1e9:.1f}; its fp32 mask covers {network['cover']:.1%} of the "
                        f"first frame, the bundle's {network['reference_cover']:.1%} of the first frames): what the "
                        "stages around a network cost in milliseconds, with the same frames, preprocessing, SW and "
                        "depth; not the bundle's own ratio.\n")
    scratch.cleanup()
    save(out, payload, "\n".join(lines) + "\n")
    if runs:
        plot(payload, results_dir() / f"{out}.png")


if __name__ == "__main__":
    command(main)
