"""The live node's core, with no ROS client library in it: messages in, the pipeline, messages out.

The ROS 1 and ROS 2 adapters only subscribe, publish, read parameters and shut down; everything that decides
what the node does is here, and tested without ROS:

- **Pipeline life.** The pipeline (segmenter and SW) is built once, before the adapter subscribes, so a bundle
  that cannot be trusted ends the node with one message instead of failing on the first frame. The projector
  comes from the first valid camera_info (a zero or non-finite K, or a principal point outside the image, is
  refused with a warning and the node waits for a valid one) and is rebuilt, with SW reset, when the intrinsics
  or the resolution change. The bundle is read once: changing its files afterwards changes nothing.
- **Pairing.** Colour and depth pair by stamp with the replay's rule (ascsw.runtime.io.pairing): the nearest
  depth within ``pair_tolerance``; a colour frame waits for its depth at most ``max_wait``. When no depth has arrived for
  ``depth_timeout`` the node stops waiting and publishes masks only (said once); when it returns, pairing resumes.
- **Latest frame.** One worker thread processes frames; at most one frame waits for it. A frame that arrives
  while another waits replaces it, and the replaced one is counted as dropped: under load the node drops,
  never queues, so latency stays bounded. Where the overlap pays (a GPU: ``Pipeline.overlap_pays``), the waiting
  frame's network starts when the network is free, beside SW and publishing of the frame before it.
- **Faults.** A frame that fails to decode or process is counted with its reason and the node goes on; a depth
  that cannot be used costs only that frame's points.

Images are decoded in the worker, not in the subscription callbacks: a frame that gets replaced is never decoded.
"""
from __future__ import annotations

import threading
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.io.images import decode_image
from ascsw.runtime.io.pairing import StampPairer
from ascsw.runtime.io.ros_messages import header_stamp, overlay
from ascsw.runtime.node.params import NodeSettings
from ascsw.runtime.node.stats import NodeStats, diagnostic_values, summary_line

OK, WARN, ERROR = 0, 1, 2  # diagnostic_msgs/DiagnosticStatus levels


class Outputs:
    """What an adapter gives the core to publish with (called from the worker and ticker threads)."""

    def mask(self, colour_msg: Any, mask: np.ndarray) -> None:
        raise NotImplementedError

    def points(self, colour_msg: Any, frame_id: str, points: np.ndarray) -> None:
        raise NotImplementedError

    def overlay(self, colour_msg: Any, rgb: np.ndarray) -> None:
        raise NotImplementedError

    def diagnostics(self, level: int, message: str, values: List[Tuple[str, str]]) -> None:
        raise NotImplementedError

    def log(self, level: int, text: str) -> None:
        raise NotImplementedError


class _Frame:
    __slots__ = ("colour", "depth", "stamp", "arrival")

    def __init__(self, colour: Any, depth: Any, stamp: float, arrival: float):
        self.colour, self.depth, self.stamp, self.arrival = colour, depth, stamp, arrival


class _InFlight:
    """A frame taken by the worker: its decoded colour and, with the overlap, its network under way."""

    __slots__ = ("frame", "rgb", "pending")

    def __init__(self, frame: _Frame, rgb: np.ndarray, pending: Any):
        self.frame, self.rgb, self.pending = frame, rgb, pending


class NodeCore:
    def __init__(self, pipeline, settings: NodeSettings, outputs: Outputs, stamp_clock: Callable[[], float] = time.time,
                 clock: Callable[[], float] = time.monotonic, max_wait: float = 0.1, depth_timeout: float = 1.0,
                 warn_every: float = 5.0, diagnostics_every: float = 1.0):
        self.pipeline, self.settings, self.out = pipeline, settings, outputs
        self.stamp_clock, self.clock = stamp_clock, clock
        self.depth_timeout, self.warn_every, self.diagnostics_every = depth_timeout, warn_every, diagnostics_every
        self.stats = NodeStats(clock=clock)
        self._lock = threading.Lock()
        self._wake = threading.Condition(self._lock)
        self._pairer = StampPairer(settings.pair_tolerance, max_wait=max_wait, max_waiting=8, max_buffered=16)
        self._slot: Optional[_Frame] = None  # the one frame waiting for the worker
        self._busy = False
        self._stopping = False
        self._stopped = threading.Event()  # wakes the ticker (the worker waits on ``_wake``)
        self._projector = None  # from camera_info; the worker moves it into the pipeline
        self._projector_key: Optional[Tuple] = None
        self._projector_new = False
        self._info_problem: Optional[str] = None
        self._last_depth: Optional[float] = None
        self._last_colour: Optional[float] = None
        self._first_colour: Optional[float] = None
        self._said: Dict[str, float] = {}
        self._shape: Optional[Tuple[int, ...]] = None
        self._threads: List[threading.Thread] = []
        self._next_diag = 0.0
        self._overlap = bool(pipeline.overlap_pays())  # the next frame's network beside this one's SW (see _work)

    # ---- inputs: called from the adapter's callbacks ----------------------------------------------------------
    def on_camera_info(self, msg: Any) -> None:
        from ascsw.runtime.projector import DepthProjector

        self.stats.count("info_received")
        try:
            projector = DepthProjector.from_camera_info(msg, **self.settings.projector_options())
        except AscswError as exc:
            with self._lock:
                self._info_problem = str(exc)
            self._say("info-invalid:" + str(exc)[:60], WARN, f"camera_info on {self.settings.info_topic} refused: {exc}; "
                      "waiting for a valid one (no obstacle points until then)")
            return
        # what the projector uses (binning and ROI applied): the same rule as the replay's camera_info per frame
        key = (projector.fx, projector.fy, projector.cx, projector.cy, projector.image_size)
        for note in projector.notes:
            self._say("info-note:" + note[:60], WARN, f"camera_info on {self.settings.info_topic}: {note}")
        with self._lock:
            self._info_problem = None
            if key == self._projector_key:
                return
            changed = self._projector_key is not None
            self._projector, self._projector_key, self._projector_new = projector, key, True
        if changed:
            self.out.log(WARN, f"camera_info on {self.settings.info_topic} changed (intrinsics or resolution): "
                         "projector rebuilt, SW reset")

    def on_colour(self, msg: Any) -> None:
        now = self.clock()
        self.stats.count("received")
        try:
            stamp = header_stamp(msg)[0]
        except Exception as exc:  # noqa: BLE001 - a message without a usable header is one failed frame
            self.stats.fail("malformed header", f"{self.settings.colour_topic}: {type(exc).__name__}: {exc}")
            return
        with self._lock:
            self._last_colour = now
            if self._stopping:
                self.stats.drop("shutdown")
                return
            if self._first_colour is None:
                self._first_colour = now
            depth_alive = self._depth_alive(now)
            if depth_alive:
                self._submit(self._pairer.add_primary(stamp, now, (msg, now)))
            else:  # masks only: nothing to wait for (and nothing left waiting behind this frame)
                self._submit(self._pairer.flush())
                self._submit_one(msg, None, stamp, now)
        if not depth_alive and self.settings.depth_topic is not None:
            self._say("no-depth", WARN, f"colour frames arrive without depth on {self.settings.depth_topic}: "
                      "publishing masks only, no obstacle points, until depth arrives")

    def on_depth(self, msg: Any) -> None:
        now = self.clock()
        self.stats.count("depth_received")
        try:
            stamp = header_stamp(msg)[0]
        except Exception as exc:  # noqa: BLE001
            self.stats.depth_fail("malformed header", f"{self.settings.depth_topic}: {type(exc).__name__}: {exc}")
            return
        with self._lock:
            self._last_depth = now
            self._submit(self._pairer.add_secondary(stamp, now, msg))
        self._said.pop("no-depth", None)  # said again if depth stops again

    def tick(self) -> None:
        """Time passes: frames that waited long enough for their depth go on; diagnostics once a period."""
        now = self.clock()
        with self._lock:
            self._submit(self._pairer.advance(now))
            colour_recent = self._last_colour is not None and now - self._last_colour < self.depth_timeout
            depth_alone = self._last_depth is not None and now - self._last_depth < self.depth_timeout and not colour_recent
            waiting_info = self.settings.depth_topic is not None and self._projector is None and self._last_depth is not None
        if depth_alone:
            self._say("depth-alone", WARN, f"depth arrives on {self.settings.depth_topic} but no colour frames on "
                      f"{self.settings.colour_topic}: nothing to segment")
        if waiting_info:
            self._say("no-info", WARN, f"no valid camera_info on {self.settings.info_topic} yet"
                      + (f" (last refused: {self._info_problem})" if self._info_problem else "")
                      + ": masks only, no obstacle points", repeat=True)
        if now >= self._next_diag:
            self._next_diag = now + self.diagnostics_every
            self.publish_diagnostics()

    # ---- life -----------------------------------------------------------------------------------------------
    def start(self) -> None:
        for target, name in ((self._work, "ascsw-worker"), (self._tick_loop, "ascsw-ticker")):
            t = threading.Thread(target=target, name=name, daemon=True)
            t.start()
            self._threads.append(t)

    def stop(self, timeout: float = 10.0) -> Dict[str, object]:
        """Stop taking frames, let the frame in flight finish, count the rest as dropped at shutdown."""
        with self._lock:
            self._stopping = True
            self._stopped.set()
            left = len(self._pairer.flush()) + (self._slot is not None)
            self._slot = None
            self._wake.notify_all()
        if left:
            self.stats.drop("shutdown", left)
        for t in self._threads:
            t.join(timeout)
        return self.stats.snapshot()

    def summary(self) -> str:
        return summary_line(self.stats.snapshot())

    # ---- internals ------------------------------------------------------------------------------------------
    def _depth_alive(self, now: float) -> bool:
        """Whether colour frames should wait for depth: a depth topic is set and depth arrived lately (or, before
        any depth, the colour stream is younger than one timeout: the first depth may be just behind)."""
        if self.settings.depth_topic is None:
            return False
        if self._last_depth is not None:
            return now - self._last_depth < self.depth_timeout
        return now - self._first_colour < self.depth_timeout

    def _submit(self, released) -> None:
        for p in released:
            msg, arrival = p.primary
            self._submit_one(msg, p.secondary, p.stamp, arrival)

    def _submit_one(self, colour: Any, depth: Any, stamp: float, arrival: float) -> None:
        """Latest-frame policy (lock held): the newest frame takes the slot; the one it replaces is dropped."""
        if self._stopping:
            self.stats.drop("shutdown")
            return
        if self._slot is not None:
            self.stats.drop("replaced by a newer frame")
        self._slot = _Frame(colour, depth, stamp, arrival)
        self._wake.notify()

    def _tick_loop(self) -> None:
        while not self._stopped.wait(0.02):
            self.tick()

    def _work(self) -> None:
        """Frames one at a time. Where the network leaves the hardware for the rest (``Pipeline.overlap_pays``: a GPU,
        or CPU threads to spare), a frame that is already waiting when the network ends has its network started
        before SW, the projector and publishing run on the frame before it: a camera faster than the pipeline gets
        frames at about the larger of the two stages' rates instead of their sum. A frame that arrives to an idle
        worker runs start to end at once, as without the overlap: nothing waits for a later frame."""
        ahead: Optional[_InFlight] = None  # a frame whose network is under way (overlap only)
        while True:
            with self._lock:
                while ahead is None and self._slot is None and not self._stopping:
                    self._wake.wait()
                frame, self._slot = self._slot, None
                if frame is None and ahead is None:  # stopping, nothing left
                    return
                self._busy = True
                projector = self._projector if frame is not None and self._projector_new else None
                self._projector_new = self._projector_new and projector is None
            try:
                if not self._overlap:
                    self._use_projector(projector)
                    started = self._start(frame, overlap=False)
                    if started is not None:
                        self._finish(started)
                    continue
                started = self._start(frame, overlap=True) if frame is not None else None
                if ahead is not None:
                    self._finish(ahead)  # on the projector it was taken with: the new one is the next frame's
                self._use_projector(projector)
                ahead = started
                if ahead is not None:
                    ahead.pending.wait()  # its network is done: is there a frame to start before finishing it?
                    with self._lock:
                        next_waiting = self._slot is not None and not self._stopping
                    if not next_waiting:
                        done, ahead = ahead, None
                        self._finish(done)
            finally:
                if ahead is None:
                    with self._lock:
                        self._busy = False

    def _use_projector(self, projector) -> None:
        """A projector from a new camera_info, taken with the frame it is for: in use from that frame, SW reset."""
        if projector is not None:
            self.pipeline.projector = projector
            if self._shape is not None:
                self.pipeline.reset()

    def idle(self) -> bool:
        """Nothing waiting for depth, nothing waiting for the worker, nothing in flight."""
        with self._lock:
            return self._slot is None and not self._busy and not self._pairer.waiting

    def _start(self, frame: _Frame, overlap: bool) -> Optional["_InFlight"]:
        """The frame's colour decoded and, with the overlap, its network started; None (counted) when it cannot be
        decoded."""
        s = self.settings
        try:
            rgb = decode_image(frame.colour, s.colour_topic, expect="colour")
        except AscswError as exc:
            self.stats.fail("colour undecodable", str(exc))
            return None
        except Exception as exc:  # noqa: BLE001 - a message that breaks the decoder is one failed frame
            self.stats.fail("colour undecodable", f"{type(exc).__name__}: {exc}")
            return None
        return _InFlight(frame, rgb, self.pipeline.submit(rgb) if overlap else None)

    def _finish(self, job: "_InFlight") -> None:
        """The frame's depth, the pipeline (the rest of it, where its network was started), publishing, statistics."""
        s, frame, rgb = self.settings, job.frame, job.rgb
        depth = None
        if frame.depth is not None:
            depth = self._usable_depth(frame.depth, rgb.shape[:2])
        if self._shape is not None and rgb.shape != self._shape:
            self.pipeline.reset()  # a new camera mode: SW state does not carry over
            self.out.log(WARN, f"{s.colour_topic} changed resolution to {rgb.shape[1]}x{rgb.shape[0]}: SW reset")
        self._shape = rgb.shape
        over = getattr(self.pipeline.sw, "frames_over_bound", 0)
        try:
            if job.pending is not None:
                result = self.pipeline.finish(job.pending, depth, frame.stamp)
            else:
                result = self.pipeline.process(rgb, depth, frame.stamp)
        except Exception as exc:  # noqa: BLE001 - one bad frame must not end the node
            reason = str(exc) if isinstance(exc, AscswError) else f"{type(exc).__name__}: {exc}"
            self.stats.fail("processing", reason)
            return
        if getattr(self.pipeline.sw, "frames_over_bound", 0) > over:
            self.stats.count("sw_over_bound")
        try:
            self.out.mask(frame.colour, result.filtered_mask)
            if result.points is not None:
                frame_id = s.output_frame if s.in_output_frame else str(frame.colour.header.frame_id)
                self.out.points(frame.colour, frame_id, result.points)
            if s.overlay:
                self.out.overlay(frame.colour, overlay(rgb, result.filtered_mask))
        except Exception as exc:  # noqa: BLE001 - a publisher that fails (shutting down) loses this frame only
            self.stats.fail("publish", f"{type(exc).__name__}: {exc}")
            return
        stamp_now = self.stamp_clock()
        self.stats.done(stamp_now - frame.stamp if stamp_now is not None else None, self.clock() - frame.arrival,
                        result.timings, with_depth=result.points is not None)

    def _usable_depth(self, msg: Any, colour_hw) -> Optional[np.ndarray]:
        s = self.settings
        try:
            depth = decode_image(msg, s.depth_topic, expect="depth")
        except AscswError as exc:
            self.stats.depth_fail("undecodable", str(exc))
            return None
        except Exception as exc:  # noqa: BLE001
            self.stats.depth_fail("undecodable", f"{type(exc).__name__}: {exc}")
            return None
        projector = self.pipeline.projector
        if projector is None:
            self.stats.depth_fail("no camera_info yet", f"no valid camera_info on {s.info_topic} yet")
            return None
        problem = projector.geometry_error(depth.shape, colour_hw)
        if problem is not None:
            self.stats.depth_fail("geometry", problem)
            return None
        return depth

    def _say(self, key: str, level: int, text: str, repeat: bool = False) -> None:
        """A warning once (or, with ``repeat``, once every ``warn_every`` seconds)."""
        now = self.clock()
        last = self._said.get(key)
        if last is not None and (not repeat or now - last < self.warn_every):
            return
        self._said[key] = now
        self.out.log(level, text)

    def publish_diagnostics(self) -> None:
        snap = self.stats.snapshot()
        period = self.stats.period()
        level, message = self._health(snap, period)
        try:
            self.out.diagnostics(level, message, diagnostic_values(snap, period))
        except Exception as exc:  # noqa: BLE001 - diagnostics must never take the node down
            self.out.log(WARN, f"cannot publish diagnostics: {type(exc).__name__}: {exc}")

    def _health(self, snap, period) -> Tuple[int, str]:
        rate = f"{period['input_hz']:.1f} Hz in, {period['output_hz']:.1f} Hz out"
        if period["received"] and not period["processed"] and period["seconds"] >= self.diagnostics_every:
            return ERROR, f"frames arrive but none was processed in the last {period['seconds']:.1f} s ({rate})"
        problems = []
        if self.settings.depth_topic is not None and self._projector is None:
            problems.append(f"no valid camera_info on {self.settings.info_topic}")
        if period["received"] and period["processed"] < period["received"]:
            problems.append("dropping frames (the input is faster than the pipeline)")
        if snap["failed"]:
            problems.append(f"{snap['failed']} frames failed")
        lat = snap["latency_stamp_ms"] or snap["latency_arrival_ms"]
        tail = f"; latency p50 {lat['p50']:.0f} ms" if lat else ""
        return (WARN, "; ".join(problems) + f" ({rate}{tail})") if problems else (OK, rate + tail)

