"""Pipeline: segmenter -> SW filter -> depth projector, with per-stage timings. Built once, called per frame.

:meth:`Pipeline.from_bundle` is the one way a pipeline is made, for applications and for ascsw-run,
ascsw-eval and ascsw-bench alike: the bundle's recommended SW setting with any overrides, and a projector from
a camera_info (or given outright).

Two ways to run frames. :meth:`Pipeline.process` does one frame start to end on the caller's thread: the lowest
latency for a frame that arrives alone (a live camera slower than the pipeline). :meth:`Pipeline.stream` (and
:meth:`Pipeline.submit` / :meth:`Pipeline.finish` under it) overlaps the network's work on the next frame with SW
and projection of this one, for frames that are already waiting (a bag, a camera faster than the pipeline): the
network runs on a worker thread, one frame at a time in submission order, and SW and the projector on the
caller's, so a frame costs about the larger of the two rather than their sum, where the network leaves the
hardware for the rest (:meth:`Pipeline.overlap_pays`: a GPU, or CPU threads to spare). On a CPU whose every core
the network already uses, SW and the projector only take turns with it: on the 2-core Xeon this was measured on,
the overlap gained in one run and lost in another (benchmarks/results/overhead_stream_int8.md and the README), so
there :meth:`Pipeline.stream` processes frame by frame. The results are the same either way.
"""
from __future__ import annotations

import dataclasses
import os
import queue
import threading
import time
import weakref
from collections import deque
from concurrent.futures import Future
from pathlib import Path
from typing import Any, Deque, Dict, Iterable, Iterator, Optional, Sequence, Tuple, Union

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.contract import PAPER_SW, SWSettings
from ascsw.runtime.filter import SlidingWindowFilter
from ascsw.runtime.projector import DepthProjector
from ascsw.runtime.segmenter import Segmenter

STAGES = ("preprocess", "inference", "resize_back", "sw", "projection", "total")
WORKER_STOP_S = 10.0  # how long a closing pipeline (or the interpreter at exit) waits for the frame the network is on


@dataclasses.dataclass
class PipelineResult:
    mask: np.ndarray  # raw network mask, uint8 {0, 255} at camera resolution
    filtered_mask: np.ndarray  # after SW (the raw mask when SW is off)
    points: Optional[np.ndarray]  # (N, 3) float32, None without depth or projector
    timings: Dict[str, float]  # milliseconds per stage
    stamp: Optional[float] = None


def sw_settings(recommended: Optional[SWSettings], sw: Union[bool, Dict[str, Any], SWSettings] = True) -> Optional[SWSettings]:
    """The SW setting to run: None for off; the recommended one (the paper's when there is none) for True;
    the recommended one with the given keys replaced for a dict; a SWSettings as it is."""
    if sw is False or sw is None:
        return None
    if isinstance(sw, SWSettings):
        return sw
    base = recommended if recommended is not None else PAPER_SW
    if sw is True:
        return base
    return base.replace(**sw)


class Pending:
    """A frame whose segmentation was started by :meth:`Pipeline.submit`; :meth:`Pipeline.finish` completes it."""

    def __init__(self, future: "Future[Tuple[np.ndarray, Dict[str, float], float]]"):
        self._future = future  # (mask, stage timings, the network's own milliseconds)

    def wait(self) -> None:
        """Until the frame's network is done (its errors are raised by finish)."""
        self._future.exception()


class Pipeline:
    def __init__(self, segmenter: Segmenter, sw: Optional[SlidingWindowFilter] = None,
                 projector: Optional[DepthProjector] = None):
        self.segmenter, self.sw, self.projector = segmenter, sw, projector
        self._calls: Optional["queue.SimpleQueue[Any]"] = None  # the network worker's, made at the first submit
        self._worker: Optional[threading.Thread] = None
        self._stop_worker: Optional[weakref.finalize] = None
        self._in_flight: Deque[Pending] = deque()  # submitted, not finished, oldest first: the segmenter is the worker's

    @classmethod
    def from_bundle(cls, path: Union[str, Path], precision: str = "auto", backend: str = "auto",
                    providers: Optional[Sequence[str]] = None, threads: Optional[int] = None,
                    expect_sha256: Optional[str] = None, sw: Union[bool, Dict[str, Any], SWSettings] = True,
                    projector: Optional[DepthProjector] = None, camera_info: Any = None, spin: bool = False,
                    inference_precision: str = "auto", **projector_options: Any) -> "Pipeline":
        """``sw``: True for the bundle's recommended settings (the paper's when it has none), a dict of
        overrides on top of them (e.g. ``{"window": 25}``), a SWSettings, or False.
        ``expect_sha256``: the manifest's sha256 this application was configured with; anything else is refused.
        ``backend`` / ``inference_precision``: see Segmenter (auto: OpenVINO on a CPU when installed).
        Give a projector, or a camera_info (CameraInfo message or dict with K) and projector options."""
        seg = Segmenter(path, precision=precision, providers=providers, threads=threads, spin=spin,
                        expect_sha256=expect_sha256, backend=backend, inference_precision=inference_precision)
        chosen = sw_settings(seg.metadata.sw, sw)
        filt = SlidingWindowFilter(**chosen.filter_options()) if chosen is not None else None
        if projector is None and camera_info is not None:
            projector = DepthProjector.from_camera_info(camera_info, **projector_options)
        return cls(seg, filt, projector)

    def reset(self) -> None:
        if self.sw is not None:
            self.sw.reset()

    def process(self, rgb: np.ndarray, depth: Optional[np.ndarray] = None, stamp: Optional[float] = None) -> PipelineResult:
        """One frame, start to end, on this thread."""
        if self._in_flight:
            raise AscswError(f"{len(self._in_flight)} submitted frame(s) are not finished: finish() them before process(), "
                             "which would otherwise run the network beside them")
        mask, timings, network_ms = self._segment(rgb)
        return self._after_network(mask, timings, network_ms, depth, stamp)

    def submit(self, rgb: np.ndarray) -> Pending:
        """Start segmenting ``rgb`` on the pipeline's worker thread and return at once. Frames are segmented one at a
        time, in the order submitted; ``rgb`` is read until its segmentation is done, so it must not be written
        to before :meth:`finish`. Finish every submitted frame, in order, before calling :meth:`process`."""
        if self._worker is None:
            self._calls = queue.SimpleQueue()
            # a daemon, unlike a ThreadPoolExecutor's threads (which the interpreter joins at exit without a limit),
            # so that a network that hangs (a driver, a GPU) cannot keep a stopped node's process alive; stopped when
            # the pipeline is collected, and at exit, given a while to end the frame it is on (an engine still running
            # as the interpreter finalizes aborts it)
            self._worker = threading.Thread(target=_serve, args=(self._calls,), name="ascsw-network", daemon=True)
            self._worker.start()
            self._stop_worker = weakref.finalize(self, _stop, self._calls, self._worker)
        future: Future = Future()
        self._calls.put((future, self._segment, rgb))
        pending = Pending(future)
        self._in_flight.append(pending)
        return pending

    def finish(self, pending: Pending, depth: Optional[np.ndarray] = None,
               stamp: Optional[float] = None) -> PipelineResult:
        """Wait for a submitted frame's mask, then run SW and the projector on it here. Frames must be finished in
        the order they were submitted (SW's state runs frame to frame); a frame whose segmentation failed raises
        its error here."""
        if pending not in self._in_flight:
            raise AscswError("this frame was already finished or discarded")
        if pending is not self._in_flight[0]:
            raise AscswError("frames must be finished in the order they were submitted: SW's state runs frame to frame")
        pending.wait()  # first: interrupted here, the frame is still in flight (the segmenter still the worker's)
        self._in_flight.popleft()
        mask, timings, network_ms = pending._future.result()
        return self._after_network(mask, timings, network_ms, depth, stamp)

    def discard(self, pending: Pending) -> None:
        """Give up on a submitted frame: wait for its segmentation to end and drop it (SW is not advanced)."""
        if pending in self._in_flight:
            pending.wait()  # any error is the dropped frame's
            self._in_flight.remove(pending)

    def discard_all(self) -> None:
        """Give up on every frame still in flight (a caller that stops part way)."""
        for pending in list(self._in_flight):
            self.discard(pending)

    def overlap_pays(self) -> bool:
        """Whether running the network one frame ahead can make frames cheaper here: where it runs on a GPU, or on
        fewer CPU threads than this process may use. Where it already takes every core (the CPU backends' default),
        SW and the projector would only take turns with it."""
        engine = self.segmenter.engine
        if getattr(engine, "device", "CPU") == "GPU":
            return True
        threads = getattr(engine, "threads", None)
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
        return threads is not None and threads < cores

    def stream(self, frames: Iterable[Tuple[np.ndarray, Optional[np.ndarray], Optional[float]]],
               overlap: Optional[bool] = None) -> Iterator[PipelineResult]:
        """Results of (rgb, depth, stamp) frames, in order. With ``overlap`` (None: :meth:`overlap_pays`), one frame
        ahead: frame t+1's network runs while SW and the projector work on frame t (and while the next frame is
        read from ``frames``, so each frame's rgb must be an array of its own, not a buffer the source refills);
        without, :meth:`process` on each. The same results either way; a frame whose processing fails raises here
        and ends the stream."""
        if not (self.overlap_pays() if overlap is None else overlap):
            for rgb, depth, stamp in frames:
                yield self.process(rgb, depth, stamp)
            return
        ahead: Optional[Tuple[Pending, Optional[np.ndarray], Optional[float]]] = None
        done: Optional[Tuple[Pending, Optional[np.ndarray], Optional[float]]] = None
        try:
            for rgb, depth, stamp in frames:
                done, ahead = ahead, (self.submit(rgb), depth, stamp)
                if done is not None:
                    yield self.finish(*done)
            if ahead is not None:
                done, ahead = ahead, None
                yield self.finish(*done)
        finally:  # the caller stopped early, or a frame failed: none of this stream's frames is left in flight
            for left in (done, ahead):
                if left is not None:
                    self.discard(left[0])

    def close(self) -> None:
        """Stop the network's worker thread (made by submit/stream) once the frames given to it are done (waiting
        ``WORKER_STOP_S`` at most); the pipeline can still process() afterwards, and submit() makes a new one."""
        if self._stop_worker is not None:
            self._stop_worker()
            self._worker = self._calls = self._stop_worker = None

    def _segment(self, rgb: np.ndarray) -> Tuple[np.ndarray, Dict[str, float], float]:
        t0 = time.perf_counter()
        mask, timings = self.segmenter.segment_timed(rgb)
        return mask, timings, (time.perf_counter() - t0) * 1e3

    def _after_network(self, mask: np.ndarray, timings: Dict[str, float], network_ms: float,
                       depth: Optional[np.ndarray], stamp: Optional[float]) -> PipelineResult:
        """SW and projection of a frame whose mask the network gave. ``total`` is the frame's own work (its network,
        SW and projection), the same whether or not other frames' work ran between them."""
        t1 = time.perf_counter()
        filtered = self.sw.update(mask) if self.sw is not None else mask
        t2 = time.perf_counter()
        points = None
        if self.projector is not None and depth is not None:
            # SW's kept pixels are the filtered mask's: the projector need not scan the frame for them again
            points = self.projector.project(filtered, depth, self.sw.kept_pixels if self.sw is not None else None)
        t3 = time.perf_counter()
        timings.update(sw=(t2 - t1) * 1e3, projection=(t3 - t2) * 1e3, total=network_ms + (t3 - t1) * 1e3)
        return PipelineResult(mask, filtered, points, timings, stamp)


def _stop(calls: "queue.SimpleQueue[Any]", worker: threading.Thread) -> None:
    """The worker told to end after the calls it holds, and waited for (not from itself: a pipeline collected on the
    worker's own thread)."""
    calls.put(None)
    if worker is not threading.current_thread():
        worker.join(WORKER_STOP_S)


def _serve(calls: "queue.SimpleQueue[Any]") -> None:
    """The network's worker: (future, function, argument) calls in order, each answered in its future, until None."""
    while True:
        call = calls.get()
        if call is None:
            return
        future, fn, arg = call
        if future.set_running_or_notify_cancel():
            try:
                future.set_result(fn(arg))
            except BaseException as exc:  # noqa: BLE001 - whatever it is, finish() raises it on the caller's thread
                future.set_exception(exc)
        # nothing of the last call kept while waiting for the next: its function is the pipeline's, which must stay
        # free to be collected (its finalizer ends this thread; engines left alive at exit abort the interpreter)
        del call, future, fn, arg
