"""Where units run: local processes (the default, no Ray needed) or Ray tasks on an existing cluster.

Both take the same units and return the same results in the same order. Faults: a recording that fails comes
back failed (units.run_unit catches its errors); a worker lost mid-task (killed, out of memory, a node gone)
has its recording retried, up to ``retries`` times, and is reported failed after that; on Ray, the head lost
stops the run with one message (ascsw.cluster.HeadLost). Ray is imported only in ascsw.cluster and only
when asked for ([cluster] extra); an unreachable address fails within seconds, not a hang.
"""
from __future__ import annotations

import dataclasses
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from typing import Any, Callable, Dict, Optional, Sequence

from ascsw.cluster import RETRIES
from ascsw.corpus.units import Job, run_unit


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


def _unit_on_host(recording: str, job: Job, shipped) -> Dict[str, Any]:
    """A unit on a cluster host: the bundle from this host's copy of the shipped bytes (one fetch per host)."""
    if shipped is not None:
        job = dataclasses.replace(job, bundle_path=shipped.local_path())
    return run_unit(recording, job)


def run_ray(address: str, recordings: Sequence[str], job: Job, files: Optional[Dict[str, bytes]],
            on_result: Callable[[Dict[str, Any]], None], retries: int = RETRIES) -> Dict[str, Any]:
    """Units as Ray tasks on the cluster at ``address`` ('auto': the one this machine joined); ascsw.cluster
    ships the bundle once per host, retries units lost with their worker or host and stops on a lost head.
    Each result says the host that ran it and how many attempts it took."""
    from ascsw.cluster import Cluster

    t0 = time.perf_counter()
    with Cluster(address) as cluster:
        shipped = cluster.ship(files, job.manifest_sha256) if files is not None else None

        def report(o) -> None:
            if o.ok:
                on_result({**o.value, "host": o.host, "attempts": o.attempts})
            else:
                on_result({"recording": o.item, "ok": False, "error": o.error, "attempts": o.attempts})

        cluster.map(_unit_on_host, list(recordings), args=(job, shipped), on_outcome=report, retries=retries)
        return {"connect_and_run_s": time.perf_counter() - t0, "bundle_bytes": shipped.nbytes if shipped else 0,
                **cluster.summary()}
