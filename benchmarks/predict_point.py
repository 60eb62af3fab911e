"""Predict a published Jetson Orin TensorRT latency from a model's graph, as ascsw-bench's estimator does, and
print the band the project quotes for networks like it.

For checking the estimator on a point it was not fitted on: look a measurement up (model, precision, device,
power mode, what it timed), export that model to ONNX with static shapes (or name one of
benchmarks/reference_models.py at a resolution), and compare. The fit is the one ascsw-bench uses (all of
ascsw/bench/published_points.json); the band is the held-out error of the published points of the same family
(the share of depthwise convolutions, ascsw.bench.estimate.family) at the same precision, or "unchecked".

  python -m benchmarks.predict_point MODEL.onnx --precision fp16 --power-mode 15W --timed host --published 7.3
  python -m benchmarks.predict_point --model yolov8s --size 320x320 --precision int8 --power-mode MAXN_SUPER
  python -m benchmarks.predict_point --model efficientvit_seg_b1_ade20k --size 512x512 --precision fp16 \\
      --device agx-orin-devkit --timed host --published 4.0

--timed gpu_compute: the GPU's own time (trtexec "GPU Compute Time", CUDA events); host: with the input and
output copies (trtexec "Latency", a framework's inference time). --device: orin-nano-8gb (default; the GPU
clock comes from --power-mode, the bandwidth is 102 GB/s on Super firmware (JetPack 6.2+), 68 before it:
--bandwidth-gbs) or agx-orin-devkit (16 SMs, 1.3 GHz, 204.8 GB/s unless --gpu-clock-mhz / --bandwidth-gbs).
"""
import argparse
import json
import sys
from pathlib import Path

from ascsw.bench import estimate
from ascsw.runtime.sizes import parse_hw
from ascsw.errors import AscswError
from ascsw.profiles import load_profile, value


def graph_of_onnx(path: Path):
    """Per-node costs and fp32 I/O bytes of an ONNX file, simplified as the exporter simplifies its own graphs."""
    import onnx

    from ascsw.export.onnx_export import simplify
    from benchmarks.make_reference_graphs import costs_of

    try:
        model = onnx.load(str(path))
    except Exception as exc:  # onnx raises DecodeError, OSError, ... for a file that is not a model
        raise AscswError(f"{path}: not a readable ONNX model ({exc.__class__.__name__}: {exc})") from None
    io_values = list(model.graph.input) + list(model.graph.output)
    dynamic = [v.name for v in io_values for d in v.type.tensor_type.shape.dim if not d.HasField("dim_value")]
    if dynamic:
        raise AscswError(f"{path}: inputs/outputs {sorted(set(dynamic))} have dynamic dimensions; export the model with "
                         "static shapes (batch 1, the published resolution)")
    return costs_of(simplify(model))


def graph_of_reference(name: str, size):
    """A reference architecture (random weights, the classes its source timed) at SIZE, exported as the shipped
    reference graphs were."""
    from ascsw.export.fuse import fold_batchnorm
    from benchmarks.make_reference_graphs import graph_of
    from benchmarks.reference_models import MODELS

    if name not in MODELS:
        raise AscswError(f"--model {name}: not one of {', '.join(sorted(MODELS))}")
    return graph_of(fold_batchnorm(MODELS[name]().eval()), size)


def device_of(args, profile):
    """(GPU clock MHz, bandwidth GB/s, SMs) of the point's device."""
    devices = estimate.published().get("devices", {})
    if args.device not in devices:
        raise AscswError(f"--device {args.device}: one of {', '.join(sorted(devices))}")
    dev = devices[args.device]
    if args.device == "orin-nano-8gb":
        modes = profile["hardware"].get("power_modes", {})
        if args.power_mode not in modes:
            raise AscswError(f"--power-mode {args.power_mode}: profile {profile['name']} has {', '.join(modes)}")
        clock = float(modes[args.power_mode]["gpu_clock_mhz"])
        bandwidth = float(value(profile["hardware"]["memory_bandwidth_gbs"]))
    else:
        clock, bandwidth = float(dev["max_gpu_clock_mhz"]), float(dev["memory_bandwidth_gbs"])
    return args.gpu_clock_mhz or clock, args.bandwidth_gbs or bandwidth, dev.get("sm_count")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("onnx", nargs="?", type=Path, help="the model, static shapes")
    p.add_argument("--model", help="instead of a file: a reference architecture (benchmarks/reference_models.py)")
    p.add_argument("--size", default="640x640", help="HxW for --model (default 640x640)")
    p.add_argument("--precision", required=True, choices=("fp32", "fp16", "int8"))
    p.add_argument("--device", default="orin-nano-8gb", help="orin-nano-8gb (default) or agx-orin-devkit")
    p.add_argument("--power-mode", default="MAXN_SUPER", help="Orin Nano: a power mode of the profile (its GPU clock)")
    p.add_argument("--gpu-clock-mhz", type=float, help="the GPU clock (default: the power mode's, or the device's top)")
    p.add_argument("--bandwidth-gbs", type=float, help="memory bandwidth (default: the profile's or the device's)")
    p.add_argument("--timed", default="gpu_compute", choices=("gpu_compute", "host"))
    p.add_argument("--published", type=float, help="the published latency (ms), to print the error")
    p.add_argument("--profile", default="orin-nano")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    try:
        if (args.onnx is None) == (args.model is None):
            raise AscswError("give an ONNX file or --model NAME, not both or neither")
        profile = load_profile(args.profile)
        clock, bandwidth, sms = device_of(args, profile)
        if args.model:
            nodes, io_bytes = graph_of_reference(args.model, parse_hw(args.size, "--size"))
        else:
            if not args.onnx.is_file():
                raise AscswError(f"{args.onnx} does not exist")
            nodes, io_bytes = graph_of_onnx(args.onnx)
        est = estimate.calibrated(profile)
        predicted = est.predict_at(nodes, args.precision, clock, bandwidth, io_bytes, host=args.timed == "host",
                                   sms=sms)
        if predicted is None:
            raise AscswError(f"the estimator has no TensorRT fit for {args.precision} on {profile['name']}")
    except AscswError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    band = est.band_for(nodes, args.precision)
    row = {"model": str(args.model or args.onnx), "precision": args.precision, "device": args.device,
           "power_mode": args.power_mode if args.device == "orin-nano-8gb" else None, "gpu_clock_mhz": clock,
           "bandwidth_gbs": bandwidth, "sm_count": sms, "timed": args.timed,
           "gflops": 2 * sum(n["macs"] for n in nodes) / 1e9,
           "convs": sum(n["kind"] in estimate.CONV_KINDS for n in nodes),
           "kernels": len(estimate.tensorrt_kernels(nodes)), "family": band["family"],
           "likeness": band["likeness"], "predicted_ms": predicted, "band": band}
    if args.published:
        row["published_ms"] = args.published
        row["error_pct"] = 100 * (predicted - args.published) / args.published
        row["inside_band"] = bool(band.get("points")) and abs(row["error_pct"]) <= band["max_abs_pct"]
    if args.json:
        print(json.dumps(row, indent=2))
    else:
        where = f"{args.power_mode}, " if args.device == "orin-nano-8gb" else ""
        print(f"{row['model']}: {row['gflops']:.2f} GFLOPs, {row['convs']} convolutions, {row['kernels']} TensorRT "
              f"kernels; TensorRT {args.precision} on {args.device} ({where}{clock:.0f} MHz, {bandwidth:.0f} GB/s), "
              f"{args.timed}: predicted {predicted:.2f} ms" + (f", published {args.published} ms, error "
                                                               f"{row['error_pct']:+.1f}%" if args.published else ""))
        print(estimate.describe_band(band) + ("" if not args.published or not band.get("points") else
                                              f"; this point {'inside' if row['inside_band'] else 'OUTSIDE'} its max"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
