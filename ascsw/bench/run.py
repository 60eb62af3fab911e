"""The benchmark job: measure here, estimate the target, assemble the report."""
from __future__ import annotations

import datetime
import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from ascsw.bench import device, estimate, measure
from ascsw.bundles import default_bundle
from ascsw.errors import AscswError
from ascsw.profiles import load_profile
from ascsw.runtime.bundle import Bundle
from ascsw.runtime.stats import fps


def _row(model: str, sw: bool, resolution: str, precision: str, provider: str, device_name: str, source: str,
         latency: Dict[str, Any], **extra: Any) -> Dict[str, Any]:
    return {"model": model, "backbone": "MobileNetV2", "sw": sw, "resolution": resolution, "precision": precision,
            "provider": provider, "device": device_name, "source": source, "latency_ms": latency,
            "fps": fps(latency), **extra}


def eval_mean_ious(eval_json: str) -> Dict[tuple, float]:
    """(model, sw) -> Table I's Mean IoU from an ascsw-eval JSON report; the CLI reads it before measuring too, so
    a file of another shape fails at once rather than after the measurement."""
    from ascsw.runtime.documents import read_json

    mean_iou = {}
    try:
        for e in read_json(eval_json, fix="give the JSON that ascsw-eval --format json writes").get("rows", []):
            mean_iou[(e["model"], bool(e["sw"]))] = float(e.get("mean_frame_cable_iou", e["miou"]))
    except (ValueError, KeyError, TypeError, AttributeError) as exc:
        raise AscswError(f"--eval-json {eval_json} is not an ascsw-eval JSON report ({exc}); "
                         "make one with ascsw-eval --format json -o FILE") from None
    if not mean_iou:  # any JSON object without rows had been taken, and the column left empty
        raise AscswError(f"--eval-json {eval_json} is not an ascsw-eval JSON report (it holds no evaluated rows); "
                         "make one with ascsw-eval --format json -o FILE")
    return mean_iou


def run_bench(profile_name: str, bundle_dir: Optional[str], precisions: Optional[Sequence[str]], sw_modes: Sequence[bool],
              frame_hw=(480, 640), threads: Optional[int] = None, duration_s: Optional[float] = None,
              quiet: bool = False, eval_json: Optional[str] = None, backends: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    import numpy as np
    import onnxruntime as ort

    profile = load_profile(profile_name)
    host_profile = load_profile("host")
    ort.set_default_logger_severity(3)
    bundle_path = Path(bundle_dir) if bundle_dir else default_bundle(quiet)
    bundle = Bundle(bundle_path)
    model = bundle.manifest.metadata.architecture
    have = bundle.precisions("onnx")
    state = device.jetson_state()
    on_target = not profile.is_host and device.matches(profile, state)
    run_profile = profile if on_target else host_profile
    wanted = list(precisions) if precisions else [p for p in have if p in run_profile.software.precisions]
    missing = [p for p in wanted if p not in have]
    if missing:
        raise AscswError(f"--precision {','.join(missing)}: {bundle_path} has ONNX artifacts in {', '.join(have)}")
    protocol = run_profile.protocol.to_dict()
    if duration_s is not None:
        protocol["duration_s"] = duration_s
    threads = threads or run_profile.execution.intra_op_threads or os.cpu_count() or 1
    providers = list(run_profile.execution.providers) if on_target else ["CPUExecutionProvider"]
    if backends is None:  # every backend this machine has, so the report shows how they compare here
        from ascsw.runtime.sessions import openvino_available

        backends = ["onnxruntime"] + (["openvino"] if openvino_available() and not on_target else [])
    frames, k = measure.synthetic_frames(24, frame_hw[1], frame_hw[0])
    measured = measure.measure(str(bundle_path), wanted, sw_modes, frames, k, protocol, threads, providers, backends,
                               power=on_target)
    after = device.jetson_state() if on_target else state
    host = device.host_info()
    device_name = (state.get("model") or profile.description) if on_target else f"host: {host['cpu']}"
    res = "x".join(str(v) for v in bundle.manifest.metadata.input_size)
    warnings: List[str] = []
    if on_target and not state.get("clocks_pinned"):
        warnings.append("clocks are not pinned: run `sudo nvpmodel -m <id> && sudo jetson_clocks` first "
                        f"({profile.protocol.pin_clocks or ''})")
    if on_target and (after.get("clocks") != state.get("clocks") or after.get("nvpmodel") != state.get("nvpmodel")
                      or any(m["power"].get("clocks_changed") for m in measured)):
        warnings.append("the clocks or the power mode changed during the measurement (thermal throttling, or "
                        "another process): the figures mix clock states; pin the clocks and re-run")
    rows: List[Dict[str, Any]] = []
    for m in measured:
        provider = f"onnxruntime {m['providers'][0].replace('ExecutionProvider', '')}" if m["backend"] == "onnxruntime" \
            else f"OpenVINO CPU ({m['inference_precision']})"
        rows.append(_row(model, m["sw"], res, m["precision"], provider, device_name, "measured",
                         m["stages_ms"]["total"], inference_ms=m["stages_ms"]["inference"], stages_ms=m["stages_ms"],
                         session_create_ms=m["session_create_ms"], first_inference_ms=m["first_inference_ms"],
                         peak_rss_mb=m["peak_rss_mb"], iterations=m["iterations"], threads=threads,
                         backend=m["backend"], inference_precision=m["inference_precision"], engine=m["engine"],
                         power_mode=state.get("nvpmodel") if on_target else None, power=m["power"],
                         clocks_pinned=state.get("clocks_pinned") if on_target else None))
    est_info: Dict[str, Any] = {}
    if not profile.is_host and not on_target:
        est = estimate.calibrated(profile)
        nodes = list(bundle.manifest.graph_cost) or estimate.reference_graphs()[model]["nodes"]
        base = next((m for m in measured if m["sw"]), measured[0])
        spread = {q: base["stages_ms"]["total"][q] / base["stages_ms"]["total"]["median"] for q in ("mean", "p90", "p95", "p99")}
        for runtime, label, precs in (("tensorrt", "TensorRT (estimated)", profile.software.precisions),
                                      ("pytorch", "PyTorch eager (estimated)", ["fp32"])):
            for p in precs:
                for sw in sw_modes:
                    e = estimate.device_pipeline(est, nodes, runtime, p, base["stages_ms"], sw,
                                                 estimate.io_bytes_of(bundle.manifest.metadata.input_size,
                                                                      len(bundle.manifest.metadata.classes)))
                    if e is None:
                        continue
                    lat = {"median": e["total_ms"], **{q: e["total_ms"] * f for q, f in spread.items()}}
                    rows.append(_row(model, sw, res, p, label, profile.device_name, "estimated", lat,
                                     inference_ms={"median": e["inference_ms"]},
                                     stages_ms={s: {"median": v} for s, v in e["stages_ms"].items()},
                                     error_band=e["error_band"],
                                     note=e["note"] + "; percentiles: host dispersion applied"))
        est_info = {"calibration": est.calibration, "held_out": est.held_out, "bands": est.bands,
                    "transferred_from": est.transferred_from,
                    "kind_efficiency": estimate.KIND_EFFICIENCY, "other_efficiency": estimate.OTHER_EFFICIENCY,
                    "memory_efficiency": estimate.MEMORY_EFFICIENCY}
    for r in profile.reference:
        if r["model"] in ("ascnet", "deeplabv3plus_mobilenetv2"):
            lat = {"median": r["latency_ms"], "mean": r["latency_ms"], "p90": None, "p95": None, "p99": None}
            rows.append(_row(r["model"], bool(r.get("sw")), r["resolution"], r["precision"], r["runtime"],
                             profile.device_name, "paper", lat, citation=r["source"]))
    # Table I's "Mean IoU" is most likely the mean per-frame cable IoU (see ascsw.evaluation), so that is what
    # our rows carry there; the 2-class mIoU stays in the evaluation file
    mean_iou = eval_mean_ious(eval_json) if eval_json else {}
    onnx_entry = bundle.files.get("model.onnx")
    return {
        "profile": profile.name, "on_target": on_target, "frame_resolution": f"{frame_hw[0]}x{frame_hw[1]}",
        "network_input": res,
        "rows": rows, "warnings": warnings, "estimator": est_info,
        "complexity": bundle.manifest.complexity, "mean_iou": mean_iou,
        "provenance": {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                       "host": host, "device_state": state, "threads": threads, "protocol": protocol,
                       "bundle": str(bundle_path), "bundle_sha256": onnx_entry.sha256 if onnx_entry else "",
                       "manifest_sha256": bundle.manifest_sha256,
                       "versions": {"onnxruntime": ort.__version__, "numpy": np.__version__,
                                    "ascsw": __import__("ascsw").__version__}},
    }
