"""Corpus evaluation throughput: 1 and 2 local worker processes, and a local Ray head with 2 CPUs.

A corpus of synthetic oblique sequences (seed 61, 640x480) through the default export, each run into a fresh
output folder so nothing is resumed. Frames per second of the driver's wall time. Run:
    python -m benchmarks.bench_corpus [SEQUENCES] [FRAMES]        (default 8 x 40)
Writes benchmarks/results/corpus.md and .json.
"""
import datetime
import json
import os
import shutil
import tempfile
from pathlib import Path

from ascsw.bench.device import host_info
from benchmarks.common import arguments, command, default_bundle, results_dir, sized


def main():
    from ascsw.corpus.jobs import run_corpus
    from ascsw.corpus.units import Job
    from ascsw.data.io import write_oblique
    from ascsw.runtime.bundle import Bundle

    ap = arguments(__doc__)
    ap.add_argument("sequences", nargs="?", type=int, default=sized(8, 2), help="synthetic sequences (default 8)")
    ap.add_argument("frames", nargs="?", type=int, default=sized(40, 3), help="frames in each (default 40)")
    args = ap.parse_args()
    n, frames = args.sequences, args.frames
    bundle = default_bundle()  # before the corpus is written: a wrong $ASCSW_BENCH_BUNDLE ends it at once
    out_dir = results_dir()
    work = Path(tempfile.mkdtemp())
    write_oblique(work / "corpus", n, frames, seed=61, workers=os.cpu_count() or 1)
    sha = Bundle(bundle).manifest_sha256
    rows = []
    for label, workers, address in (("local, 1 process", 1, None), ("local, 2 processes", 2, None),
                                    ("Ray, local head, 2 CPUs", 1, "ray")):
        job = Job(kind="eval", manifest_sha256=sha, bundle_path=str(bundle), threads=2 if workers == 1 and not address else 1,
                  backend="onnxruntime", precision="int8")
        out = work / label.replace(" ", "_").replace(",", "")
        if address:
            from ascsw.testbeds.cluster import LocalHead

            # stopped by its process group, never `ray stop` (which stops every Ray node on the machine)
            with LocalHead(work / "head", cpus=2) as head:
                os.environ["RAY_AUTH_TOKEN"] = head.env["RAY_AUTH_TOKEN"]
                os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
                r = run_corpus([str(work / "corpus")], job, str(out), ray_address=head.address, quiet=True)
        else:
            r = run_corpus([str(work / "corpus")], job, str(out), workers=workers, quiet=True)
        rows.append({"run": label, "recordings": r["recordings"], "frames": r["frames_this_run"], "wall_s": r["wall_s"],
                     "frames_per_s": r["frames_per_s"], "miou_with_sw": r["pooled"]["with_sw"]["miou"]})
        print(rows[-1], flush=True)
    same = len({round(x["miou_with_sw"], 12) for x in rows}) == 1
    record = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "host": host_info(),
              "corpus": {"sequences": n, "frames_each": frames, "resolution": "640x480"}, "rows": rows,
              "identical_pooled_miou": same}
    (out_dir / "corpus.json").write_text(json.dumps(record, indent=2))
    lines = [f"# Corpus evaluation throughput ({record['host']['cpu']}, {record['host']['cores']} cores), {record['date']}\n",
             f"{n} synthetic sequences x {frames} frames at 640x480, default export int8 on onnxruntime, SW on and off. "
             "`python -m benchmarks.bench_corpus`.\n", "| run | recordings | frames | wall (s) | frames/s |", "|---|---|---|---|---|"]
    for x in rows:
        lines.append(f"| {x['run']} | {x['recordings']} | {x['frames']} | {x['wall_s']:.1f} | {x['frames_per_s']:.1f} |")
    lines.append(f"\nPooled mIoU with SW identical in every run: {same}.")
    (out_dir / "corpus.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    command(main)
