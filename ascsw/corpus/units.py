"""One recording's work, the same wherever it runs (a local process or a Ray worker).

The bundle reaches a worker either as a path it can read (local processes, or a path the cluster shares) or as
its files' bytes, shipped once through Ray's object store; either way the worker loads it pinned to the
manifest sha256 the driver checked, so a worker never runs another bundle than the one the job names.
A unit returns plain data (JSON-ready), so results are identical however they travel.
"""
from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, Optional, Union

from ascsw.errors import AscswError

_MATERIALIZED: Dict[str, str] = {}  # manifest sha256 -> this process's copy of a shipped bundle
FAULT_ENV = "ASCSW_TEST_LOSE_WORKER_ONCE"  # tests: a flag file; the first unit to see it absent dies like a lost worker
HANG_ENV = "ASCSW_TEST_HANG_ON"  # tests: a unit whose recording's name is this blocks, as a read that never returns


@dataclasses.dataclass
class Job:
    kind: str  # "eval" or "run"
    manifest_sha256: str
    bundle_path: Optional[str] = None
    precision: str = "auto"
    backend: str = "auto"
    threads: Optional[int] = 1
    # SlidingWindowFilter options; None: the bundle's recommended setting; False (replays only): without the filter
    sw: Union[Dict[str, Any], bool, None] = None
    mask_topic: Optional[str] = None
    colour_topic: Optional[str] = None
    out_dir: Optional[str] = None  # replay: where each recording's bag goes
    # evaluation: the obstacle metrics' settings (ascsw.evaluation.obstacles.ObstacleSettings.to_dict()) for the
    # recordings that carry depth, intrinsics and labels; None: pixel IoU only
    obstacles: Optional[Dict[str, Any]] = None

    def key(self) -> str:
        """What a stored result must match to be reused on resume."""
        import hashlib
        import json

        fields = {k: v for k, v in dataclasses.asdict(self).items() if k not in ("bundle_path", "threads", "out_dir")}
        if fields["obstacles"] is None:  # the key of a job without obstacle metrics is the one it always had
            del fields["obstacles"]
        return hashlib.sha256(json.dumps(fields, sort_keys=True, default=str).encode()).hexdigest()[:16]


def bundle_dir(job: Job, files: Optional[Dict[str, bytes]]) -> str:
    """A folder holding the job's bundle in this process: its shared path, or a private copy of shipped bytes."""
    if files is None:
        return str(job.bundle_path)
    if job.manifest_sha256 not in _MATERIALIZED:
        from ascsw.runtime.paths import confined

        root = Path(tempfile.mkdtemp(prefix="ascsw-bundle-"))
        for name, data in files.items():  # names from the driver's checked manifest; confined all the same
            target = confined(root, name, "shipped bundle file")
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(data)
        _MATERIALIZED[job.manifest_sha256] = str(root)
    return _MATERIALIZED[job.manifest_sha256]


def _maybe_lose_worker() -> None:
    flag = os.environ.get(FAULT_ENV)
    if flag and not Path(flag).exists():
        Path(flag).write_text("lost once")
        os._exit(1)  # what a worker killed mid-task looks like to its driver


def _maybe_hang(recording: str) -> None:
    if os.environ.get(HANG_ENV) and Path(recording).name == os.environ[HANG_ENV]:
        time.sleep(10 ** 6)


def run_unit(recording: str, job: Job, files: Optional[Dict[str, bytes]] = None) -> Dict[str, Any]:
    """Evaluate or replay one recording: {"recording", "ok", ...} and never an exception for the recording's own
    faults (they come back as ``ok: False`` with the reason). A full disk is not the recording's fault: it comes
    back with ``write_errno`` set, and the driver stops the run."""
    from ascsw.fsutil import is_write_failure, write_failure_message

    _maybe_lose_worker()
    _maybe_hang(recording)
    t0 = time.perf_counter()
    try:
        out = evaluate(recording, job, files) if job.kind == "eval" else replay(recording, job, files)
        return {"recording": recording, "ok": True, "seconds": time.perf_counter() - t0, **out}
    except AscswError as exc:
        return {"recording": recording, "ok": False, "error": str(exc), "seconds": time.perf_counter() - t0}
    except Exception as exc:  # a recording that breaks the code is still one recording: report it, keep the rest
        if is_write_failure(exc):
            return {"recording": recording, "ok": False, "error": write_failure_message(exc), "write_errno": exc.errno,
                    "write_strerror": exc.strerror, "write_filename": exc.filename,
                    "seconds": time.perf_counter() - t0}
        return {"recording": recording, "ok": False, "error": f"{type(exc).__name__}: {exc}"[:500],
                "seconds": time.perf_counter() - t0}


def _counts(c) -> Dict[str, Any]:
    return dataclasses.asdict(c)


def obstacle_settings(job: Job):
    """The job's ObstacleSettings, or None for pixel IoU only."""
    if job.obstacles is None:
        return None
    from ascsw.evaluation.obstacles import ObstacleSettings

    d = dict(job.obstacles)
    d["bands_m"], d["z_range"] = tuple(d["bands_m"]), tuple(d["z_range"])
    return ObstacleSettings(**d)


def evaluate(recording: str, job: Job, files) -> Dict[str, Any]:
    """IoU counts per sequence with and without SW, and where the recording carries depth, intrinsics and labels
    (an oblique sequence folder, a bag with aligned depth and a camera_info) and the job asks for them, obstacle
    counts (ascsw.evaluation.obstacles.ObstacleCounts, sums that pool over recordings exactly); otherwise one
    note saying why not."""
    from ascsw import evaluation as ev
    from ascsw.data.io import load_sequences
    from ascsw.evaluation import BundlePredictor
    from ascsw.evaluation.ground_truth import TruthCollector
    from ascsw.evaluation.obstacle_scoring import count_with_obstacles
    from ascsw.runtime.contract import PAPER_SW

    predictor = BundlePredictor(bundle_dir(job, files), job.precision, job.threads, job.backend,
                                expect_sha256=job.manifest_sha256)
    sequences = load_sequences(recording, job.mask_topic, job.colour_topic)
    sw = job.sw or (predictor.sw or PAPER_SW).filter_options()
    settings = obstacle_settings(job)
    dilating = sw.get("morph", "erode") != "erode"
    collector = None if settings is None else TruthCollector(settings.voxel_m, settings.z_range,
                                                             tuple(sw["kernel"]) if dilating else None)
    masks = ev.raw_masks(predictor, sequences, observe=collector)
    if not any(gt is not None for seq in masks for _, gt, _ in seq):
        raise AscswError(f"{recording}: no labelled frame")
    truths = collector.finish(len(sequences)) if collector is not None else None
    if truths is not None and not any(t is not None for t in truths):
        truths = None
    off, off_obstacles = count_with_obstacles(masks, truths, None, settings)
    on, on_obstacles = count_with_obstacles(masks, truths, sw, settings)
    out = {"frames": sum(len(s) for s in masks), "sw": {**sw, "kernel": list(sw["kernel"])},
           "skipped_frames": sum(getattr(s, "skipped", 0) for s in sequences),
           "off": [_counts(c) for c in off], "on": [_counts(c) for c in on]}
    if collector is not None:
        out["obstacle_notes"] = list(collector.notes)
        if truths is not None:
            out["obstacles_off"] = [None if c is None else _counts(c) for c in off_obstacles]
            out["obstacles_on"] = [None if c is None else _counts(c) for c in on_obstacles]
    return out


def replay(recording: str, job: Job, files) -> Dict[str, Any]:
    from ascsw.corpus.recordings import result_name
    from ascsw.runtime import Pipeline
    from ascsw.runtime.io.sources import input_kind, open_source
    from ascsw.runtime.replay import replay as replay_source

    out = Path(str(job.out_dir)) / "bags" / result_name(Path(recording))
    with open_source(recording) as source:
        info = source.camera_info() if source.has_depth else None
        pipe = Pipeline.from_bundle(bundle_dir(job, files), precision=job.precision, backend=job.backend,
                                    threads=job.threads, expect_sha256=job.manifest_sha256,
                                    sw=job.sw if job.sw is not None else True, camera_info=info)
        s = replay_source(source, pipe, str(out), force=True, progress=False)
    kind = input_kind(recording)
    return {"frames": s["frames"], "processed": s["processed"], "failed_frames": s["failed"], "kind": kind,
            "bag": str(out), "complete": s["complete"], "pipeline_fps": s["pipeline_fps"]}
