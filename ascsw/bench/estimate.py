"""Latency estimates for a target device from the exported graph, without the device.

Two runtimes, two models of time, each calibrated on published measurements and checked on held-out ones:

* TensorRT (the deployment path). The graph is first turned into the kernels TensorRT launches
  (:func:`tensorrt_kernels`): a convolution (or Gemm, MatMul) takes the BatchNorm, activation and residual add
  after it into its own kernel; a concat is eliminated (its producers write into the output) and so are channel
  splits and slices (views); an SE block is a pooling kernel, two tiny convolution kernels and a separate kernel
  that scales the feature map; pointwise ops that follow no convolution (a BatchNorm after a concat, as MixNet's
  mixed kernels export) are one fused pointwise kernel per run; pools, resizes, transposes, pads, softmax and
  normalisations are one kernel each. Each kernel costs
      dense math:  max(s x FLOPs / peak,            bytes / (bandwidth x m))
      depthwise:   max(FLOPs / (CUDA-core peak x e), bytes / (bandwidth x m))
      other:       bytes / (bandwidth x m)
  plus a fixed L per kernel that runs at the GPU clock, plus the host copies of input and output for timings
  that include them. The compute scale s and the overhead L are fitted per precision; the depthwise efficiency
  e on the fp16 points (where the depthwise networks are) and shared by every precision; the memory efficiency
  m, one for all. Points are published TensorRT latencies (published_points.json) on Orin Nano and on AGX Orin,
  the same Ampere GPU with twice the SMs: each is predicted at its own device's SM count, GPU clock and bandwidth.
  Every point is also predicted from fits without it (by point, by source, by family): the errors of held-out
  points of the estimated network's family (:func:`family`) are the band an estimate is quoted with.
* PyTorch eager (the paper's Table II runtime, inferred): a roofline over every node with one scale, fitted
  on the paper's DeepLabV3+ point and checked on its ASCNet point.

Profiles without points of their own (TX1, Orin Nano 4 GB) borrow Orin Nano 8 GB's fitted parameters with
their own peaks and bandwidth, labelled "transferred". Every estimate is labelled "estimated".
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from ascsw.profiles import value

# the PyTorch eager roofline's efficiencies (the paper's runtime; TensorRT's depthwise efficiency is fitted)
KIND_EFFICIENCY = {"Conv": 1.0, "DepthwiseConv": 0.15}
OTHER_EFFICIENCY = 0.3
MEMORY_EFFICIENCY = 0.6  # the roofline's; TensorRT's is fitted
BYTES_SCALE = {"fp32": 1.0, "fp16": 0.5, "int8": 0.25}
CONV_KINDS = ("Conv", "DepthwiseConv")
MATH_OPS = ("Gemm", "MatMul")
# elementwise ops: fused into the kernel of the convolution they follow, else one pointwise kernel per run
POINTWISE_OPS = ("Relu", "Clip", "Sigmoid", "HardSigmoid", "HardSwish", "LeakyRelu", "Tanh", "Elu", "Erf", "Mul",
                 "Add", "Sub", "Div", "Pow", "Sqrt", "Neg", "Exp", "BatchNormalization")
# no kernel and no traffic: views (TensorRT eliminates concats, channel splits and slices, reshapes) ...
VIEW_OPS = ("Reshape", "Flatten", "Squeeze", "Unsqueeze", "Concat", "Split", "Slice", "Gather", "Expand")
# ... and ops that are not data at all (quantisation is fused into the kernels around it)
NO_OPS = ("Constant", "Shape", "Identity", "Dropout", "Cast", "QuantizeLinear", "DequantizeLinear")
POOLS = ("GlobalAveragePool", "ReduceMean")
COPY_BANDWIDTH_GBS = 10.6  # H2D + D2H on Orin Nano: (host - GPU compute) / I/O bytes of the hokwangchoi YOLOv8n pairs
HERE = Path(__file__).resolve().parent
REFERENCE_GRAPHS = HERE / "reference_graphs.json"
PUBLISHED_POINTS = HERE / "published_points.json"
# the fit and its held-out errors, computed by `python -m benchmarks.estimator_loo` and used while its inputs (these
# files, this module and the profile's hardware) are unchanged: refitting every leave-one-out takes a minute
FIT_CACHE = HERE / "estimator_fit.json"
S_GRID = np.exp(np.linspace(math.log(0.02), math.log(50.0), 61))
E_GRID = np.exp(np.linspace(math.log(0.002), math.log(1.0), 29))  # depthwise: fraction of the CUDA-core peak
L_GRID = np.linspace(0.0, 0.08, 41)  # ms per kernel at the profile's top clock
M_GRID = np.exp(np.linspace(math.log(0.1), math.log(1.0), 11))  # memory: fraction of the bandwidth a kernel gets
# the refinement's half-widths: one coarse step each side
S_STEP, E_STEP, M_STEP = (math.log(50.0 / 0.02) / 60, math.log(1.0 / 0.002) / 28, math.log(10.0) / 10)
L_STEP = 0.08 / 40
# the likeness measure: the share of a network's convolutions that are depthwise
DEPTHWISE_FAMILY_SHARE = 0.15
DENSE_FAMILY_SHARE = 0.05
FAMILIES = ("dense", "mixed", "depthwise")


def reference_graphs() -> Dict[str, Any]:
    return json.loads(REFERENCE_GRAPHS.read_text())


def published(path: Path = PUBLISHED_POINTS) -> Dict[str, Any]:
    return json.loads(path.read_text())


def published_points() -> List[Dict[str, Any]]:
    return published()["points"]


def peak_flops(profile: Dict[str, Any], precision: str) -> float:
    hw = profile["hardware"]
    key = {"fp32": "peak_fp32_tflops", "fp16": "peak_fp16_tflops", "int8": "peak_int8_tops"}[precision]
    v = value(hw.get(key)) or 0.0
    return float(v) * 1e12


def cuda_core_peak(profile: Dict[str, Any], precision: str) -> float:
    """Depthwise convolutions run on the CUDA cores, not the tensor cores: fp32's peak for fp32, fp16's otherwise
    (TensorRT has no depthwise kernel faster in int8 than its fp16 one on Ampere's CUDA cores)."""
    return peak_flops(profile, "fp32" if precision == "fp32" else "fp16")


def max_gpu_clock(profile: Dict[str, Any]) -> float:
    modes = profile["hardware"].get("power_modes", {}) or {}
    clocks = [float(m["gpu_clock_mhz"]) for m in modes.values() if isinstance(m, dict) and "gpu_clock_mhz" in m]
    return max(clocks) if clocks else 0.0


def sm_count(profile: Dict[str, Any]) -> float:
    """Ampere's SMs hold 128 CUDA cores each."""
    cores = value(profile["hardware"].get("cuda_cores"))
    return float(cores) / 128 if cores else 0.0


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


def tensorrt_kernels(nodes: Sequence[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """The kernels TensorRT launches for a graph's nodes (in topological order), each with its kind ("math":
    tensor-core convolutions and matmuls, "depthwise", "memory": everything else), FLOPs and bytes moved (fp32
    tensors, as the nodes state them). The rules, from TensorRT's documented fusions: an activation, BatchNorm
    or residual add joins the convolution it follows (the add's other input is read by that kernel); a run of
    pointwise ops that follows no convolution is one pointwise kernel; concats, splits, slices and reshapes are
    views; after a global pool, the 1x1 convolutions on the pooled vector are kernels of their own and the op
    that scales the feature map by it (SE, channel attention) is a pointwise kernel."""
    kernels: List[Dict[str, Any]] = []
    fusable: Optional[Dict[str, Any]] = None  # the kernel whose epilogue the next pointwise op joins
    run: Optional[Dict[str, Any]] = None  # the open pointwise kernel the next pointwise op joins
    pooled = 0.0  # after a global pool: its bytes (the feature map it pooled), until the map is scaled
    for n in nodes:
        op, kind, nbytes = n["op"], n.get("kind", n["op"]), float(n["bytes"])
        if kind in CONV_KINDS or op in MATH_OPS:
            kernels.append({"kind": "depthwise" if kind == "DepthwiseConv" else "math", "flops": float(n["flops"]),
                            "bytes": nbytes})
            fusable, run = kernels[-1], None
            if pooled and nbytes > pooled:
                pooled = 0.0  # a convolution on a feature map, not on the pooled vector
        elif op in POINTWISE_OPS:
            scales_map = bool(pooled) and op in ("Mul", "Add") and nbytes > pooled
            if fusable is not None and not scales_map:
                if op == "Add":
                    fusable["bytes"] += nbytes / 3  # the residual the kernel reads
                continue
            if scales_map:
                pooled = 0.0
            if run is None:
                kernels.append({"kind": "memory", "flops": 0.0, "bytes": nbytes})
                run = kernels[-1]
            else:
                run["bytes"] = max(run["bytes"], nbytes)
            fusable = None
        elif op in NO_OPS:
            continue
        elif op in VIEW_OPS:
            fusable = run = None
            pooled = 0.0 if op in ("Flatten", "Reshape") else pooled
        else:
            kernels.append({"kind": "memory", "flops": 0.0, "bytes": nbytes})
            fusable = run = None
            pooled = nbytes if op in POOLS else 0.0
    return kernels


def likeness(nodes: Sequence[Dict[str, Any]]) -> Dict[str, float]:
    """What the band is chosen by: the share of the convolutions that are depthwise (by count: what decides
    launch-bound, memory-bound behaviour) and their share of the convolution FLOPs."""
    convs = [n for n in nodes if n.get("kind") in CONV_KINDS]
    dw = [n for n in convs if n["kind"] == "DepthwiseConv"]
    flops = sum(n["flops"] for n in convs)
    return {"convolutions": len(convs), "depthwise_share": len(dw) / len(convs) if convs else 0.0,
            "depthwise_flop_share": sum(n["flops"] for n in dw) / flops if flops else 0.0}


def family(nodes: Sequence[Dict[str, Any]]) -> str:
    """"depthwise" when at least 15% of the convolutions are depthwise (MobileNets, MixNet, EfficientViT,
    ASCNet 34%), "dense" below 5% (ResNets, YOLO), "mixed" between (no published point: its estimates are
    unchecked)."""
    share = likeness(nodes)["depthwise_share"]
    return "depthwise" if share >= DEPTHWISE_FAMILY_SHARE else "dense" if share < DENSE_FAMILY_SHARE else "mixed"


class TensorRTTerms:
    """A graph's cost terms for the TensorRT model at one precision, peaks and bandwidth (milliseconds)."""

    def __init__(self, nodes: Sequence[Dict[str, Any]], peak: float, bandwidth_gbs: float, precision: str,
                 io_bytes: float = 0.0, host: bool = False, clock_ratio: float = 1.0,
                 depthwise_peak: Optional[float] = None):
        bw = bandwidth_gbs * 1e9  # at full efficiency: the fitted memory efficiency divides these
        scale = BYTES_SCALE[precision]
        dw_peak = depthwise_peak or peak
        kernels = tensorrt_kernels(nodes)
        math_k = [k for k in kernels if k["kind"] == "math"]
        dw_k = [k for k in kernels if k["kind"] == "depthwise"]
        self.math_compute = np.array([k["flops"] / peak for k in math_k]) * 1e3
        self.math_memory = np.array([k["bytes"] * scale / bw for k in math_k]) * 1e3
        self.dw_compute = np.array([k["flops"] / dw_peak for k in dw_k]) * 1e3
        self.dw_memory = np.array([k["bytes"] * scale / bw for k in dw_k]) * 1e3
        self.memory = sum(k["bytes"] * scale / bw for k in kernels if k["kind"] == "memory") * 1e3
        self.count = len(kernels)
        self.kernels = len(kernels) / clock_ratio  # a kernel's fixed cost runs at the GPU's clock too
        self.copies = io_bytes / (COPY_BANDWIDTH_GBS * 1e9) * 1e3 if host else 0.0

    def math_ms(self, s, m) -> np.ndarray:
        s = np.asarray(s, float)
        return np.maximum(s[..., None] * self.math_compute, self.math_memory / m).sum(-1)

    def depthwise_ms(self, e, m) -> np.ndarray:
        e = np.asarray(e, float)
        return np.maximum(self.dw_compute / e[..., None], self.dw_memory / m).sum(-1)

    def ms(self, s, e, m, overhead):
        """Time for compute scale ``s``, depthwise efficiency ``e``, memory efficiency ``m`` (the fraction of the
        bandwidth a kernel gets) and per-kernel overhead ``overhead``."""
        return (self.math_ms(s, m) + self.depthwise_ms(e, m) + self.memory / m
                + np.asarray(overhead, float) * self.kernels + self.copies)

    def parts(self, s, e, m, overhead) -> Dict[str, float]:
        """Where the time goes: dense math, depthwise, other kernels' memory traffic, per-kernel overhead, copies."""
        return {"math": float(self.math_ms(s, m)), "depthwise": float(self.depthwise_ms(e, m)),
                "memory": self.memory / m, "overhead": overhead * self.kernels, "copies": self.copies,
                "kernels": self.count}

    def grid(self, s_grid, e_grid, m, l_grid) -> np.ndarray:
        """Predictions over the parameter grids at one memory efficiency, shape (S, E, L)."""
        return (self.math_ms(s_grid, m)[:, None, None] + self.depthwise_ms(e_grid, m)[None, :, None]
                + np.asarray(l_grid, float)[None, None, :] * self.kernels + self.memory / m + self.copies)


def fit_at(terms: Sequence[TensorRTTerms], observed: Sequence[float], m: float,
           depthwise_efficiency: Optional[float] = None) -> Tuple[Tuple[float, float, float], float]:
    """((compute scale, depthwise efficiency, per-kernel overhead ms), squared log error) minimising the squared
    log error over the points at memory efficiency ``m``: a grid search, then a finer one around the best; with
    ``depthwise_efficiency`` given, only s and L."""
    y = np.log(np.asarray(observed, float))
    s_grid, l_grid = S_GRID, L_GRID
    e_grid = E_GRID if depthwise_efficiency is None else np.array([depthwise_efficiency])
    for _ in range(2):
        err = np.zeros((len(s_grid), len(e_grid), len(l_grid)))
        for t, yi in zip(terms, y):
            err += (np.log(t.grid(s_grid, e_grid, m, l_grid)) - yi) ** 2
        i, j, k = np.unravel_index(int(np.argmin(err)), err.shape)
        best, loss = (float(s_grid[i]), float(e_grid[j]), float(l_grid[k])), float(err[i, j, k])
        s_grid = best[0] * np.exp(np.linspace(-S_STEP, S_STEP, 13))
        e_grid = e_grid if depthwise_efficiency is not None else best[1] * np.exp(np.linspace(-E_STEP, E_STEP, 13))
        l_grid = np.clip(best[2] + np.linspace(-L_STEP, L_STEP, 17), 0.0, None)
    return best, loss


def fit_tensorrt(groups: Dict[str, Tuple[Sequence[TensorRTTerms], Sequence[float]]]
                 ) -> Dict[str, Tuple[float, float, float, float]]:
    """Per precision (s, e, m, L): s and L fitted per precision; the depthwise efficiency e on the fp16 points
    (the depthwise networks' precision: with no depthwise convolution among them it keeps the roofline's prior)
    and shared; the memory efficiency m shared by all, chosen on a grid (then refined) by the total squared log
    error. ``groups``: precision -> (terms, observed ms); fp16 needs 3 points, the others 2."""
    groups = {p: g for p, g in groups.items() if len(g[0]) >= (3 if p == "fp16" else 2)}
    if not groups:
        return {}
    fp16 = groups.get("fp16")
    free_e = fp16 is not None and any(t.dw_compute.size for t in fp16[0])

    def at(m):
        fits, total = {}, 0.0
        e = None if free_e else KIND_EFFICIENCY["DepthwiseConv"]
        if fp16 is not None:
            fits["fp16"], loss = fit_at(*fp16, m, e)
            total, e = total + loss, fits["fp16"][1]
        for precision, (terms, observed) in groups.items():
            if precision != "fp16":
                fits[precision], loss = fit_at(terms, observed, m, e)
                total += loss
        return fits, total

    tried = {float(m): at(float(m)) for m in M_GRID}
    best = min(tried, key=lambda m: tried[m][1])
    for m in best * np.exp(np.linspace(-M_STEP, M_STEP, 7)):
        tried.setdefault(float(m), at(float(m)))
    best = min(tried, key=lambda m: tried[m][1])
    return {p: (s, e, best, L) for p, (s, e, L) in tried[best][0].items()}


def point_device(point: Dict[str, Any], devices: Dict[str, Any]) -> Dict[str, Any]:
    return devices.get(point.get("device", "orin-nano-8gb"), {})


def terms_at(nodes: Sequence[Dict[str, Any]], profile: Dict[str, Any], precision: str, gpu_clock_mhz: float,
             bandwidth_gbs: float, io_bytes: float = 0.0, host: bool = False,
             sms: Optional[float] = None) -> TensorRTTerms:
    """A graph's TensorRT terms at a stated GPU clock, memory bandwidth and SM count (a power mode of the profile's
    GPU, or the same Ampere GPU with more SMs: AGX Orin): peaks scale with SMs x clock, the per-kernel cost with
    the clock alone."""
    ratio = float(gpu_clock_mhz) / (max_gpu_clock(profile) or float(gpu_clock_mhz))
    width = (float(sms) / sm_count(profile)) if sms and sm_count(profile) else 1.0
    return TensorRTTerms(nodes, peak_flops(profile, precision) * ratio * width, float(bandwidth_gbs), precision,
                         io_bytes, host=host, clock_ratio=ratio,
                         depthwise_peak=cuda_core_peak(profile, precision) * ratio * width)


def point_terms(point: Dict[str, Any], graphs: Dict[str, Any], profile: Dict[str, Any],
                devices: Optional[Dict[str, Any]] = None) -> TensorRTTerms:
    g = graphs[point["model"]]
    dev = point_device(point, devices if devices is not None else published().get("devices", {}))
    return terms_at(g["nodes"], profile, point["precision"], point["gpu_clock_mhz"], point["memory_bandwidth_gbs"],
                    g.get("io_bytes", 0.0), host=point["measure"] != "gpu_compute", sms=dev.get("sm_count"))


class Calibration:
    """Every published point's terms, family and source, and the fits on subsets of them (the full fit, and the
    leave-one-out fits by point, source or family)."""

    def __init__(self, profile: Dict[str, Any], points: Optional[List[Dict[str, Any]]] = None,
                 graphs: Optional[Dict[str, Any]] = None):
        data = published()
        self.graphs = graphs or reference_graphs()
        self.points = [p for p in (points if points is not None else data["points"]) if p["model"] in self.graphs]
        devices = data.get("devices", {})
        self.terms = [point_terms(p, self.graphs, profile, devices) for p in self.points]
        self.families = [family(self.graphs[p["model"]]["nodes"]) for p in self.points]

    def fit(self, keep: Iterable[int]) -> Dict[str, Tuple[float, float, float, float]]:
        """Per precision: (s, e, m, L) fitted on the kept points (:func:`fit_tensorrt`)."""
        groups: Dict[str, Tuple[List[TensorRTTerms], List[float]]] = {}
        for i in sorted(set(keep)):
            terms, observed = groups.setdefault(self.points[i]["precision"], ([], []))
            terms.append(self.terms[i])
            observed.append(self.points[i]["latency_ms"])
        return fit_tensorrt(groups)

    def predict(self, i: int, fit: Dict[str, Tuple[float, float, float, float]]) -> Optional[float]:
        params = fit.get(self.points[i]["precision"])
        return None if params is None else float(self.terms[i].ms(*params))

    def held_out(self, by: str = "point") -> List[Dict[str, Any]]:
        """Each point predicted from a fit without it (``by="point"``), without its whole source ("source"), or
        without every point of its family ("family": what a network unlike any fitted one gets)."""
        rows = []
        cache: Dict[frozenset, Dict[str, Tuple[float, float, float, float]]] = {}
        for k, p in enumerate(self.points):
            if by == "point":
                out = {k}
            elif by == "source":
                out = {i for i, q in enumerate(self.points) if q["source_id"] == p["source_id"]}
            elif by == "family":
                out = {i for i, f in enumerate(self.families) if f == self.families[k]}
            else:
                raise ValueError(by)
            key = frozenset(out)
            if key not in cache:
                cache[key] = self.fit(i for i in range(len(self.points)) if i not in out)
            pred = self.predict(k, cache[key])
            if pred is None:
                continue
            rows.append({"id": p["id"], "model": p["model"], "precision": p["precision"], "measure": p["measure"],
                         "power_mode": p["power_mode"], "device": p.get("device", "orin-nano-8gb"),
                         "source_id": p["source_id"], "family": self.families[k], "published_ms": p["latency_ms"],
                         "predicted_ms": pred, "error_pct": 100 * (pred - p["latency_ms"]) / p["latency_ms"],
                         "source": p["source"], "held_out_by": by,
                         "fit_on": len(self.points) - len(out)})
        return rows


def cache_key(profile: Dict[str, Any]) -> str:
    """What the fit depends on: the points, the graphs, this model's code and the profile's hardware."""
    import hashlib

    h = hashlib.sha256()
    for path in (PUBLISHED_POINTS, REFERENCE_GRAPHS, Path(__file__)):
        h.update(path.read_bytes())
    h.update(json.dumps(profile.get("hardware", {}), sort_keys=True, default=str).encode())
    return h.hexdigest()


def calibration_record(profile: Dict[str, Any]) -> Dict[str, Any]:
    """The full fit and every point held out by point, computed now."""
    cal = Calibration(profile)
    return {"key": cache_key(profile), "fit": {p: list(v) for p, v in cal.fit(range(len(cal.points))).items()},
            "points": {p: len([q for q in cal.points if q["precision"] == p]) for p in ("fp32", "fp16", "int8")},
            "held_out": cal.held_out("point")}


def cached_calibration(profile: Dict[str, Any]) -> Optional[Dict[str, Any]]:
    """The shipped record for this profile when its inputs are the current ones, else None."""
    try:
        record = json.loads(FIT_CACHE.read_text()).get(profile["name"])
    except (OSError, ValueError):
        return None
    return record if record and record.get("key") == cache_key(profile) else None


def write_calibration_cache(profiles: Sequence[Dict[str, Any]]) -> Path:
    """Recompute and store the records of ``profiles`` (those with published points of their own)."""
    from ascsw.fsutil import atomic_file

    records = {p["name"]: calibration_record(p) for p in profiles if p.get("tensorrt_points")}
    with atomic_file(FIT_CACHE, force=True) as tmp:
        Path(tmp).write_text(json.dumps(records, indent=1))
    return FIT_CACHE


def leave_one_out(profile: Dict[str, Any], points: Optional[List[Dict[str, Any]]] = None,
                  by: str = "point") -> List[Dict[str, Any]]:
    """Each published point predicted from fits without it (or without its source or family)."""
    return Calibration(profile, points).held_out(by)


def error_bands(rows: List[Dict[str, Any]]) -> Dict[str, Dict[str, Any]]:
    """Held-out errors per family and precision ("depthwise/fp16"): the band an estimate of that family quotes."""
    groups: Dict[str, List[Dict[str, Any]]] = {}
    for r in rows:
        groups.setdefault(f"{r['family']}/{r['precision']}", []).append(r)
    return {key: band_of(rs) for key, rs in groups.items()}


def band_of(rows: List[Dict[str, Any]]) -> Dict[str, Any]:
    errs = sorted(abs(r["error_pct"]) for r in rows)
    return {"points": len(errs), "sources": len({r["source_id"] for r in rows}),
            "median_abs_pct": float(np.median(errs)), "max_abs_pct": float(errs[-1]),
            "family": rows[0]["family"], "precision": rows[0]["precision"]}


def error_band(rows: List[Dict[str, Any]], precision: str, fam: Optional[str] = None) -> Optional[Dict[str, Any]]:
    """The band of one precision (and family, if given), or None without held-out points."""
    chosen = [r for r in rows if r["precision"] == precision and (fam is None or r["family"] == fam)]
    return band_of(chosen) if chosen else None


class Estimator:
    """Calibrated per (device, runtime, precision)."""

    def __init__(self, profile: Dict[str, Any]):
        self.profile = profile
        self.bandwidth = float(value(profile["hardware"].get("memory_bandwidth_gbs")) or 0.0)
        self.calibration: List[Dict[str, Any]] = []
        self.held_out: List[Dict[str, Any]] = []
        self.scales: Dict[str, float] = {}  # PyTorch: compute scale
        # precision -> (compute scale, depthwise efficiency, memory efficiency, per-kernel ms)
        self.tensorrt: Dict[str, Tuple[float, float, float, float]] = {}
        self.bands: Dict[str, Dict[str, Any]] = {}  # "family/precision" -> held-out band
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
            record = cached_calibration(self.profile)
            origin = "estimator_fit.json (inputs unchanged)"
            if record is None:
                record, origin = calibration_record(self.profile), "computed now (the shipped fit is stale)"
            self.tensorrt = {p: tuple(v) for p, v in record["fit"].items()}
            for precision, (s, e, m, overhead) in sorted(self.tensorrt.items()):
                self.calibration.append({"key": f"tensorrt/{precision}", "points": record["points"][precision],
                                         "compute_scale": s, "achieved_fraction_of_peak": 1 / s,
                                         "depthwise_efficiency": e, "memory_efficiency": m,
                                         "per_kernel_ms": overhead, "source": "published_points.json",
                                         "fit": origin, "status": "measured"})
            loo = record["held_out"]
            self.held_out += [{**r, "runtime": "tensorrt"} for r in loo]
            self.bands = error_bands(loo)
        elif reference_profile is not None:  # transfer the fitted parameters, labelled as such
            donor = Estimator(reference_profile)
            donor.calibrate()
            self.tensorrt = dict(donor.tensorrt)
            self.bands = dict(donor.bands)
            self.transferred_from = reference_profile["name"]
            for key, (s, e, m, overhead) in donor.tensorrt.items():
                self.calibration.append({"key": f"tensorrt/{key}", "transferred_from": reference_profile["name"],
                                         "compute_scale": s, "depthwise_efficiency": e, "memory_efficiency": m,
                                         "per_kernel_ms": overhead, "status": "unconfirmed"})

    def terms(self, nodes, precision: str, io_bytes: float = 0.0) -> TensorRTTerms:
        """The graph's TensorRT terms on this profile at its top clock and bandwidth."""
        return TensorRTTerms(nodes, peak_flops(self.profile, precision), self.bandwidth, precision, io_bytes,
                             host=io_bytes > 0, depthwise_peak=cuda_core_peak(self.profile, precision))

    def predict(self, nodes, runtime: str, precision: str, io_bytes: float = 0.0) -> Optional[float]:
        """Inference ms: TensorRT with the host copies of ``io_bytes`` (as an application sees it), or PyTorch."""
        peak = peak_flops(self.profile, precision)
        if peak <= 0:
            return None
        if runtime == "tensorrt":
            if precision not in self.tensorrt:
                return None
            return float(self.terms(nodes, precision, io_bytes).ms(*self.tensorrt[precision]))
        key = f"{runtime}/{precision}"
        if key not in self.scales:
            return None
        return roofline_ms(nodes, peak, self.bandwidth, precision, self.scales[key])

    def predict_at(self, nodes, precision: str, gpu_clock_mhz: float, bandwidth_gbs: float, io_bytes: float = 0.0,
                   host: bool = False, sms: Optional[float] = None) -> Optional[float]:
        """TensorRT ms at a stated clock, bandwidth and SM count, as a published point would be predicted (GPU
        compute time, or with the host copies of ``io_bytes`` when ``host``)."""
        if precision not in self.tensorrt:
            return None
        terms = terms_at(nodes, self.profile, precision, gpu_clock_mhz, bandwidth_gbs, io_bytes, host, sms)
        return float(terms.ms(*self.tensorrt[precision]))

    def band_for(self, nodes, precision: str) -> Dict[str, Any]:
        """The held-out band of the networks like ``nodes`` (same family) at ``precision``, with the likeness
        that chose it; ``points`` 0 (unchecked) where no such point was held out. An unchecked band names its
        nearest ones, the same family at another precision and the same precision in another family, and the
        widest of their max errors (``nearest_max_abs_pct``): a stand-in for the recommendation's upper edge,
        never printed as the band."""
        fam = family(nodes)
        band = self.bands.get(f"{fam}/{precision}")
        out = {"family": fam, "precision": precision, "likeness": likeness(nodes), "points": 0}
        if band:
            out.update(band)
        else:
            near = {k: b["max_abs_pct"] for k, b in self.bands.items()
                    if k.split("/")[0] == fam or k.split("/")[1] == precision}
            if near:
                out["nearest"] = near
                out["nearest_max_abs_pct"] = max(near.values())
        if self.transferred_from:
            out["transferred_from"] = self.transferred_from
        return out

    def band_text(self, runtime: str, precision: str, nodes=None) -> str:
        if runtime != "tensorrt":
            h = [r for r in self.held_out if r.get("runtime") == runtime]
            return ("held-out error " + ", ".join(f"{r['error_pct']:+.1f}% ({r['model']})" for r in h)) if h else \
                "no held-out point"
        if nodes is None:
            b = error_band([r for r in self.held_out if r.get("runtime") == "tensorrt"], precision)
            text = ("no held-out point for this precision" if not b else
                    f"held-out error, all families: median {b['median_abs_pct']:.0f}%, max {b['max_abs_pct']:.0f}% "
                    f"({b['points']} points)")
        else:
            text = describe_band(self.band_for(nodes, precision))
        return text + (f"; transferred from {self.transferred_from}, unchecked on this device" if self.transferred_from
                       else "")


def describe_band(band: Dict[str, Any]) -> str:
    """One line for a band: its family and likeness, median and max held-out error and points, or unchecked."""
    like = band.get("likeness", {})
    share = f", {like['depthwise_share']:.0%} of convolutions depthwise" if like else ""
    if not band.get("points"):
        near = "; nearest: " + ", ".join(f"{k} max {v:.0f}%" for k, v in sorted(band["nearest"].items())) \
            if band.get("nearest") else ""
        return f"unchecked: no held-out {band['family']}-family {band['precision']} point{share}{near}"
    return (f"held-out error of the {band['family']} family{share}, {band['precision']}: median "
            f"{band['median_abs_pct']:.0f}%, max {band['max_abs_pct']:.0f}% ({band['points']} points, "
            f"{band['sources']} sources)")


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
    profile's ``cpu_slowdown_vs_host``; None when the estimator has no parameters for this runtime and precision.
    ``error_band`` is the held-out band of the graph's family at this precision (``points`` 0: unchecked)."""
    inference = est.predict(nodes, runtime, precision, io_bytes)
    if inference is None:
        return None
    entry = est.profile["hardware"].get("cpu_slowdown_vs_host")
    slow = float(value(entry) or 1.0)
    stages = {s: (host_stages_ms[s]["median"] * slow if (sw or s != "sw") else 0.0) for s in CPU_STAGES}
    status = entry.get("status", "") if isinstance(entry, dict) else ""
    return {"inference_ms": inference, "stages_ms": {"inference": inference, **stages},
            "total_ms": inference + sum(stages.values()),
            "note": f"CPU stages: host median x {slow} ({status or 'given'}); "
                    f"{est.band_text(runtime, precision, nodes if runtime == 'tensorrt' else None)}",
            "error_band": est.band_for(nodes, precision) if runtime == "tensorrt" else None}
