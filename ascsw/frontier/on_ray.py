"""The frontier's heavy parts as Ray tasks (``ascsw-frontier --ray ADDRESS``): one export per variant, one task
per point (a variant's export at one host precision on one backend: segment validation and test, gather the
obstacle truth, re-tune SW by the objective), then the latency of every point measured interleaved in one task,
on one host, which the report names.

Exports are made once, on a worker, and shared through the object store: the driver keeps a copy in its own cache
(where a local run would have put it, so the recommended bundle is at hand and a later local run reuses it) and
ships it; each host that scores or measures a point fetches it once (ascsw.cluster.Shipped). Not made where
needed, because an export (tracing, int8 calibration, parity) costs more than scoring a point, and exports made
on several hosts would be several files: the bundle scored, measured and recommended would not be one artifact.
An export already in the driver's cache is not made again. The checkpoint travels the same way (hosts need not
see the driver's files); the labelled sequences do not: they must be on storage every host reads.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

from ascsw.errors import AscswError
from ascsw.frontier import score
from ascsw.profiles.profile import Profile


def _export_on_host(variant, checkpoint, checkpoint_sha: str, host_precs: Sequence[str], frames_from: str,
                    parity_from: Optional[str]) -> Dict[str, Any]:
    from ascsw.runtime.bundle import Bundle

    ckpt_dir, name = checkpoint
    out = score.export_variant(Path(ckpt_dir.local_path()) / name, checkpoint_sha, variant, host_precs, frames_from,
                               quiet=True, parity_from=parity_from)
    from ascsw.cluster import keep_as_shipped

    bundle = Bundle(out)
    keep_as_shipped(str(out), bundle.manifest_sha256)  # the driver ships it under this key: no fetch back here
    return {"files": bundle.snapshot(), "sha": bundle.manifest_sha256}


def _score_on_host(point: Tuple[str, str, str], shipped: Dict[str, Any], val_path: str, test_path: str,
                   frames: Optional[int], threads: int, objective=None) -> Dict[str, Any]:
    variant_key, backend, hp = point
    bundle = Path(shipped[variant_key].local_path())
    val = score.load_data(val_path, frames, "--val-data")
    test = score.load_data(test_path, frames, "--data")
    settings = objective.obstacles if objective is not None else None
    vm, vt, vn = score.masks_and_truth(bundle, hp, val, score.data_key(val_path, frames), threads, None, backend,
                                       settings)
    tm, tt, tn = score.masks_and_truth(bundle, hp, test, score.data_key(test_path, frames), threads, None, backend,
                                       settings)
    # the task holds one CPU
    return {**score.tune_and_score(vm, tm, 1, objective, vt, tt), "obstacle_notes": vn + tn}


def _measure_on_host(_: Any, points: List[Dict[str, Any]], shipped: Dict[str, Any], camera_hw, run_profile,
                     on_target: bool, threads: int, duration_s: Optional[float]) -> Dict[str, Any]:
    from ascsw.bench import device
    from ascsw.frontier.run import measure_points

    local = [{"bundle": shipped[p["variant_key"]].local_path(), "host_precision": p["host_precision"],
              "backend": p["backend"], "acc": {"sw": p["sw"]}} for p in points]
    stats, protocol = measure_points(local, camera_hw, run_profile, on_target, threads, duration_s, quiet=True)
    return {"stats": [[stats[(id(p), False)], stats.get((id(p), True))] for p in local], "protocol": protocol,
            "host": device.host_info()}


def score_points(cluster, source: Dict[str, Any], variants, precisions: Sequence[str], backends: Sequence[str], val,
                 val_path: str, test_path: str, frames: Optional[int], threads: int, quiet: bool,
                 objective=None) -> List[Dict[str, Any]]:
    """What run.score_points returns, the work done on the cluster: points in the same order, each with its
    export in this machine's cache and its accuracy."""
    from ascsw.fsutil import atomic_dir
    from ascsw.progress import progress_bar
    from ascsw.runtime.bundle import Bundle

    host_precs = sorted({score.host_precision(p) for p in precisions})
    frames_from = str(val[0].root)
    parity_from = str(val[0].root) if len(val[0]) >= 16 else None
    shipped: Dict[str, Any] = {}
    todo = []
    for v in variants:
        path = score.export_path(source["sha256"], v, host_precs, frames_from, parity_from)
        if score.is_exported(path, host_precs):
            b = Bundle(path)
            shipped[v.key] = cluster.ship(b.snapshot(), b.manifest_sha256)
        else:
            todo.append(v)
    if todo:
        ckpt = Path(source["path"])
        ckpt_shipped = cluster.ship({ckpt.name: ckpt.read_bytes()}, source["sha256"])
        with progress_bar(len(todo), f"frontier: export on Ray {cluster.address}", disable=quiet) as bar:
            outcomes = cluster.map(_export_on_host, todo, args=((ckpt_shipped, ckpt.name), source["sha256"], host_precs,
                                                              frames_from, parity_from),
                                   on_outcome=lambda o: bar.update(1), label=lambda v: f"export {v.label}")
        _raise_failed(cluster, outcomes, "export")
        for v, o in zip(todo, outcomes):
            with atomic_dir(score.export_path(source["sha256"], v, host_precs, frames_from, parity_from),
                            force=True) as tmp:
                for name, data in o.value["files"].items():
                    (tmp / name).parent.mkdir(parents=True, exist_ok=True)
                    (tmp / name).write_bytes(data)
            shipped[v.key] = cluster.ship(o.value["files"], o.value["sha"])
    items = [(v, backend, hp) for v in variants for backend in backends for hp in host_precs]
    with progress_bar(len(items), f"frontier: points on Ray {cluster.address}", disable=quiet) as bar:
        outcomes = cluster.map(_score_on_host, [(v.key, b, hp) for v, b, hp in items],
                               args=(shipped, val_path, test_path, frames, threads, objective),
                               on_outcome=lambda o: bar.update(1),
                               label=lambda p: " ".join(p))
    _raise_failed(cluster, outcomes, "point")
    return [{"variant": v, "host_precision": hp, "backend": b, "acc": o.value, "shipped": shipped[v.key],
             "bundle": score.export_path(source["sha256"], v, host_precs, frames_from, parity_from),
             "scored_on": o.host} for (v, b, hp), o in zip(items, outcomes)]


def measure_points(cluster, points: List[Dict[str, Any]], camera_hw, run_profile: Profile, on_target: bool,
                   threads: int, duration_s: Optional[float]):
    """run.measure_points on one cluster host: every point's pipelines interleaved there. Returns its stats
    keyed like run.measure_points, the protocol, and the host that measured (its address and machine)."""
    brief = [{"variant_key": p["variant"].key, "host_precision": p["host_precision"], "backend": p["backend"],
              "sw": p["acc"]["sw"]} for p in points]
    shipped = {p["variant"].key: p["shipped"] for p in points}
    biggest = max((n["cpus"] for n in cluster.node_list if n["alive"]), default=1) or 1
    o = cluster.run(_measure_on_host, None, args=(brief, shipped, camera_hw, run_profile, on_target, threads,
                                                  duration_s), num_cpus=min(threads, biggest), label="latency")
    stats = {}
    for p, (off, on) in zip(points, o.value["stats"]):
        stats[(id(p), False)] = off
        if on is not None:  # a point whose SW is off has no SW pipeline
            stats[(id(p), True)] = on
    return stats, o.value["protocol"], {"where": "ray", "host": o.host, "hostname": o.timing["hostname"],
                                        **o.value["host"]}


def _raise_failed(cluster, outcomes, what: str) -> None:
    bad = [o for o in outcomes if not o.ok]
    if bad:
        raise AscswError(f"--ray {cluster.address}: {len(bad)} frontier {what} task(s) failed; first: {bad[0].label}: "
                         f"{bad[0].error}")
