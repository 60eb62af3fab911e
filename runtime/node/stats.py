"""What the live node counts, the way robotics teams measure nodes (ros2_benchmark): frames in and out, drops,
failures by reason, latency from the frame's stamp and from its arrival to publication, rates and CPU.

Every colour frame received ends as exactly one of processed, dropped or failed (a frame still in flight when
the node stops is counted as dropped at shutdown), so ``received == processed + dropped + failed`` always holds
once the node has stopped. Latencies are kept for the last ``window`` frames (memory stays bounded however long
the node runs); counters for the whole run.
"""
from __future__ import annotations

import resource
import threading
import time
from collections import Counter, deque
from typing import Deque, Dict, List, Optional, Tuple

from ascsw.runtime.stats import percentiles

# a stamp this far from the node's clock is on another clock (a bag's original stamps without use_sim_time)
STAMP_CLOCK_LIMIT_S = 3600.0


def cpu_seconds() -> float:
    """User + system CPU time of this process, all threads."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


class NodeStats:
    def __init__(self, window: int = 10000, clock=time.monotonic):
        self._lock = threading.Lock()
        self.clock = clock
        self.received = self.processed = 0
        self.depth_received = self.info_received = 0
        self.dropped: Counter = Counter()  # reason -> frames
        self.failed: Counter = Counter()
        self.depth_failed: Counter = Counter()  # processed, but its depth could not be used (masks only)
        self.last_error: Dict[str, str] = {}
        self.masks_only = 0  # processed without depth
        self.stamp_off_clock = 0
        self.sw_over_bound = 0  # frames whose mask had more components than SW matches (runtime/filter.py)
        self.latency_stamp: Deque[float] = deque(maxlen=window)  # ms, stamp -> publication
        self.latency_arrival: Deque[float] = deque(maxlen=window)  # ms, arrival -> publication
        self.stages: Dict[str, Deque[float]] = {}
        self.window = window
        self.started = clock()
        self._cpu0 = cpu_seconds()
        self._period = (self.started, self._cpu0, 0, 0)  # (time, cpu, received, processed) at the last report

    # ---- counting (any thread) ------------------------------------------------------------------------------
    def count(self, what: str, n: int = 1) -> None:
        with self._lock:
            setattr(self, what, getattr(self, what) + n)

    def drop(self, reason: str, n: int = 1) -> None:
        with self._lock:
            self.dropped[reason] += n

    def fail(self, reason: str, message: str) -> None:
        with self._lock:
            self.failed[reason] += 1
            self.last_error[reason] = message[:300]

    def depth_fail(self, reason: str, message: str) -> None:
        with self._lock:
            self.depth_failed[reason] += 1
            self.last_error[f"depth: {reason}"] = message[:300]

    def done(self, stamp_latency_s: Optional[float], arrival_latency_s: float, timings: Dict[str, float],
             with_depth: bool) -> None:
        with self._lock:
            self.processed += 1
            if not with_depth:
                self.masks_only += 1
            if stamp_latency_s is None or abs(stamp_latency_s) > STAMP_CLOCK_LIMIT_S:
                self.stamp_off_clock += 1
            else:
                self.latency_stamp.append(stamp_latency_s * 1e3)
            self.latency_arrival.append(arrival_latency_s * 1e3)
            for k, v in timings.items():
                self.stages.setdefault(k, deque(maxlen=self.window)).append(v)

    # ---- reading --------------------------------------------------------------------------------------------
    @property
    def total_dropped(self) -> int:
        return sum(self.dropped.values())

    @property
    def total_failed(self) -> int:
        return sum(self.failed.values())

    def period(self) -> Dict[str, float]:
        """Rates and CPU since the previous call (the diagnostics period)."""
        now, cpu = self.clock(), cpu_seconds()
        with self._lock:
            t0, c0, r0, p0 = self._period
            self._period = (now, cpu, self.received, self.processed)
            dt = max(now - t0, 1e-9)
            return {"input_hz": (self.received - r0) / dt, "output_hz": (self.processed - p0) / dt,
                    "cpu_percent": 100.0 * (cpu - c0) / dt, "seconds": dt,
                    "received": self.received - r0, "processed": self.processed - p0}

    def snapshot(self) -> Dict[str, object]:
        with self._lock:
            elapsed = max(self.clock() - self.started, 1e-9)
            return {
                "received": self.received, "processed": self.processed, "dropped": self.total_dropped,
                "failed": self.total_failed, "dropped_by_reason": dict(self.dropped),
                "failed_by_reason": dict(self.failed), "depth_failed_by_reason": dict(self.depth_failed),
                "last_error": dict(self.last_error), "masks_only": self.masks_only,
                "depth_received": self.depth_received, "camera_info_received": self.info_received,
                "latency_stamp_ms": percentiles(self.latency_stamp),
                "latency_arrival_ms": percentiles(self.latency_arrival),
                "stamp_off_clock": self.stamp_off_clock, "sw_over_bound": self.sw_over_bound,
                "stages_ms": {k: percentiles(v, (50, 99)) for k, v in self.stages.items()},
                "elapsed_s": elapsed, "output_hz_mean": self.processed / elapsed,
                "cpu_percent_mean": 100.0 * (cpu_seconds() - self._cpu0) / elapsed,
            }


def summary_line(s: Dict[str, object]) -> str:
    """One line for the log when the node stops."""
    def reasons(d) -> str:
        return ", ".join(f"{k}: {v}" for k, v in sorted(d.items())) if d else ""

    lat = s["latency_stamp_ms"] or s["latency_arrival_ms"]
    which = "stamp" if s["latency_stamp_ms"] else "arrival"
    parts: List[str] = [f"received {s['received']} colour frames: processed {s['processed']}",
                        f"dropped {s['dropped']}" + (f" ({reasons(s['dropped_by_reason'])})" if s["dropped"] else ""),
                        f"failed {s['failed']}" + (f" ({reasons(s['failed_by_reason'])})" if s["failed"] else "")]
    if s["masks_only"]:
        parts.append(f"{s['masks_only']} masks only (no usable depth)")
    if s["sw_over_bound"]:
        parts.append(f"{s['sw_over_bound']} noisy masks over SW's component bound (their smallest components unmatched)")
    if lat:
        parts.append(f"latency {which} -> publish p50 {lat['p50']:.1f} / p90 {lat['p90']:.1f} / p99 {lat['p99']:.1f} ms")
    parts.append(f"{s['output_hz_mean']:.1f} Hz out, CPU {s['cpu_percent_mean']:.0f}% of a core")
    return "; ".join(parts)


def diagnostic_values(s: Dict[str, object], period: Dict[str, float]) -> List[Tuple[str, str]]:
    """The statistics as DiagnosticStatus key/value pairs (strings, as diagnostic_msgs/KeyValue holds them)."""
    out = [("received", s["received"]), ("processed", s["processed"]), ("dropped", s["dropped"]),
           ("failed", s["failed"]), ("masks only", s["masks_only"]),
           ("input rate (Hz)", f"{period['input_hz']:.2f}"), ("output rate (Hz)", f"{period['output_hz']:.2f}"),
           ("CPU (% of one core)", f"{period['cpu_percent']:.1f}")]
    for key, label in (("latency_stamp_ms", "latency stamp->publish"), ("latency_arrival_ms", "latency arrival->publish")):
        for q, v in (s[key] or {}).items():
            out.append((f"{label} {q} (ms)", f"{v:.2f}"))
    if s["stamp_off_clock"]:
        out.append(("stamps off the node's clock", s["stamp_off_clock"]))
    if s["sw_over_bound"]:
        out.append(("SW frames over the component bound", s["sw_over_bound"]))
    for group in ("dropped_by_reason", "failed_by_reason", "depth_failed_by_reason"):
        for reason, n in sorted(s[group].items()):
            out.append((f"{group.split('_by_')[0]}: {reason}", n))
    for reason, text in sorted(s["last_error"].items()):
        out.append((f"last error ({reason})", text))
    return [(k, str(v)) for k, v in out]
