"""PyTorch eager vs onnxruntime fp32 vs int8 on this CPU, interleaved in one process, 2 threads.

Run: python -m benchmarks.bench_inference [BUNDLE]   (default: the default export)
Writes benchmarks/results/inference.{json,md}. The int8 quality figures come from the bundle's parity report.
"""
import time

import torch

from ascsw import checkpoint
from ascsw.runtime.bundle import Bundle
from ascsw.runtime.sessions import create_session
from benchmarks.common import arguments, bundle_of, command, machine, save, sized, stats

THREADS, ROUNDS = 2, sized(300, 3)


def main():
    bundle = bundle_of(arguments(__doc__, bundle="?").parse_args().bundle)
    manifest = Bundle(bundle).manifest.to_dict()  # read through the contract (checked), used as data below
    torch.set_num_threads(THREADS)
    model = checkpoint.load(manifest["source_checkpoint"]["path"])
    # sessions as the runtime makes them (checked bytes, no spinning workers stealing the next runner's cores)
    runners = {"pytorch_eager_fp32": lambda x: model(torch.from_numpy(x))}
    b = Bundle(bundle)
    for precision in ("fp32", "int8"):
        artifact = b.artifact("onnx", precision)
        model_bytes, external = b.read_artifact(artifact)
        s, _ = create_session(model_bytes, f"{bundle}/{artifact.file}", threads=THREADS, external=external)
        runners[f"ort_{precision}"] = (lambda s: lambda x: s.run(None, {s.get_inputs()[0].name: x}))(s)
    x = b.reference()["x"][:1]
    samples = {k: [] for k in runners}
    with torch.no_grad():
        for _ in range(sized(20, 1)):
            for f in runners.values():
                f(x)
        for _ in range(ROUNDS):  # interleaved: one call of each per round
            for k, f in runners.items():
                t = time.perf_counter()
                f(x)
                samples[k].append(time.perf_counter() - t)
    res = {k: stats(v) for k, v in samples.items()}
    ratio = res["ort_fp32"]["p50"] / res["ort_int8"]["p50"]
    parity = {a["file"]: a["parity"] for a in manifest["artifacts"]}
    payload = {"machine": machine(), "threads": THREADS, "rounds": ROUNDS, "latency_ms": res,
               "int8_speedup_vs_ort_fp32_median": ratio, "ort_fp32_speedup_vs_eager": res["pytorch_eager_fp32"]["p50"] / res["ort_fp32"]["p50"],
               "parity": parity, "int8_structure": next(a for a in manifest["artifacts"] if a["precision"] == "int8")["cpu_structure"]}
    m = payload["machine"]
    lines = [f"# Inference on {m['cpu']} ({m['cores']} cores), {THREADS} threads, {m['date']}\n",
             f"onnxruntime {m['onnxruntime']}, torch {m.get('torch')}; {ROUNDS} interleaved rounds, batch 1, {'x'.join(map(str, x.shape[2:]))} input.\n",
             "| runner | p50 ms | p90 ms | p99 ms |", "|---|---|---|---|"]
    for k, v in res.items():
        lines.append(f"| {k} | {v['p50']:.2f} | {v['p90']:.2f} | {v['p99']:.2f} |")
    p8 = parity.get("model.int8.onnx", {})
    lines += [f"\nint8 / fp32 onnxruntime speed-up (medians, same run): **{ratio:.2f}x**",
              f"int8 quality vs the PyTorch reference: mask IoU {p8.get('mask_iou', float('nan')):.4f}, "
              f"cable IoU drop {p8.get('cable_iou_drop', float('nan')):+.4f} ({manifest['parity']['frames']} parity frames)"]
    save("inference", payload, "\n".join(lines) + "\n")


if __name__ == "__main__":
    command(main)
