"""Latency estimates for a target device from the exported graph, without the device.

Per node: a roofline, time = max(FLOPs / (peak x efficiency of its kind), bytes / (bandwidth x memory
efficiency)), summed over the graph. The kinds' relative efficiencies are priors (dense conv 1, depthwise
0.15, everything else 0.3: depthwise and elementwise layers reach a small fraction of peak on GPUs); the one
free scale per device and runtime is calibrated on published points:

* "PyTorch (paper)": on the paper's Table II latency of one model (its graph cost is shipped in
  reference_graphs.json), held out: the other model's point;
* "TensorRT": on the public YOLOv8n trtexec points (fp32 / fp16 / int8), whose graph is not available, so the
  calibration uses its total FLOPs as if it were one dense conv; nothing is held out.

Every estimate is labelled "estimated"; how far it can be trusted is in the README.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from ascsw.profiles import value

KIND_EFFICIENCY = {"Conv": 1.0, "DepthwiseConv": 0.15}
OTHER_EFFICIENCY = 0.3
MEMORY_EFFICIENCY = 0.6
BYTES_SCALE = {"fp32": 1.0, "fp16": 0.5, "int8": 0.25}
REFERENCE_GRAPHS = Path(__file__).resolve().parent / "reference_graphs.json"


def reference_graphs() -> Dict[str, Any]:
    return json.loads(REFERENCE_GRAPHS.read_text())


def peak_flops(profile: Dict[str, Any], precision: str) -> float:
    hw = profile["hardware"]
    key = {"fp32": "peak_fp32_tflops", "fp16": "peak_fp16_tflops", "int8": "peak_int8_tops"}[precision]
    v = value(hw.get(key)) or 0.0
    return float(v) * 1e12


def roofline_ms(nodes: Sequence[Dict[str, Any]], peak: float, bandwidth_gbs: float, precision: str,
                compute_scale: float = 1.0) -> float:
    """Sum over nodes of max(compute time x compute_scale, memory time)."""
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


class Estimator:
    """Calibrated per (device, runtime, precision): latency = scale x roofline."""

    def __init__(self, profile: Dict[str, Any]):
        self.profile = profile
        self.bandwidth = float(value(profile["hardware"].get("memory_bandwidth_gbs")) or 0.0)
        self.calibration: List[Dict[str, Any]] = []
        self.held_out: List[Dict[str, Any]] = []
        self.scales: Dict[str, float] = {}

    def usable(self) -> bool:
        return self.bandwidth > 0 and peak_flops(self.profile, "fp32") > 0

    def calibrate(self, reference_profile: Optional[Dict[str, Any]] = None) -> None:
        """Fit on the profile's own reference points; without any, borrow another profile's utilisation."""
        refs = self.profile.get("reference", [])
        graphs = reference_graphs()
        paper = [r for r in refs if r["model"] in graphs and r["precision"] == "fp32"]
        if paper:
            fit, *rest = paper  # calibrate on the first model's point, hold the others out
            self._fit("pytorch", "fp32", graphs[fit["model"]]["nodes"], fit)
            for r in rest:
                pred = self.predict(graphs[r["model"]]["nodes"], "pytorch", "fp32")
                self.held_out.append({"model": r["model"], "runtime": "pytorch", "precision": "fp32",
                                      "published_ms": r["latency_ms"], "predicted_ms": pred,
                                      "error_pct": 100 * (pred - r["latency_ms"]) / r["latency_ms"],
                                      "source": r["source"]})
        for r in refs:
            if "gflops" in r and r["runtime"].startswith("TensorRT"):
                fake = [{"op": "Conv", "kind": "Conv", "flops": r["gflops"] * 1e9, "bytes": 0}]
                self._fit("tensorrt", r["precision"], fake, r)
        if reference_profile is not None:  # transfer utilisation (scale x peak ratio), labelled as such
            donor = Estimator(reference_profile)
            donor.calibrate()
            for key, scale in donor.scales.items():
                if key not in self.scales:
                    self.scales[key] = scale
                    self.calibration.append({"key": key, "transferred_from": reference_profile["name"],
                                             "compute_scale": scale, "status": "unconfirmed"})

    def _fit(self, runtime: str, precision: str, nodes, ref: Dict[str, Any]) -> None:
        peak = peak_flops(self.profile, precision)
        scale = fit_scale(nodes, peak, self.bandwidth, precision, ref["latency_ms"])
        self.scales[f"{runtime}/{precision}"] = scale
        self.calibration.append({"key": f"{runtime}/{precision}", "model": ref["model"],
                                 "published_ms": ref["latency_ms"], "compute_scale": scale,
                                 "achieved_fraction_of_peak": 1 / scale, "source": ref["source"],
                                 "status": ref["status"]})

    def predict(self, nodes, runtime: str, precision: str) -> Optional[float]:
        key = f"{runtime}/{precision}"
        if key not in self.scales or peak_flops(self.profile, precision) <= 0:
            return None
        return roofline_ms(nodes, peak_flops(self.profile, precision), self.bandwidth, precision, self.scales[key])


CPU_STAGES = ("preprocess", "resize_back", "sw", "projection")


def device_pipeline(est: Estimator, nodes, runtime: str, precision: str, host_stages_ms: Dict[str, Any],
                    sw: bool) -> Optional[Dict[str, Any]]:
    """The target's pipeline: estimated inference plus the host's measured CPU stages (medians) times the
    profile's ``cpu_slowdown_vs_host``; None when the estimator has no scale for this runtime and precision."""
    inference = est.predict(nodes, runtime, precision)
    if inference is None:
        return None
    entry = est.profile["hardware"].get("cpu_slowdown_vs_host")
    slow = float(value(entry) or 1.0)
    stages = {s: (host_stages_ms[s]["median"] * slow if (sw or s != "sw") else 0.0) for s in CPU_STAGES}
    status = entry.get("status", "") if isinstance(entry, dict) else ""
    return {"inference_ms": inference, "stages_ms": {"inference": inference, **stages},
            "total_ms": inference + sum(stages.values()),
            "note": f"CPU stages: host median x {slow} ({status or 'given'})"}
