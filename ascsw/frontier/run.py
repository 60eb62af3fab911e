"""The frontier job: per operating point accuracy (validation for choosing, test for reporting), host latency
measured with every point interleaved in one run, device latency estimated (or measured on the device), Pareto
flags and the recommendation."""
from __future__ import annotations

import datetime
import os
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from ascsw.errors import AscswError
from ascsw.frontier import grid, score
from ascsw.frontier.recommend import recommend  # noqa: F401  (the rule lives there; re-exported)
from ascsw.profiles.profile import Profile


def pareto_flags(rows: List[Dict[str, Any]], accuracy: str) -> List[bool]:
    """A row is on the frontier when no other row is at least as accurate and at least as fast, and better in one."""
    flags = []
    for r in rows:
        lat, acc = r["device_latency_ms"]["median"], r[accuracy]
        dominated = any(o is not r and o["device_latency_ms"]["median"] <= lat and o[accuracy] >= acc and
                        (o["device_latency_ms"]["median"] < lat or o[accuracy] > acc) for o in rows)
        flags.append(not dominated)
    return flags


# SW off as a bundle setting: nothing eroded, nothing voted away. A bundle with no setting at all runs the paper's
# SW (ascsw.runtime.pipeline.sw_settings), so "off" must be recorded as what it is
IDENTITY_SW = {"kernel": [1, 1], "window": 1, "tolerance": 0}


def operating_point(report: Dict[str, Any], report_path: str) -> Dict[str, Any]:
    """What --record keeps of a report's recommendation: the point and how it was chosen. A point recommended
    with SW off is recorded with the identity setting (IDENTITY_SW), so that its bundle runs without SW."""
    rec = report["recommended"]
    r = rec["row"]
    return {"input_size": r["input_size"], "resize": r["resize"], "sw": r["sw"] or dict(IDENTITY_SW),
            "precision": r["precision"], "backend": r["backend"],
            "provenance": {"command": report["command"], "date": report["date"], "rule": rec["rule"],
                           "sw_kind": r.get("sw_kind", "sw" if r["sw"] else "off"),
                           "objective": (report.get("objective") or {}).get("kind", "iou"),
                           "budget_ms": rec["budget_ms"], "report": report_path,
                           "validation": report["data"]["validation"], "test": report["data"]["test"],
                           "validation_cable_iou": r["validation"]["cable_iou"], "test_cable_iou": r["cable_iou"],
                           "device_latency_ms": r["device_latency_ms"]["median"],
                           "device_latency_source": r["device_latency_ms"]["source"]}}


def run_frontier(profile_name: str, checkpoint: Optional[str], data: Optional[str], val_data: Optional[str],
                 sizes: Sequence, precisions: Optional[Sequence[str]], resizes: Sequence[str],
                 budget_ms: Optional[float], frames: Optional[int], duration_s: Optional[float],
                 threads: Optional[int], workers: int, quiet: bool, command: str,
                 backends: Optional[Sequence[str]] = None, ray_address: Optional[str] = None,
                 objective=None) -> Dict[str, Any]:
    """``objective``: an ascsw.evaluation.objective.Objective (None: the profile's [objective]); it chooses each
    point's SW and the recommendation."""
    from ascsw.bench import device, estimate
    from ascsw.data.cache import DEFAULT_SEED, default_oblique
    from ascsw.evaluation.objective import Objective
    from ascsw.export.build import load_source
    from ascsw.profiles import load_profile
    from ascsw.runtime.bundle import Bundle

    profile = load_profile(profile_name)
    objective = objective or Objective.from_profile(profile)
    host_profile = load_profile("host")
    runs = profile.software.precisions
    # by default what the target would run: fp16 rather than fp32 where it has fp16 (GPUs), and int8
    precisions = grid.check_precisions(list(precisions or [p for p in runs if not (p == "fp32" and "fp16" in runs)]),
                                       profile)
    budget = float(budget_ms if budget_ms is not None else profile.deployment.budget_ms)
    if not budget > 0:
        raise AscswError(f"--budget-ms {budget_ms} must be a positive number of milliseconds")
    model, source = load_source(checkpoint)
    test_path = data or str(default_oblique(quiet=quiet))
    val_path = val_data or str(default_oblique(seed=VALIDATION_SEED, quiet=quiet))
    if Path(val_path).resolve() == Path(test_path).resolve():
        raise AscswError("--val-data and --data are the same sequences: SW would be chosen on the data it is scored "
                         "on; give labelled sequences of their own to --val-data")
    test = score.load_data(test_path, frames, "--data")
    val = score.load_data(val_path, frames, "--val-data")
    camera_hw = next(iter(test[0].frames())).rgb.shape[:2]
    variants = grid.variants(sizes, resizes, camera_hw)
    state = device.jetson_state()
    on_target = not profile.is_host and device.matches(profile, state)
    run_profile = profile if on_target else host_profile
    threads = threads or run_profile.execution.intra_op_threads or os.cpu_count() or 1
    say = (lambda m: None) if quiet else (lambda m: print(m, flush=True))

    # the host profile compares the CPU backends installed here; a device profile's backend is the device's
    if not profile.is_host:
        backends = ["onnxruntime"]
    elif not backends:
        from ascsw.runtime.sessions import openvino_available

        backends = ["onnxruntime"] + (["openvino"] if openvino_available() else [])
    execution: Dict[str, Any] = {"where": "local"}
    if ray_address:  # exports, points and the latency run as Ray tasks (frontier/on_ray.py)
        from ascsw.cluster import Cluster
        from ascsw.frontier import on_ray

        with Cluster(ray_address) as cluster:
            points = on_ray.score_points(cluster, source, variants, precisions, backends, val, val_path, test_path,
                                         frames, threads, quiet, objective)
            say(f"measuring {2 * len(points)} pipelines interleaved on one host of the cluster at {ray_address}")
            stats, protocol, measured_on = on_ray.measure_points(cluster, points, camera_hw, run_profile, on_target,
                                                                 threads, duration_s)
            execution = {"where": "ray", **cluster.summary()}
    else:
        points = score_points(source, variants, precisions, backends, val, test, val_path, test_path, frames, threads,
                              workers, quiet, objective)
        say(f"measuring {2 * len(points)} pipelines interleaved on {'the device' if on_target else 'this host'}")
        stats, protocol = measure_points(points, camera_hw, run_profile, on_target, threads, duration_s, quiet)
        measured_on = {"where": "local", **device.host_info()}
    measured_by = measured_on["host"] if measured_on["where"] == "ray" else "local"

    est = None
    if not profile.is_host and not on_target:
        est = estimate.calibrated(profile)

    rows: List[Dict[str, Any]] = []
    for p in points:
        v, acc = p["variant"], p["acc"]
        host_backend = {"onnxruntime": "onnxruntime CPU", "openvino": "OpenVINO CPU"}[p["backend"]]
        device_backend = "TensorRT" if not profile.is_host else host_backend
        nodes = list(Bundle(p["bundle"]).manifest.graph_cost)
        for precision in [q for q in precisions if score.host_precision(q) == p["host_precision"]]:
            # a point whose objective chose SW off has no SW row: its off row is its answer, and says why
            for sw_on in (False, True) if acc["sw"] else (False,):
                host = stats[(id(p), sw_on)]["stages_ms"]
                if est is None:
                    device_lat = {"median": host["total"]["median"], "p99": host["total"]["p99"],
                                  "source": "measured", "backend": device_backend}
                else:
                    e = estimate.device_pipeline(est, nodes, "tensorrt", precision, host, sw_on,
                                                 estimate.io_bytes_of(v.input_size))
                    if e is None:
                        raise AscswError(f"profile {profile.name} has no TensorRT {precision} estimate; leave "
                                         f"{precision} out of --precision")
                    device_lat = {"median": e["total_ms"], "inference": e["inference_ms"], "source": "estimated",
                                  "backend": device_backend, "note": e["note"], "error_band": e["error_band"]}
                t = acc["test_on" if sw_on else "test_off"]
                va = acc["validation_on" if sw_on else "validation_off"]
                kind = acc.get("sw_kind", "sw") if sw_on else "off"
                label = f"{v.label} {precision}" + (f" {p['backend']}" if len(backends) > 1 else "") + (
                    {"sw": " SW", "erosion only": " erosion"}[kind] if sw_on else "")
                rows.append({
                    "label": label, "input_size": list(v.input_size), "resize": v.resize, "precision": precision,
                    "backend": device_backend, "host_artifact": p["host_precision"],
                    "accuracy_from": f"{host_backend}, {p['host_precision']} artifact" + (
                        " (fp16 runs on the GPU; scored with the fp32 graph)" if precision == "fp16" else "") + (
                        " (host uint8 activations stand for the device's symmetric int8)"
                        if precision == "int8" and profile.software.int8_activations == "int8_symmetric" else ""),
                    "sw": acc["sw"] if sw_on else None, "sw_kind": kind, "sw_choice": acc.get("sw_choice"),
                    "cable_iou": t["cable_iou"], "miou": t["miou"],
                    "mean_frame_cable_iou": t["mean_frame_cable_iou"], "obstacles": t.get("obstacles"),
                    "validation": {"cable_iou": va["cable_iou"], "miou": va["miou"],
                                   "sequence_counts": va.get("sequence_counts"), "obstacles": va.get("obstacles"),
                                   "obstacle_sequence_counts": va.get("obstacle_sequence_counts")},
                    "sw_effect": {"test": acc["test_sw_effect"], "validation": acc["validation_sw_effect"]} if sw_on else None,
                    "latency_ms": {"median": host["total"]["median"], "p99": host["total"]["p99"],
                                   "stages_median": {s: host[s]["median"] for s in host if host[s]},
                                   "measured_on": measured_by},
                    "device_latency_ms": device_lat, "fps": 1000.0 / device_lat["median"],
                    "gflops": sum(n["flops"] for n in nodes if n.get("kind") in ("Conv", "DepthwiseConv")) / 1e9,
                    "paper_point": tuple(v.input_size) == grid.PAPER_SIZE and v.resize == "stretch",
                    "bundle": str(p["bundle"]),
                })
    for r, f in zip(rows, pareto_flags(rows, "cable_iou")):
        r["pareto"] = f
    for r, f in zip(rows, pareto_flags([{**r, "cable_iou": r["validation"]["cable_iou"]} for r in rows], "cable_iou")):
        r["pareto_validation"] = f
    rec = recommend(rows, budget, objective=objective)
    sw_rule = ("the surest 2-class mIoU gain (highest lower end of the 95% sequence-bootstrap interval of the mean "
               "mIoU change; ascsw.evaluation.most_consistent), voting settings only" if objective.kind == "iou" else
               objective.describe()) + ", on validation"
    from ascsw.evaluation.scoring import morphology_only_points
    from ascsw.evaluation.sw_sweep import default_erosion_kernels

    robot_erosion = objective.kind == "robot" and objective.erosion_only  # the erosion alone a candidate (kernels)
    return {
        "profile": profile.name, "device": profile.device_name, "on_target": on_target,
        "budget_ms": budget, "budget_source": "--budget-ms" if budget_ms is not None else f"profile {profile.name} "
                                                                                          "deployment.budget_ms",
        "checkpoint": {k: source[k] for k in ("name", "sha256", "path")}, "rows": rows, "recommended": rec,
        "data": {"test": score.describe_data(test_path, test, frames), "validation": score.describe_data(val_path, val, frames),
                 "default_test_seed": DEFAULT_SEED, "validation_seed": VALIDATION_SEED},
        "sw_grid": {"kernels": [list(k) for k in grid.SW_KERNELS], "windows": list(grid.SW_WINDOWS),
                    "tolerances": list(grid.SW_TOLERANCES), "match_distances": list(grid.SW_MATCH_DISTANCES),
                    "erosion_only": robot_erosion,
                    "erosion_kernels": [list(p["kernel"]) for p in morphology_only_points(
                        default_erosion_kernels(grid.SW_KERNELS))] if robot_erosion else [],
                    "rule": sw_rule},
        "objective": objective.to_dict(),
        "obstacle_notes": sorted({n for p in points for n in p["acc"].get("obstacle_notes", [])}),
        "host": {k: v for k, v in measured_on.items() if k != "where"}, "latency_measured_on": measured_by,
        "execution": execution, "threads": threads, "protocol": protocol,
        "estimator": {"calibration": est.calibration, "held_out": est.held_out} if est is not None else None,
        "camera": list(camera_hw), "command": command,
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def score_points(source: Dict[str, Any], variants, precisions: Sequence[str], backends: Sequence[str], val, test,
                 val_path: str, test_path: str, frames: Optional[int], threads: int, workers: int,
                 quiet: bool, objective=None) -> List[Dict[str, Any]]:
    """Accuracy of every (variant, host precision, backend): exported (cached), validation and test segmented
    (masks and obstacle truth cached), SW re-tuned on validation by ``objective`` and the test scored with that
    choice."""
    from ascsw.progress import progress_bar

    host_precs = sorted({score.host_precision(p) for p in precisions})
    settings = objective.obstacles if objective is not None else None
    points: List[Dict[str, Any]] = []
    per = sum(len(s) for s in test) + sum(len(s) for s in val)
    with progress_bar(len(variants) * len(host_precs) * len(backends) * per, "frontier: segment sequences",
                      disable=quiet) as bar:
        for v in variants:
            bundle = score.export_variant(Path(source["path"]), source["sha256"], v, host_precs, str(val[0].root),
                                          quiet=True, parity_from=str(val[0].root) if len(val[0]) >= 16 else None)
            for backend in backends:
                for hp in host_precs:
                    vm = score.masks_and_truth(bundle, hp, val, score.data_key(val_path, frames), threads, bar.update,
                                               backend, settings)
                    tm = score.masks_and_truth(bundle, hp, test, score.data_key(test_path, frames), threads,
                                               bar.update, backend, settings)
                    points.append({"variant": v, "host_precision": hp, "bundle": bundle, "backend": backend,
                                   "masks": (vm, tm)})
    with progress_bar(len(points), "frontier: re-tune SW per point", disable=quiet) as bar:
        for p in points:
            (vm, vt, vn), (tm, tt, tn) = p.pop("masks")
            p["acc"] = {**score.tune_and_score(vm, tm, workers, objective, vt, tt), "obstacle_notes": vn + tn}
            bar.update(1)
    return points


def measure_points(points: List[Dict[str, Any]], camera_hw, run_profile: Profile, on_target: bool,
                   threads: int, duration_s: Optional[float], quiet: bool):
    """Every point's pipelines (SW off, and on where its SW is not off) interleaved in one measurement, so that the
    points' latencies are compared under the same machine load. Returns {(id(point), sw_on): stats} and the
    protocol used."""
    from ascsw.bench.measure import measure_pipelines, synthetic_frames
    from ascsw.progress import progress_bar
    from ascsw.runtime import DepthProjector, Pipeline

    cam_frames, k = synthetic_frames(24, camera_hw[1], camera_hw[0])
    pipes, owners = [], []
    for p in points:
        for sw_on in (False, True) if p["acc"]["sw"] else (False,):
            proj = DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"], voxel_size=0.02)
            pipes.append(Pipeline.from_bundle(p["bundle"], precision=p["host_precision"], threads=threads,
                                              backend=p["backend"],
                                              providers=list(run_profile.execution.providers) if on_target else None,
                                              sw=p["acc"]["sw"] if sw_on else False, projector=proj))
            owners.append((id(p), sw_on))
    protocol = run_profile.protocol.to_dict()
    protocol["duration_s"] = duration_s if duration_s is not None else min(float(protocol.get("duration_s", 3.0)), 2.0)
    protocol["min_iterations"] = min(int(protocol.get("min_iterations", 10)), 20)
    with progress_bar(0, "frontier: latency (rounds)", disable=quiet) as bar:
        measured = measure_pipelines(pipes, cam_frames, protocol, bar.update)
    return dict(zip(owners, measured)), protocol


VALIDATION_SEED = 2025  # the validation sequences the bundled checkpoints' SW was tuned on, never the test seed
