"""Where units run: local processes (the default, no Ray needed) or Ray tasks on an existing cluster.

Both take the same units and return the same results in the same order. Faults: a recording that fails comes
back failed (units.run_unit catches its errors); a worker lost mid-task (killed, out of memory, a node gone)
has its recording retried, up to ``retries`` times, and is reported failed after that. Ray is imported only
here and only when asked for ([cluster] extra); an unreachable address fails within seconds, not a hang.
"""
from __future__ import annotations

import socket
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Dict, Optional, Sequence

from ascsw.corpus.units import Job, run_unit
from ascsw.errors import AscswError

RETRIES = 2
CONNECT_TIMEOUT_S = 5.0


def run_local(recordings: Sequence[str], job: Job, workers: int, on_result: Callable[[Dict[str, Any]], None],
              retries: int = RETRIES) -> None:
    """Units in ``workers`` processes (in this process when 1); a pool broken by a lost worker is replaced and
    the recordings it had in flight are tried again."""
    if workers <= 1:
        for r in recordings:
            on_result(run_unit(r, job))
        return
    attempts: Dict[str, int] = {r: 0 for r in recordings}
    todo = list(recordings)
    while todo:
        with ProcessPoolExecutor(min(workers, len(todo))) as pool:
            futures = {pool.submit(run_unit, r, job): r for r in todo}
            todo = []
            try:
                for f in as_completed(futures):
                    on_result(f.result())
            except BrokenProcessPool:
                pass
            for f, r in futures.items():
                if f.done() and not f.cancelled() and f.exception() is None:
                    continue  # reported above
                attempts[r] += 1
                if attempts[r] > retries:
                    on_result({"recording": r, "ok": False, "error": f"worker lost {attempts[r]} times; gave up"})
                else:
                    todo.append(r)


def _reachable(address: str) -> None:
    if address in ("auto", "local"):
        return
    host, _, port = address.replace("ray://", "").rpartition(":")
    try:
        socket.create_connection((host or "127.0.0.1", int(port)), timeout=CONNECT_TIMEOUT_S).close()
    except (OSError, ValueError) as exc:
        raise AscswError(f"--ray {address}: cannot reach a Ray cluster there ({exc}); start one with "
                         "`ray start --head` or give its HOST:PORT") from None


def _ray():
    try:
        import ray
    except ImportError:
        raise AscswError("--ray needs the [cluster] extra: pip install 'ascsw[cluster]'") from None
    return ray


def run_ray(address: str, recordings: Sequence[str], job: Job, files: Optional[Dict[str, bytes]],
            on_result: Callable[[Dict[str, Any]], None], retries: int = RETRIES) -> Dict[str, Any]:
    """Units as Ray tasks on the cluster at ``address`` ('auto': the one this machine joined). The bundle's
    files go into the object store once; each task gets a reference, which Ray resolves on its node."""
    _reachable(address)
    ray = _ray()
    t0 = time.perf_counter()
    try:
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False, logging_level="ERROR")
    except Exception as exc:  # ConnectionError, AuthenticationError, RuntimeError... all mean: no usable cluster
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        hint = " (the cluster uses token authentication: set RAY_AUTH_TOKEN to its token)" if "uth" in first else ""
        raise AscswError(f"--ray {address}: cannot connect: {first[:200]}{hint}") from None
    try:
        files_ref = ray.put(files) if files is not None else None
        task = ray.remote(num_cpus=1, max_retries=retries, retry_exceptions=False)(run_unit)
        pending = {task.remote(r, job, files_ref): r for r in recordings}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            ref = done[0]
            r = pending.pop(ref)
            try:
                on_result(ray.get(ref))
            except ray.exceptions.RayError as exc:  # retries exhausted: the worker kept dying
                on_result({"recording": r, "ok": False, "error": f"worker lost: {type(exc).__name__}"})
        return {"address": address, "nodes": len(ray.nodes()), "connect_and_run_s": time.perf_counter() - t0}
    finally:
        ray.shutdown()
