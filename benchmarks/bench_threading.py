"""Where the int8 pipeline's time goes on this CPU, and what threading choices buy (the README's 100 FPS note).

1. onnxruntime's profiler over the int8 graph: time per operator type and the heaviest nodes.
2. The int8 pipeline at 640x480, each mode in its own process (a spinning session steals cores from
   whatever runs beside it, so they cannot share one): 2 threads without spinning (the runtime's choice),
   2 threads with spinning, and two 1-thread sessions on alternate frames (throughput; SW stays in order).
Run: python -m benchmarks.bench_threading [BUNDLE]; writes benchmarks/results/threading.{json,md}.
"""
import collections
import json
import os
import subprocess
import sys
import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from benchmarks.common import arguments, bundle_of, command, machine, save, sized

FRAMES = sized(600, 6)


def profile_ops(bundle):
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.sessions import create_session

    b = Bundle(bundle)
    artifact = b.artifact("onnx", "int8")
    model, external = b.read_artifact(artifact)  # checked bytes, through the one session factory
    sess, _ = create_session(model, f"{bundle}/{artifact.file}", threads=2, external=external,
                             profile_prefix=os.path.join(os.environ.get("TMPDIR", "/tmp"), "ascsw_int8_profile"))
    h, w = b.manifest.metadata.input_size
    x = np.random.default_rng(0).random((1, 3, h, w), np.float32)
    name = sess.get_inputs()[0].name
    runs = sized(50, 2)
    for _ in range(runs):
        sess.run(None, {name: x})
    trace = sess.end_profiling()
    by_op, by_node = collections.Counter(), collections.Counter()
    with open(trace) as f:
        for e in json.load(f):
            if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
                by_op[e["args"]["op_name"]] += e["dur"] / runs / 1e3
                by_node[e["name"][: -len("_kernel_time")]] += e["dur"] / runs / 1e3
    os.remove(trace)
    return {"ops_ms": dict(by_op.most_common()), "top_nodes_ms": dict(by_node.most_common(5)),
            "total_ms": sum(by_op.values())}


def run_mode(bundle, mode):
    """Frames per second and median per-frame latency of one mode, in this process."""
    from ascsw.data.oblique import render_sequence
    from ascsw.runtime import DepthProjector, Pipeline, SlidingWindowFilter
    from ascsw.runtime.segmenter import Segmenter

    seq = render_sequence(42, 0, frames=sized(60, 3))
    frames, k = list(seq), seq.info["intrinsics"]
    proj = DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"], voxel_size=0.02)
    sw = SlidingWindowFilter()
    latencies = []
    if mode in ("latency", "latency_spin"):
        pipe = Pipeline(Segmenter(bundle, precision="int8", threads=2, spin=mode == "latency_spin", backend="onnxruntime"), sw, proj)
        for f in frames[:sized(10, 1)]:
            pipe.process(f.rgb, f.depth)
        t0 = time.perf_counter()
        for i in range(FRAMES):
            f = frames[i % len(frames)]
            s = time.perf_counter()
            pipe.process(f.rgb, f.depth)
            latencies.append(time.perf_counter() - s)
    else:  # two 1-thread sessions segment alternate frames; SW and projection run in frame order here
        segs = [Segmenter(bundle, precision="int8", threads=1, backend="onnxruntime") for _ in range(2)]
        for s in segs:
            s.segment(frames[0].rgb)
        pool, inflight = ThreadPoolExecutor(2), deque()

        def finish():
            start, f, job = inflight.popleft()
            proj.project(sw.update(job.result()), f.depth)
            latencies.append(time.perf_counter() - start)

        t0 = time.perf_counter()
        for i in range(FRAMES):
            f = frames[i % len(frames)]
            inflight.append((time.perf_counter(), f, pool.submit(segs[i % 2].segment, f.rgb)))
            if len(inflight) == 2:
                finish()
        while inflight:
            finish()
    wall = time.perf_counter() - t0
    lat = np.asarray(latencies) * 1e3
    return {"fps": FRAMES / wall, "latency_p50_ms": float(np.median(lat)), "latency_p99_ms": float(np.percentile(lat, 99))}


def main():
    ap = arguments(__doc__, bundle="?")
    ap.add_argument("--mode", choices=("latency", "latency_spin", "two_sessions"),
                    help="run one mode on BUNDLE and print its figures as JSON (how the script runs each mode in a "
                         "process of its own)")
    args = ap.parse_args()
    bundle = str(bundle_of(args.bundle))
    if args.mode:
        print(json.dumps(run_mode(bundle, args.mode)))
        return
    prof = profile_ops(bundle)
    modes = {m: [] for m in ("latency", "latency_spin", "two_sessions")}
    for _ in range(sized(2, 1)):  # alternate the modes twice: the machine's load drifts
        for m in modes:
            out = subprocess.run([sys.executable, "-m", "benchmarks.bench_threading", bundle, "--mode", m],
                                 check=True, capture_output=True, text=True).stdout
            modes[m].append(json.loads(out.strip().splitlines()[-1]))
    payload = {"machine": machine(), "frames_per_run": FRAMES, "int8_profile": prof, "modes": modes}
    mach = payload["machine"]
    lines = [f"# int8 pipeline: profile and threading modes, {mach['cpu']} ({mach['cores']} cores), {mach['date']}\n",
             f"onnxruntime profiler, int8 graph, 2 threads: {prof['total_ms']:.2f} ms of kernels per run\n",
             "| operator | ms per run |", "|---|---|"]
    lines += [f"| {op} | {ms:.3f} |" for op, ms in prof["ops_ms"].items()]
    lines += ["\nHeaviest nodes: " + ", ".join(f"{n} {ms:.2f} ms" for n, ms in prof["top_nodes_ms"].items()),
              "\n640x480 frames through preprocess, int8 inference, resize back, SW and projection; each run in its own "
              f"process, {FRAMES} frames, modes alternated twice.\n",
              "| mode | FPS (runs) | latency p50 ms | latency p99 ms |", "|---|---|---|---|"]
    for m, runs in modes.items():
        cells = [", ".join(f"{r[key]:.1f}" for r in runs) for key in ("fps", "latency_p50_ms", "latency_p99_ms")]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    save("threading", payload, "\n".join(lines) + "\n")


if __name__ == "__main__":
    command(main)
