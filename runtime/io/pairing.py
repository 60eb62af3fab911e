"""Pairing by header stamp, streaming, in bounded memory, for bag replay and the live node alike.

The rule: each primary message (a colour frame) gets the secondary message (its depth, or a label mask) whose
stamp is nearest, if that is within ``tolerance`` seconds; otherwise it is unpaired. Primaries come out in the
order they went in.

Real recordings do not keep the assumptions a pre-sorted pairing needs: clocks reset, a driver restarts, sim
time starts again at zero, bags get merged, one header carries a stamp a second off. So nothing here assumes
that stamps only rise. A primary is decided, and never waits longer than this, as soon as one of these holds:

- a secondary stamped after it (by at most ``jump`` seconds) has arrived: with a stream that rises locally,
  no later secondary can be nearer (secondaries far beyond ``jump`` belong to another stretch of the clock
  and decide nothing);
- the nearest secondary within tolerance is stamped before it by at most a quarter of the secondary stream's
  period, so the next one cannot be nearer (with jitter up to half a period) (the common case of depth arriving just before its colour frame);
- it has waited ``max_wait`` seconds of arrival time (log time in a bag, the clock live);
- more than ``max_waiting`` primaries wait, or the stream ends.

Secondaries are kept for ``keep`` seconds of arrival time and at most ``max_buffered`` of them: memory is bounded
whatever the stamps do, and after a jump the old stretch ages out instead of blocking the new one. Secondaries
that no primary ever took are counted (``secondary_unmatched``): depth stamped in the future, or a depth
stream from another clock, is reported rather than silently held.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Any, Deque, Dict, List, NamedTuple, Optional, Tuple


class Pairing(NamedTuple):
    primary: Any
    secondary: Optional[Any]  # None: unpaired (or the primary had no stamp to pair by)
    stamp: Optional[float]
    secondary_stamp: Optional[float]


class StampPairer:
    def __init__(self, tolerance: float, max_wait: float = 0.5, jump: float = 1.0, keep: Optional[float] = None,
                 max_waiting: int = 64, max_buffered: int = 64):
        if not (math.isfinite(tolerance) and tolerance > 0):
            raise ValueError(f"tolerance must be a positive number of seconds, got {tolerance}")
        self.tolerance, self.max_wait, self.jump = float(tolerance), float(max_wait), float(jump)
        self.keep = float(keep) if keep is not None else max(2 * self.max_wait, 4 * self.tolerance)
        self.max_waiting, self.max_buffered = int(max_waiting), int(max_buffered)
        self._waiting: Deque[Tuple[Optional[float], float, Any]] = deque()  # (stamp, arrival, primary)
        self._buffer: Deque[List[Any]] = deque()  # [stamp, arrival, secondary, times used], in arrival order
        self._recent: Deque[float] = deque(maxlen=9)  # the last secondary stamps, for the stream's period
        self.stats: Dict[str, int] = {"paired": 0, "unpaired": 0, "secondary_unmatched": 0, "stamp_jumps": 0}
        self._last_primary: Optional[float] = None

    # ---- input ----------------------------------------------------------------------------------------------
    def add_primary(self, stamp: Optional[float], arrival: float, item: Any) -> List[Pairing]:
        """Queue a primary (``stamp`` None: nothing to pair it by, it only keeps its place in the order)."""
        if stamp is not None and self._last_primary is not None and abs(stamp - self._last_primary) > self.jump:
            self.stats["stamp_jumps"] += 1
        if stamp is not None:
            self._last_primary = stamp
        self._waiting.append((stamp, arrival, item))
        return self._release(arrival)

    def add_secondary(self, stamp: float, arrival: float, item: Any) -> List[Pairing]:
        self._buffer.append([float(stamp), arrival, item, 0])
        self._recent.append(float(stamp))
        while len(self._buffer) > self.max_buffered:
            self._evict()
        return self._release(arrival)

    def advance(self, now: float) -> List[Pairing]:
        """Arrival time has moved on without a message (a live node's timer)."""
        return self._release(now)

    def flush(self) -> List[Pairing]:
        """The stream ended: decide everything still waiting, count the secondaries no one took."""
        out = []
        while self._waiting:
            out.append(self._decide(self._waiting.popleft()))
        while self._buffer:
            self._evict()
        return out

    @property
    def waiting(self) -> int:
        return len(self._waiting)

    @property
    def buffered(self) -> int:
        return len(self._buffer)

    # ---- decisions ------------------------------------------------------------------------------------------
    def _period(self) -> Optional[float]:
        stamps = list(self._recent)
        gaps = sorted(b - a for a, b in zip(stamps, stamps[1:]) if 0 < b - a <= self.jump)
        return gaps[len(gaps) // 2] if gaps else None

    def _nearest(self, stamp: float, arrival: Optional[float] = None) -> Optional[List[Any]]:
        """The secondary nearest in stamp; among equally near ones (a driver that repeats stamps, a clock not yet
        set), one no primary has taken yet, and of those the one that arrived nearest the primary (``arrival``):
        the first in the buffer would hand every frame the first depth of the run of equal stamps."""
        best, best_key = None, None
        for entry in self._buffer:
            d = abs(entry[0] - stamp)
            key = (d, entry[3] > 0, abs(entry[1] - arrival) if arrival is not None else 0.0)
            if d <= self.tolerance and (best_key is None or key < best_key):
                best, best_key = entry, key
        return best

    def _ready(self, stamp: Optional[float], arrival: float, now: float) -> bool:
        if stamp is None or now - arrival >= self.max_wait - 1e-9 or len(self._waiting) > self.max_waiting:
            return True
        if any(stamp < e[0] <= stamp + self.jump for e in self._buffer):
            return True
        best = self._nearest(stamp)
        if best is None:
            return False
        period = self._period()
        return period is not None and stamp - best[0] <= period / 4  # safe with jitter up to half a period

    def _decide(self, waiting: Tuple[Optional[float], float, Any]) -> Pairing:
        stamp, arrival, item = waiting
        if stamp is None:
            return Pairing(item, None, None, None)
        best = self._nearest(stamp, arrival)
        if best is None:
            self.stats["unpaired"] += 1
            return Pairing(item, None, stamp, None)
        best[3] += 1
        self.stats["paired"] += 1
        return Pairing(item, best[2], stamp, best[0])

    def _release(self, now: float) -> List[Pairing]:
        out = []
        while self._waiting and self._ready(self._waiting[0][0], self._waiting[0][1], now):
            out.append(self._decide(self._waiting.popleft()))
        while self._buffer and now - self._buffer[0][1] > self.keep:
            # nothing still waiting arrived before this secondary's keep ran out, except what max_wait decides
            self._evict()
        return out

    def _evict(self) -> None:
        entry = self._buffer.popleft()
        if entry[3] == 0:
            self.stats["secondary_unmatched"] += 1
