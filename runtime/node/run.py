"""What both adapters do around their ROS plumbing: build the pipeline before subscribing, wait for a stop
signal, stop the core and report. Kept here so that the adapters hold nothing but ROS calls."""
from __future__ import annotations

import json
import signal
import threading
from typing import Any, Callable, Dict, Optional

from ascsw.runtime.node.params import NodeSettings


def build_pipeline(settings: NodeSettings):
    """The pipeline, before anything subscribes: a missing, tampered or unpinned-mismatch bundle, an unknown
    backend or precision ends the node here with one AscswError. The projector comes later, from camera_info."""
    from ascsw.runtime.pipeline import Pipeline

    pipeline = Pipeline.from_bundle(settings.bundle, precision=settings.precision, backend=settings.backend,
                                    threads=settings.threads, expect_sha256=settings.expect_sha256, sw=settings.sw)
    if settings.depth_topic is not None:
        # The projector is built at the first camera_info, in a subscription's callback: its compiled paths are
        # loaded now (~0.7 s from numba's cache, seconds the first time ever), not while the first frames go by
        # without obstacle points.
        from ascsw.runtime.projector import compiled_projection

        compiled_projection()
    return pipeline


def stop_event() -> threading.Event:
    """An event set by SIGINT or SIGTERM (the node's own handlers: it prints its summary on either)."""
    stop = threading.Event()

    def handler(signum, frame):  # noqa: ARG001
        stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return stop


def wait(stop: threading.Event, ok: Callable[[], bool], step: Optional[Callable[[], None]] = None) -> None:
    """Until a stop signal or the ROS side shuts down; ``step`` spins the ROS 2 executor meanwhile."""
    while not stop.is_set() and ok():
        if step is not None:
            step()
        else:
            stop.wait(0.1)


def check_summary_path(path: Optional[str], bundle: Optional[str]) -> None:
    """--summary-json is written when the node stops, hours later: a path that cannot take it is refused now. A file
    there is replaced (the last run's summary; a restarted node writes its own), a folder or the bundle never."""
    from pathlib import Path

    from ascsw.errors import AscswError
    from ascsw.fsutil import check_writable

    if not path:
        return
    if Path(path).is_dir():
        raise AscswError(f"--summary-json {path} is a folder; give a file name (e.g. {Path(path) / 'summary.json'})")
    check_writable(path, force=True, inputs=[bundle or None])


def finish(core, log: Callable[[str], None], summary_json: Optional[str]) -> Dict[str, Any]:
    snapshot = core.stop()
    log("ascsw-node stopped: " + core.summary())
    if summary_json:
        from ascsw.fsutil import atomic_file

        with atomic_file(summary_json, force=True, inputs=[core.settings.bundle or None]) as tmp:
            tmp.write_text(json.dumps({"settings": dict(core.settings.describe()), **snapshot}, indent=2, default=str))
    return snapshot
