"""Resident memory of the pipeline over many frames (default 20,000): it must stay flat.

Run: python -m benchmarks.bench_memory [BUNDLE] [FRAMES]; writes benchmarks/results/memory.{json,md}.
"""

from ascsw.data.oblique import render_sequence
from ascsw.runtime import DepthProjector, Pipeline, SlidingWindowFilter
from ascsw.runtime.segmenter import Segmenter
from benchmarks.common import arguments, bundle_of, command, machine, save, sized

WARMUP = sized(1000, 0)  # frames before the resident size is expected to settle


def rss_mb():
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024


def main():
    ap = arguments(__doc__, bundle="?")
    ap.add_argument("frames", nargs="?", type=int, default=sized(20000, 10), help="frames to run (default 20,000)")
    args = ap.parse_args()
    bundle, n = str(bundle_of(args.bundle)), args.frames
    seq = render_sequence(5, 0, frames=sized(40, 3))
    frames, k = list(seq), seq.info["intrinsics"]
    seg = Segmenter(bundle, precision="int8", threads=2)  # backend "auto": OpenVINO on a CPU where installed
    pipe = Pipeline(seg, SlidingWindowFilter(), DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"]))
    trace = []
    for i in range(n):
        f = frames[i % len(frames)]
        pipe.process(f.rgb, f.depth)
        if i % 500 == 0:
            trace.append((i, rss_mb()))
    trace.append((n, rss_mb()))
    after_warmup = [r for i, r in trace if i >= WARMUP]
    h, w = seg.metadata.input_size
    payload = {"machine": machine(), "frames": n, "segmenter": seg.describe(), "network_input": [h, w], "rss_mb": trace,
               "growth_after_1000_frames_mb": max(after_warmup) - min(after_warmup)}
    save("memory", payload, f"# Resident memory over {n} frames ({payload['machine']['date']}, "
         f"{payload['machine']['cpu']})\n\n{h}x{w} network input, {seg.describe()}.\n\n"
         f"RSS after warm-up: {min(after_warmup):.1f} .. {max(after_warmup):.1f} MB "
         f"(growth {payload['growth_after_1000_frames_mb']:.2f} MB)\n")


if __name__ == "__main__":
    command(main)
