"""onnxruntime against OpenVINO on this CPU: the same bundle artifacts, every pipeline interleaved in one run.

For 1 and 2 threads: onnxruntime fp32 and int8, OpenVINO with the fp32 graph in f32 and in bf16 (its default
on CPUs with AMX) and with the int8 QDQ graph. Per pipeline: median / p99 end to end (preprocess, inference,
resize back, SW, projection) and inference alone, FPS, the precision OpenVINO's kernels really ran in, and the
mask agreement and IoU against the onnxruntime fp32 masks on the same frames. Run:
    python -m benchmarks.bench_backends [BUNDLE ...]   (default: the default export)
Writes benchmarks/results/backends.md and .json.
"""
import datetime
import json

import numpy as np

from ascsw.bench.device import host_info
from ascsw.bench.measure import measure_pipelines, synthetic_frames
from ascsw.runtime import DepthProjector, Pipeline
from ascsw.runtime.agreement import iou
from benchmarks.common import arguments, bundle_of, command, results_dir, sized

CONFIGS = [("onnxruntime", "fp32", "auto"), ("onnxruntime", "int8", "auto"), ("openvino", "fp32", "f32"),
           ("openvino", "fp32", "bf16"), ("openvino", "int8", "auto")]


def main():
    given = arguments(__doc__, bundle="*").parse_args().bundle
    bundles = [str(bundle_of(b)) for b in given] if given else [str(bundle_of(None))]
    frames, k = synthetic_frames(sized(24, 3), 640, 480)
    protocol = sized({"warmup_s": 1.0, "duration_s": 4.0, "min_iterations": 60},
                     {"warmup_s": 0.0, "duration_s": 0.0, "min_iterations": 2})
    out = results_dir()
    rows = []
    for bundle in bundles:
        for threads in sized((1, 2), (1,)):
            pipes, labels = [], []
            for backend, precision, hint in CONFIGS:
                pipes.append(Pipeline.from_bundle(bundle, precision=precision, backend=backend, threads=threads,
                                                  inference_precision=hint,
                                                  projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"])))
                labels.append((backend, precision, hint))
            ref = [pipes[0].segmenter.segment(f[0]) > 0 for f in frames]
            stats = measure_pipelines(pipes, frames, protocol)
            for (backend, precision, hint), pipe, st in zip(labels, pipes, stats):
                masks = [pipe.segmenter.segment(f[0]) > 0 for f in frames]
                rows.append({"bundle": bundle, "input": "x".join(map(str, pipe.segmenter.metadata.input_size)),
                             "threads": threads, "backend": backend, "artifact": precision,
                             "computes_in": pipe.segmenter.inference_precision, "engine": pipe.segmenter.describe(),
                             "pipeline_ms": st["stages_ms"]["total"], "inference_ms": st["stages_ms"]["inference"],
                             "fps": 1000 / st["stages_ms"]["total"]["median"], "iterations": st["iterations"],
                             "mask_agreement_vs_ort_fp32": float(np.mean([np.mean(a == b) for a, b in zip(masks, ref)])),
                             "mask_iou_vs_ort_fp32": iou(np.stack(masks), np.stack(ref))})
    record = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "host": host_info(),
              "protocol": protocol, "rows": rows}
    (out / "backends.json").write_text(json.dumps(record, indent=2))
    lines = [f"# Backends on this CPU ({record['host']['cpu']}, {record['host']['cores']} cores), {record['date']}\n",
             "Every pipeline of one bundle and thread count interleaved frame by frame (640x480 frames, SW and projection "
             "on). `python -m benchmarks.bench_backends`.\n",
             "| input | threads | backend | artifact | computes in | pipeline p50 (ms) | p99 | inference p50 | FPS | "
             "vs onnxruntime int8 (pipeline) | vs onnxruntime fp32 | mask IoU vs ORT fp32 |", "|" + "---|" * 12]
    for r in rows:
        base = {p: next(x for x in rows if x["bundle"] == r["bundle"] and x["threads"] == r["threads"] and
                        x["backend"] == "onnxruntime" and x["artifact"] == p) for p in ("int8", "fp32")}
        lines.append(f"| {r['input']} | {r['threads']} | {r['backend']} | {r['artifact']} | {r['computes_in']} | "
                     f"{r['pipeline_ms']['median']:.2f} | {r['pipeline_ms']['p99']:.2f} | {r['inference_ms']['median']:.2f} | "
                     f"{r['fps']:.1f} | {base['int8']['pipeline_ms']['median'] / r['pipeline_ms']['median']:.2f}x | "
                     f"{base['fp32']['pipeline_ms']['median'] / r['pipeline_ms']['median']:.2f}x | "
                     f"{r['mask_iou_vs_ort_fp32']:.4f} |")
    (out / "backends.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    command(main)
