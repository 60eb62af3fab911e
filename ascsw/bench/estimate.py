"""Latency estimates for a target device from the exported graph, without the device.

Two runtimes, two models of time, each calibrated on published measurements and checked on held-out ones:

* TensorRT (the deployment path). TensorRT fuses BatchNorm, activations and residual adds into the
  convolutions, so the graph is costed as its convolutions plus the layers it cannot fuse:
  time = sum over convs of max(s x FLOPs / (peak x clock ratio x kind efficiency), bytes / (bandwidth x 0.6))
       + L x (number of convs) + sum over unfusable layers of bytes / (bandwidth x 0.6)  [+ copies for host timings]
  with a compute scale s (1 / achieved fraction of peak) and a per-kernel overhead L fitted per precision on
  the published Orin Nano points of published_points.json (YOLOv8 n-x, YOLOX-S; GPU compute, host or framework
  timings, at the power mode each states: the peak scales with that mode's GPU clock). Every point is also
  predicted from a fit without it (leave-one-out): those errors are the band an estimate is quoted with.
  Depthwise convolutions (ours, not in the YOLO family) keep a prior efficiency of 0.15 that no point checks.
* PyTorch eager (the paper's Table II runtime, inferred): a roofline over every node with one scale, fitted
  on the paper's DeepLabV3+ point and checked on its ASCNet point.

Profiles without points of their own (TX1, Orin Nano 4 GB) borrow Orin Nano 8 GB's fitted parameters with
their own peaks and bandwidth, labelled "transferred". Every estimate is labelled "estimated".
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ascsw.profiles import value

KIND_EFFICIENCY = {"Conv": 1.0, "DepthwiseConv": 0.15}
OTHER_EFFICIENCY = 0.3
MEMORY_EFFICIENCY = 0.6
BYTES_SCALE = {"fp32": 1.0, "fp16": 0.5, "int8": 0.25}
CONV_KINDS = ("Conv", "DepthwiseConv")
# what TensorRT fuses into the convolution before it (or elides): no kernel, no memory traffic of their own
FUSED_OPS = ("Relu", "Clip", "Sigmoid", "Mul", "Add", "LeakyRelu", "BatchNormalization", "Identity", "HardSwish",
             "Reshape", "Flatten", "Squeeze", "Unsqueeze", "Shape", "Constant", "Cast", "Gather", "Slice", "Split")
COPY_BANDWIDTH_GBS = 10.6  # H2D + D2H on Orin Nano: (host - GPU compute) / I/O bytes of the hokwangchoi YOLOv8n pairs
HERE = Path(__file__).resolve().parent
REFERENCE_GRAPHS = HERE / "reference_graphs.json"
PUBLISHED_POINTS = HERE / "published_points.json"
S_GRID = np.exp(np.linspace(math.log(0.05), math.log(200.0), 300))
L_GRID = np.linspace(0.0, 0.25, 126)  # ms per kernel


def reference_graphs() -> Dict[str, Any]:
    return json.loads(REFERENCE_GRAPHS.read_text())


def published_points() -> List[Dict[str, Any]]:
    return json.loads(PUBLISHED_POINTS.read_text())["points"]


def peak_flops(profile: Dict[str, Any], precision: str) -> float:
    hw = profile["hardware"]
    key = {"fp32": "peak_fp32_tflops", "fp16": "peak_fp16_tflops", "int8": "peak_int8_tops"}[precision]
    v = value(hw.get(key)) or 0.0
    return float(v) * 1e12


def max_gpu_clock(profile: Dict[str, Any]) -> float:
    modes = profile["hardware"].get("power_modes", {}) or {}
    clocks = [float(m["gpu_clock_mhz"]) for m in modes.values() if isinstance(m, dict) and "gpu_clock_mhz" in m]
    return max(clocks) if clocks else 0.0


def roofline_ms(nodes: Sequence[Dict[str, Any]], peak: float, bandwidth_gbs: float, precision: str,
                compute_scale: float = 1.0) -> float:
    """PyTorch eager: the sum over every node of max(compute time x compute_scale, memory time)."""
    scale = BYTES_SCALE[precision]
    bw = bandwidth_gbs * 1e9 * MEMORY_EFFICIENCY
    total = 0.0
    for n in nodes:
        eff = KIND_EFFICIENCY.get(n.get("kind", n["op"]), OTHER_EFFICIENCY)
        total += max(compute_scale * n["flops"] / (peak * eff), n["bytes"] * scale / bw)
    return total * 1e3


def fit_scale(nodes, peak: float, bandwidth_gbs: float, precision: str, target_ms: float) -> float:
    """The compute scale (1 / achieved fraction of peak) that makes the roofline meet a measured latency."""
    lo, hi = 1e-3, 1e4
    for _ in range(200):  # roofline_ms rises monotonically with the scale
        mid = (lo * hi) ** 0.5
        if roofline_ms(nodes, peak, bandwidth_gbs, precision, mid) < target_ms:
            lo = mid
        else:
            hi = mid
    return (lo * hi) ** 0.5


class TensorRTTerms:
    """A graph's cost terms for the TensorRT model at one precision, peak and bandwidth (milliseconds)."""

    def __init__(self, nodes: Sequence[Dict[str, Any]], peak: float, bandwidth_gbs: float, precision: str,
                 io_bytes: float = 0.0, host: bool = False, clock_ratio: float = 1.0):
        bw = bandwidth_gbs * 1e9 * MEMORY_EFFICIENCY
        scale = BYTES_SCALE[precision]
        convs = [n for n in nodes if n.get("kind") in CONV_KINDS]
        self.compute = np.array([n["flops"] / (peak * KIND_EFFICIENCY[n["kind"]]) for n in convs]) * 1e3
        self.memory = np.array([n["bytes"] * scale / bw for n in convs]) * 1e3
        self.unfused = sum(n["bytes"] * scale / bw for n in nodes
                           if n.get("kind") not in CONV_KINDS and n["op"] not in FUSED_OPS) * 1e3
        self.kernels = len(convs) / clock_ratio  # a small kernel's fixed cost runs at the GPU's clock too
        self.copies = io_bytes / (COPY_BANDWIDTH_GBS * 1e9) * 1e3 if host else 0.0

    def ms(self, s, overhead):
        """Time for compute scales ``s`` (array) and per-kernel overheads ``overhead`` (array), broadcast."""
        s = np.asarray(s, float)
        conv = np.maximum(s[..., None] * self.compute, self.memory).sum(-1)
        return conv + np.asarray(overhead, float) * self.kernels + self.unfused + self.copies


def fit_tensorrt(terms: Sequence[TensorRTTerms], observed: Sequence[float]) -> Tuple[float, float]:
    """(compute scale, per-kernel overhead ms) minimising the squared log error over the points (grid search)."""
    y = np.log(np.asarray(observed, float))
    err = np.zeros((len(S_GRID), len(L_GRID)))
    for t, yi in zip(terms, y):
        pred = t.ms(S_GRID[:, None], L_GRID[None, :])
        err += (np.log(pred) - yi) ** 2
    i, j = np.unravel_index(int(np.argmin(err)), err.shape)
    return float(S_GRID[i]), float(L_GRID[j])


def terms_at(nodes: Sequence[Dict[str, Any]], profile: Dict[str, Any], precision: str, gpu_clock_mhz: float,
             bandwidth_gbs: float, io_bytes: float = 0.0, host: bool = False) -> TensorRTTerms:
    """A graph's TensorRT terms at a stated GPU clock and memory bandwidth (a power mode) of the profile's GPU."""
    ratio = float(gpu_clock_mhz) / (max_gpu_clock(profile) or float(gpu_clock_mhz))
    return TensorRTTerms(nodes, peak_flops(profile, precision) * ratio, float(bandwidth_gbs), precision, io_bytes,
                         host=host, clock_ratio=ratio)


def point_terms(point: Dict[str, Any], graphs: Dict[str, Any], profile: Dict[str, Any]) -> TensorRTTerms:
    g = graphs[point["model"]]
    return terms_at(g["nodes"], profile, point["precision"], point["gpu_clock_mhz"], point["memory_bandwidth_gbs"],
                    g.get("io_bytes", 0.0), host=point["measure"] != "gpu_compute")


def leave_one_out(profile: Dict[str, Any], points: Optional[List[Dict[str, Any]]] = None) -> List[Dict[str, Any]]:
    """Each published point predicted from a fit on the other points of its precision."""
    graphs = reference_graphs()
    points = [p for p in (points or published_points()) if p["model"] in graphs]
    rows = []
    for precision in sorted({p["precision"] for p in points}):
        group = [p for p in points if p["precision"] == precision]
        terms = [point_terms(p, graphs, profile) for p in group]
        for k, p in enumerate(group):
            rest = [i for i in range(len(group)) if i != k]
            if len(rest) < 2:
                continue
            s, overhead = fit_tensorrt([terms[i] for i in rest], [group[i]["latency_ms"] for i in rest])
            pred = float(terms[k].ms(s, overhead))
            rows.append({"id": p["id"], "model": p["model"], "precision": precision, "measure": p["measure"],
                         "power_mode": p["power_mode"], "published_ms": p["latency_ms"], "predicted_ms": pred,
                         "error_pct": 100 * (pred - p["latency_ms"]) / p["latency_ms"], "source": p["source"],
                         "fit_on": len(rest)})
    return rows


def error_band(rows: List[Dict[str, Any]], precision: str) -> Optional[Dict[str, Any]]:
    errs = sorted(abs(r["error_pct"]) for r in rows if r["precision"] == precision)
    if not errs:
        return None
    return {"points": len(errs), "median_abs_pct": float(np.median(errs)), "max_abs_pct": float(errs[-1])}


class Estimator:
    """Calibrated per (device, runtime, precision)."""

    def __init__(self, profile: Dict[str, Any]):
        self.profile = profile
        self.bandwidth = float(value(profile["hardware"].get("memory_bandwidth_gbs")) or 0.0)
        self.calibration: List[Dict[str, Any]] = []
        self.held_out: List[Dict[str, Any]] = []
        self.scales: Dict[str, float] = {}  # PyTorch: compute scale
        self.tensorrt: Dict[str, Tuple[float, float]] = {}  # precision -> (compute scale, per-kernel overhead ms)
        self.bands: Dict[str, Dict[str, Any]] = {}
        self.transferred_from: Optional[str] = None

    def usable(self) -> bool:
        return self.bandwidth > 0 and peak_flops(self.profile, "fp32") > 0

    def calibrate(self, reference_profile: Optional[Dict[str, Any]] = None) -> None:
        """Fit on the profile's own points; without any, borrow another profile's fitted parameters."""
        refs = self.profile.get("reference", [])
        graphs = reference_graphs()
        paper = [r for r in refs if r["model"] in graphs and r["precision"] == "fp32" and
                 str(r.get("runtime", "")).startswith("PyTorch")]
        if paper:
            fit, *rest = paper  # calibrate on the first model's point, hold the others out
            peak = peak_flops(self.profile, "fp32")
            self.scales["pytorch/fp32"] = fit_scale(graphs[fit["model"]]["nodes"], peak, self.bandwidth, "fp32",
                                                    fit["latency_ms"])
            self.calibration.append({"key": "pytorch/fp32", "model": fit["model"], "published_ms": fit["latency_ms"],
                                     "compute_scale": self.scales["pytorch/fp32"], "source": fit["source"],
                                     "status": fit["status"]})
            for r in rest:
                pred = self.predict(graphs[r["model"]]["nodes"], "pytorch", "fp32")
                self.held_out.append({"model": r["model"], "runtime": "pytorch", "precision": "fp32",
                                      "published_ms": r["latency_ms"], "predicted_ms": pred,
                                      "error_pct": 100 * (pred - r["latency_ms"]) / r["latency_ms"],
                                      "source": r["source"]})
        if self.profile.get("tensorrt_points"):
            points = [p for p in published_points() if p["model"] in graphs]
            for precision in sorted({p["precision"] for p in points}):
                group = [p for p in points if p["precision"] == precision]
                terms = [point_terms(p, graphs, self.profile) for p in group]
                s, overhead = fit_tensorrt(terms, [p["latency_ms"] for p in group])
                self.tensorrt[precision] = (s, overhead)
                self.calibration.append({"key": f"tensorrt/{precision}", "points": len(group), "compute_scale": s,
                                         "achieved_fraction_of_peak": 1 / s, "per_kernel_ms": overhead,
                                         "source": "published_points.json", "status": "measured"})
            loo = leave_one_out(self.profile, points)
            self.held_out += [{**r, "runtime": "tensorrt"} for r in loo]
            self.bands = {p: b for p in self.tensorrt for b in [error_band(loo, p)] if b}
        elif reference_profile is not None:  # transfer the fitted parameters, labelled as such
            donor = Estimator(reference_profile)
            donor.calibrate()
            self.tensorrt = dict(donor.tensorrt)
            self.bands = dict(donor.bands)
            self.transferred_from = reference_profile["name"]
            for key, (s, overhead) in donor.tensorrt.items():
                self.calibration.append({"key": f"tensorrt/{key}", "transferred_from": reference_profile["name"],
                                         "compute_scale": s, "per_kernel_ms": overhead, "status": "unconfirmed"})

    def predict(self, nodes, runtime: str, precision: str, io_bytes: float = 0.0) -> Optional[float]:
        """Inference ms: TensorRT with the host copies of ``io_bytes`` (as an application sees it), or PyTorch."""
        peak = peak_flops(self.profile, precision)
        if peak <= 0:
            return None
        if runtime == "tensorrt":
            if precision not in self.tensorrt:
                return None
            s, overhead = self.tensorrt[precision]
            return float(TensorRTTerms(nodes, peak, self.bandwidth, precision, io_bytes, host=io_bytes > 0).ms(s, overhead))
        key = f"{runtime}/{precision}"
        if key not in self.scales:
            return None
        return roofline_ms(nodes, peak, self.bandwidth, precision, self.scales[key])

    def predict_at(self, nodes, precision: str, gpu_clock_mhz: float, bandwidth_gbs: float, io_bytes: float = 0.0,
                   host: bool = False) -> Optional[float]:
        """TensorRT ms at a stated clock and bandwidth, as a published point would be predicted (GPU compute
        time, or with the host copies of ``io_bytes`` when ``host``)."""
        if precision not in self.tensorrt:
            return None
        s, overhead = self.tensorrt[precision]
        terms = terms_at(nodes, self.profile, precision, gpu_clock_mhz, bandwidth_gbs, io_bytes, host)
        return float(terms.ms(s, overhead))

    def band_text(self, runtime: str, precision: str) -> str:
        if runtime != "tensorrt":
            h = [r for r in self.held_out if r.get("runtime") == runtime]
            return ("held-out error " + ", ".join(f"{r['error_pct']:+.1f}% ({r['model']})" for r in h)) if h else \
                "no held-out point"
        b = self.bands.get(precision)
        if not b:
            return "no held-out point for this precision"
        text = (f"held-out error on Orin Nano 8 GB: median {b['median_abs_pct']:.0f}%, max {b['max_abs_pct']:.0f}% "
                f"({b['points']} points)")
        return text + (f"; transferred from {self.transferred_from}, unchecked on this device" if self.transferred_from
                       else "")


DONOR = {"tx1": "orin-nano", "orin-nano-4gb": "orin-nano"}  # where a profile has no TensorRT points of its own


def calibrated(profile: Dict[str, Any]) -> Estimator:
    """The profile's estimator, fitted (or given its donor's fit), or one message when it cannot estimate."""
    from ascsw.errors import AscswError
    from ascsw.profiles import load_profile

    est = Estimator(profile)
    if not est.usable():
        raise AscswError(f"profile {profile['name']} lacks peak and bandwidth figures to estimate from")
    donor = DONOR.get(profile["name"])
    est.calibrate(load_profile(donor) if donor else None)
    return est


CPU_STAGES = ("preprocess", "resize_back", "sw", "projection")


def io_bytes_of(input_size: Sequence[int], classes: int = 2) -> float:
    """fp32 input (1x3xHxW) and output (1xCxHxW) bytes, which an application copies to and from the GPU."""
    h, w = int(input_size[0]), int(input_size[1])
    return 4.0 * h * w * (3 + classes)


def device_pipeline(est: Estimator, nodes, runtime: str, precision: str, host_stages_ms: Dict[str, Any],
                    sw: bool, io_bytes: float = 0.0) -> Optional[Dict[str, Any]]:
    """The target's pipeline: estimated inference plus the host's measured CPU stages (medians) times the
    profile's ``cpu_slowdown_vs_host``; None when the estimator has no parameters for this runtime and precision."""
    inference = est.predict(nodes, runtime, precision, io_bytes)
    if inference is None:
        return None
    entry = est.profile["hardware"].get("cpu_slowdown_vs_host")
    slow = float(value(entry) or 1.0)
    stages = {s: (host_stages_ms[s]["median"] * slow if (sw or s != "sw") else 0.0) for s in CPU_STAGES}
    status = entry.get("status", "") if isinstance(entry, dict) else ""
    return {"inference_ms": inference, "stages_ms": {"inference": inference, **stages},
            "total_ms": inference + sum(stages.values()),
            "note": f"CPU stages: host median x {slow} ({status or 'given'}); {est.band_text(runtime, precision)}",
            "error_band": est.bands.get(precision) if runtime == "tensorrt" else None}
