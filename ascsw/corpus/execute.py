"""Where units run: local processes (the default, no Ray needed) or Ray tasks on an existing cluster.

Both take the same units and return the same results in the same order. Faults: a recording that fails comes
back failed (units.run_unit catches its errors); a worker lost mid-task (killed, out of memory, a node gone)
has its recording retried, up to ``retries`` times, and is reported failed after that. A recording that takes
longer than ``timeout_s`` (a reader blocked forever on a stalled mount, a recording that never ends) is stopped
and reported failed, and the others go on: each unit runs in its own child process, which is what makes it
stoppable (a read blocked in the kernel cannot be interrupted from inside). On SIGTERM or Ctrl-C the driver
stops its workers (SIGTERM, then SIGKILL after a grace period) and returns; workers end without a traceback
(their staging folders removed on the way out); results already stored are kept for the resume. A full disk in
a worker stops the whole run with one message, since every later recording would hit it too.

On Ray (ascsw.cluster: the bundle shipped once per host, units lost with their worker or host retried by the
driver, the head lost stopping the run with one message, ascsw.cluster.HeadLost) the timeout is applied inside
each task, around the same child process. Ray is imported only in ascsw.cluster and only when asked for
([cluster] extra); an unreachable address fails within seconds, not a hang.
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import os
import signal
import time
from multiprocessing.connection import wait
from typing import Any, Callable, Dict, List, Optional, Sequence

from ascsw.cluster import RETRIES
from ascsw.corpus.units import Job, run_unit

STOP_GRACE_S = 10.0  # SIGTERM, then this long to clean up, then SIGKILL


def _child(conn, recording: str, job: Job, files: Optional[Dict[str, bytes]]) -> None:
    """A unit in its own process: Ctrl-C is the driver's to handle; SIGTERM unwinds (removing staging folders)
    and ends the process quietly with 143."""
    from ascsw.fsutil import Terminated, exit_cleanly_on_sigterm

    signal.signal(signal.SIGINT, signal.SIG_IGN)
    exit_cleanly_on_sigterm()
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGTERM})  # blocked by the driver until now
    try:
        result = run_unit(recording, job, files)
        conn.send(result)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # done: being stopped now needs no unwinding
        conn.close()
    except (Terminated, KeyboardInterrupt):
        os._exit(143)
    except BrokenPipeError:  # the driver is gone
        os._exit(1)


class _Running:
    def __init__(self, recording: str, job: Job, files, timeout_s: Optional[float]):
        ctx = multiprocessing.get_context()
        self.recording = recording
        self.recv, send = ctx.Pipe(duplex=False)
        self.process = ctx.Process(target=_child, args=(send, recording, job, files), daemon=False)
        # SIGTERM stays blocked in the child until it has its own handler: a signal in between would otherwise
        # raise the driver's handler in the child's bootstrap, with a traceback
        old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGTERM})
        try:
            self.process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)
        send.close()
        self.deadline = None if timeout_s is None else time.monotonic() + timeout_s
        self.result: Optional[Dict[str, Any]] = None

    def collect(self) -> None:
        try:
            if self.recv.poll():
                self.result = self.recv.recv()
        except (EOFError, OSError):
            pass

    def stop(self, grace_s: float = STOP_GRACE_S) -> None:
        """Let a finished unit's process exit; stop one still running (SIGTERM, then SIGKILL after ``grace_s``)."""
        if self.result is not None:
            self.process.join(grace_s)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(grace_s)
            if self.process.is_alive():
                self.process.kill()
                self.process.join(grace_s)  # a process stuck in the kernel (a dead mount) may not go even now
        self.recv.close()


def _fatal(result: Dict[str, Any]) -> None:
    """A full disk (or quota, or read-only filesystem) in a worker stops the run: raise it as the driver's own."""
    code = result.get("write_errno")
    if code:
        raise OSError(code, result.get("write_strerror") or os.strerror(code), result.get("write_filename"))


def run_local(recordings: Sequence[str], job: Job, workers: int, on_result: Callable[[Dict[str, Any]], None],
              retries: int = RETRIES, timeout_s: Optional[float] = None) -> None:
    """Units in ``workers`` child processes at a time, each with ``timeout_s``; a unit whose process dies
    without a result (a lost worker) is tried again, up to ``retries`` times."""
    attempts: Dict[str, int] = {r: 0 for r in recordings}
    todo: List[str] = list(recordings)
    running: List[_Running] = []
    try:
        while todo or running:
            while todo and len(running) < max(1, workers):
                running.append(_Running(todo.pop(0), job, None, timeout_s))
            deadlines = [r.deadline for r in running if r.deadline is not None]
            wait_s = max(0.0, min(deadlines) - time.monotonic()) if deadlines else None
            wait([r.process.sentinel for r in running] + [r.recv for r in running], timeout=wait_s)
            for r in list(running):
                r.collect()
                timed_out = r.deadline is not None and time.monotonic() >= r.deadline
                if r.result is None and r.process.is_alive() and not timed_out:
                    continue
                running.remove(r)
                r.stop(grace_s=2.0)
                if r.result is not None:
                    _fatal(r.result)
                    on_result(r.result)
                elif timed_out:
                    on_result({"recording": r.recording, "ok": False,
                               "error": f"timed out after {timeout_s:g} s (--recording-timeout); stopped"})
                else:
                    attempts[r.recording] += 1
                    if attempts[r.recording] > retries:
                        on_result({"recording": r.recording, "ok": False,
                                   "error": f"worker lost {attempts[r.recording]} times; gave up"})
                    else:
                        todo.append(r.recording)
    finally:  # SIGTERM, Ctrl-C, a full disk: stop every worker before the driver returns
        for r in running:
            r.stop()


def run_bounded(recording: str, job: Job, files: Optional[Dict[str, bytes]] = None,
                timeout_s: Optional[float] = None) -> Dict[str, Any]:
    """One unit in a child process with a deadline (what a Ray task runs, so that a hang costs only itself)."""
    r = _Running(recording, job, files, timeout_s)
    try:
        while r.result is None and r.process.is_alive():
            left = None if r.deadline is None else r.deadline - time.monotonic()
            if left is not None and left <= 0:
                return {"recording": recording, "ok": False,
                        "error": f"timed out after {timeout_s:g} s (--recording-timeout); stopped"}
            wait([r.process.sentinel, r.recv], timeout=left)
            r.collect()
        r.collect()
        if r.result is None:
            raise RuntimeError(f"the unit's process for {recording} died (exit {r.process.exitcode})")
        return r.result
    finally:
        r.stop()


def _unit_on_host(recording: str, job: Job, shipped, timeout_s: Optional[float] = None) -> Dict[str, Any]:
    """A unit on a cluster host: the bundle from this host's copy of the shipped bytes (one fetch per host); with
    a timeout, in a child process that is stopped at the deadline (a hang costs only its own recording)."""
    if shipped is not None:
        job = dataclasses.replace(job, bundle_path=shipped.local_path())
    return run_unit(recording, job) if timeout_s is None else run_bounded(recording, job, None, timeout_s)


def run_ray(address: str, recordings: Sequence[str], job: Job, files: Optional[Dict[str, bytes]],
            on_result: Callable[[Dict[str, Any]], None], retries: int = RETRIES,
            timeout_s: Optional[float] = None) -> Dict[str, Any]:
    """Units as Ray tasks on the cluster at ``address`` ('auto': the one this machine joined); ascsw.cluster
    ships the bundle once per host, retries units lost with their worker or host and stops on a lost head.
    Each result says the host that ran it and how many attempts it took."""
    from ascsw.cluster import Cluster

    t0 = time.perf_counter()
    with Cluster(address) as cluster:
        shipped = cluster.ship(files, job.manifest_sha256) if files is not None else None

        def report(o) -> None:
            if o.ok:
                _fatal(o.value)
                on_result({**o.value, "host": o.host, "attempts": o.attempts})
            else:
                on_result({"recording": o.item, "ok": False, "error": o.error, "attempts": o.attempts})

        cluster.map(_unit_on_host, list(recordings), args=(job, shipped, timeout_s), on_outcome=report,
                    retries=retries)
        return {"connect_and_run_s": time.perf_counter() - t0, "bundle_bytes": shipped.nbytes if shipped else 0,
                **cluster.summary()}


__all__ = ["RETRIES", "run_local", "run_bounded", "run_ray"]
