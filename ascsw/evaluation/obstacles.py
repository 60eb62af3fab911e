"""Obstacle-level evaluation: what reaches the robot's costmap, judged cable by cable on the floor.

Per frame, the detections are what the robot publishes: the (SW-filtered) mask through the DepthProjector,
voxel centroids in the base frame. The truth is each cable's own points (ascsw.evaluation.ground_truth).
Every definition, with the numbers in :class:`ObstacleSettings`:

- **Range** of a point: its distance on the floor from the robot, hypot(x, y) in the base frame (in the camera
  frame, when no extrinsic is known, its 3-D distance from the camera). Points at ``max_range_m`` (the last band's
  far edge, 5 m) or farther are not evaluated, neither as detections nor as truth; they can still match.
- **Match**: a detected point and a true point match when they are at most ``tolerance_m`` apart on the floor
  (x, y; 3-D in the camera frame). A cable's height (8-16 mm) is below the depth noise, so height is not used.
- **A cable in view in a band** (0-1, 1-2, 2-3, 3-5 m), in one frame: it has at least ``min_points`` true voxels
  with a range in [lo, hi). **Detected there**: one of those voxels matches a detected point. **Recall by
  band** = (cable, frame) pairs detected / in view. **Recall within 2 m** is the band [0, ``near_m``): whether
  the part of each cable the robot is about to reach is in the costmap, frame by frame.
- **Obstacle-voxel precision** = detected voxels in range that match a true voxel of any cable / detected voxels
  in range; **recall** = true voxels in range that match a detection / true voxels in range.
- **Phantom point**: a detected voxel in range that matches no true voxel. **Phantom cells**: the cells of a
  ``cell_m`` grid holding a phantom point: on the floor of a world-fixed grid when camera poses are known (what a
  costmap's global frame keeps), else of the base frame (x, z of the optical frame in the camera frame).
  ``phantom_cells_per_frame``: phantom cells summed over frames, per frame: the costmap area wrongly marked,
  times how long (what the default objective cuts). **Phantom obstacles** of a frame: its 8-connected groups of
  phantom cells (``phantom_obstacles_per_frame``: summed over frames, per frame; an erosion that splits one
  phantom into pieces raises it). ``phantom_frame_rate``: the share of frames with at least one phantom obstacle
  (``_near``: with a phantom point within near_m); it saturates while a persistent distractor is in view.
- **Persistence**: a phantom obstacle in frame t continues every phantom event that had a cell within one cell
  (Chebyshev) of one of its cells in frames t-1 ... t-1-``decay_frames``; events it joins merge. With decay 0
  the events are the 26-connected groups of phantom cells in (cell x, cell y, frame). An event lasts last - first
  + 1 frames; a costmap that drops a mark ``decay_frames`` frames after its last point keeps it that long plus
  the decay. A phantom that flickers is short; a door threshold read as cable lasts as long as it is in view.
- **Time to first detection** (cables with ids stable over the sequence): from the first frame a cable is in view
  in any band to the first frame, from then on, it is detected in any band; a cable never detected while in view
  is missed. The ``entered`` ones came into view after the sequence's first evaluated frame, so their delay is
  the detector's and SW's lag, not a start-up effect.

All counts are sums (:class:`ObstacleCounts`), so they pool over sequences and corpus recordings exactly.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np

from ascsw.errors import AscswError

DEFAULT_BANDS_M = (0.0, 1.0, 2.0, 3.0, 5.0)
CAUSES = ("flickering_shadow", "door_threshold", "baseboard")  # what a synthetic phantom lies on, in this order
DURATION_BINS = ((1, 1), (2, 2), (3, 5), (6, 10), (11, 30), (31, 100), (101, None))
_KEY = 1 << 21  # cell coordinates pack into one int64 key; +-1M cells (50 km at 5 cm) each way


@dataclasses.dataclass(frozen=True)
class ObstacleSettings:
    """The numbers behind every obstacle metric (module docstring). Defaults: a 10 cm match (two 5 cm costmap
    cells; a pixel on the floor 3 m ahead spans about 8 cm along the range for a 0.3 m high camera), the issue's
    bands, the robot's 2 cm voxel leaf, a 5 cm costmap cell, and 3 voxels (6 cm of cable) for a cable to count
    as in view in a band, so that a cable grazing a band's edge by one voxel is not a miss or a hit."""

    tolerance_m: float = 0.10
    bands_m: Tuple[float, ...] = DEFAULT_BANDS_M
    near_m: float = 2.0
    voxel_m: float = 0.02
    cell_m: float = 0.05
    min_points: int = 3
    decay_frames: int = 0
    z_range: Tuple[float, float] = (0.1, 10.0)  # the projector's (DepthProjector's default)

    def __post_init__(self):
        bands = tuple(float(b) for b in self.bands_m)
        for name in ("tolerance_m", "near_m", "cell_m", "voxel_m"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v) or v < 0 or (
                    v == 0 and name != "voxel_m"):
                raise AscswError(f"obstacle setting {name} must be a positive number of metres, got {v!r}")
        if len(bands) < 2 or any(not math.isfinite(b) for b in bands) or bands[0] < 0 or \
                any(b >= c for b, c in zip(bands, bands[1:])):
            raise AscswError(f"obstacle bands must be increasing distances from 0 (e.g. 0 1 2 3 5), got {self.bands_m!r}")
        if not isinstance(self.min_points, int) or self.min_points < 1:
            raise AscswError(f"obstacle setting min_points must be a whole number >= 1, got {self.min_points!r}")
        if not isinstance(self.decay_frames, int) or not 0 <= self.decay_frames <= 10_000:
            raise AscswError(f"obstacle setting decay_frames must be a whole number from 0 to 10000, "
                             f"got {self.decay_frames!r}")
        object.__setattr__(self, "bands_m", bands)

    @property
    def max_range_m(self) -> float:
        return self.bands_m[-1]

    def band_labels(self) -> List[str]:
        return [f"{a:g}-{b:g} m" for a, b in zip(self.bands_m, self.bands_m[1:])]

    @property
    def near_label(self) -> str:
        return f"within {self.near_m:g} m"

    def ranges(self) -> List[Tuple[str, float, float]]:
        """(label, lo, hi) of every band, then the near range."""
        return [(lab, a, b) for lab, a, b in zip(self.band_labels(), self.bands_m, self.bands_m[1:])] + \
            [(self.near_label, 0.0, self.near_m)]

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        d["bands_m"], d["z_range"] = list(self.bands_m), list(self.z_range)
        return d


def point_range(points: np.ndarray, planar: bool) -> np.ndarray:
    """Distance from the robot on the floor (base frame), or from the camera in 3-D (optical frame)."""
    return np.hypot(points[:, 0], points[:, 1]) if planar else np.linalg.norm(points, axis=1)


@dataclasses.dataclass
class FrameMatch:
    """One frame's detections against its truth (see the module docstring for every term)."""

    in_view: Dict[str, List[int]]  # range label -> ids of the cables in view there
    detected: Dict[str, List[int]]  # range label -> ids of those detected there
    any_in_view: Dict[int, float]  # id -> its nearest in-range true point's range, for cables in view anywhere
    any_detected: List[int]
    det_voxels: int
    det_matched: int
    gt_voxels: int
    gt_matched: int
    phantoms: np.ndarray  # (P, 3) the phantom points
    phantom_near: bool


def _within(query: np.ndarray, reference: np.ndarray, tolerance: float) -> np.ndarray:
    """For each query point, whether some reference point lies within ``tolerance``."""
    if not len(query) or not len(reference):
        return np.zeros(len(query), bool)
    from scipy.spatial import cKDTree

    d, _ = cKDTree(reference).query(query, k=1, distance_upper_bound=np.nextafter(tolerance, np.inf))
    return d <= tolerance


def match_frame(detected: np.ndarray, truth: Dict[int, np.ndarray], settings: ObstacleSettings,
                planar: bool = True) -> FrameMatch:
    """Match one frame's detected points (N, 3) against each cable's true points {id: (M, 3)}."""
    det = np.asarray(detected, np.float64).reshape(-1, 3)
    ids = sorted(truth)
    gt = np.concatenate([np.asarray(truth[i], np.float64).reshape(-1, 3) for i in ids]) if ids else np.zeros((0, 3))
    owner = np.repeat(np.array(ids, np.int64), [len(truth[i]) for i in ids]) if ids else np.zeros(0, np.int64)
    dims = 2 if planar else 3
    tol = settings.tolerance_m
    det_range, gt_range = point_range(det, planar), point_range(gt, planar)
    det_in, gt_in = det_range < settings.max_range_m, gt_range < settings.max_range_m
    gt_hit = _within(gt[:, :dims], det[:, :dims], tol)
    det_hit = _within(det[:, :dims], gt[:, :dims], tol)
    in_view: Dict[str, List[int]] = {}
    found: Dict[str, List[int]] = {}
    for label, lo, hi in settings.ranges():
        band = gt_in & (gt_range >= lo) & (gt_range < hi)
        in_view[label], found[label] = [], []
        for i in ids:
            mine = band & (owner == i)
            if np.count_nonzero(mine) >= settings.min_points:
                in_view[label].append(i)
                if gt_hit[mine].any():
                    found[label].append(i)
    any_in_view: Dict[int, float] = {}
    any_found = []
    for i in ids:
        mine = gt_in & (owner == i)
        if np.count_nonzero(mine) >= settings.min_points:
            any_in_view[i] = float(gt_range[mine].min())
            if gt_hit[mine].any():
                any_found.append(i)
    phantom = det_in & ~det_hit
    return FrameMatch(in_view=in_view, detected=found, any_in_view=any_in_view, any_detected=any_found,
                      det_voxels=int(det_in.sum()), det_matched=int((det_in & det_hit).sum()),
                      gt_voxels=int(gt_in.sum()), gt_matched=int((gt_in & gt_hit).sum()),
                      phantoms=det[phantom], phantom_near=bool((phantom & (det_range < settings.near_m)).any()))


def phantom_cells(points: np.ndarray, settings: ObstacleSettings, kind: str,
                  pose: Optional[Tuple[float, float, float]] = None) -> np.ndarray:
    """(N, 2) int64 grid cells of phantom points, one row per point: on the floor of the world (``pose``: the
    base's x, y, yaw) or of the base frame, or the optical frame's x, z."""
    if kind == "camera":
        plane = points[:, [0, 2]]
    else:
        plane = points[:, :2].astype(np.float64)
        if pose is not None:
            x, y, yaw = pose
            c, s = math.cos(yaw), math.sin(yaw)
            plane = np.stack([c * plane[:, 0] - s * plane[:, 1] + x, s * plane[:, 0] + c * plane[:, 1] + y], 1)
    return np.floor(plane / settings.cell_m).astype(np.int64)


def _keys(cells: np.ndarray) -> np.ndarray:
    return (cells[:, 0] + _KEY // 2) * _KEY + (cells[:, 1] + _KEY // 2)


_NEIGHBOURS = np.array([(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1)], np.int64)


def _lookup(sorted_keys: np.ndarray, keys: np.ndarray) -> np.ndarray:
    """Index of each key in ``sorted_keys``, -1 where absent."""
    if not len(sorted_keys):
        return np.full(len(keys), -1, np.int64)
    pos = np.minimum(np.searchsorted(sorted_keys, keys), len(sorted_keys) - 1)
    return np.where(sorted_keys[pos] == keys, pos, -1)


def _neighbour_pairs(a_cells: np.ndarray, b_keys_sorted: np.ndarray) -> Tuple[np.ndarray, np.ndarray]:
    """(i, j): cell i of ``a_cells`` lies within one cell (Chebyshev) of the j-th of ``b_keys_sorted``."""
    rows, cols = [], []
    for off in _NEIGHBOURS:
        j = _lookup(b_keys_sorted, _keys(a_cells + off))
        hit = j >= 0
        rows.append(np.flatnonzero(hit))
        cols.append(j[hit])
    return np.concatenate(rows), np.concatenate(cols)


class PhantomTracker:
    """Phantom obstacles per frame and phantom events over frames (module docstring), frame by frame in bounded
    memory: only the last ``decay_frames + 1`` frames' cells are kept."""

    def __init__(self, decay_frames: int = 0):
        self.reach = decay_frames + 1
        self.recent: List[Tuple[int, np.ndarray, np.ndarray]] = []  # (frame, sorted cell keys, event per key)
        self.parent: Dict[int, int] = {}
        self.span: Dict[int, List[int]] = {}  # root event -> [first frame, last frame]
        self.causes: Dict[int, np.ndarray] = {}  # root event -> phantom points per cause code

    def _find(self, e: int) -> int:
        while self.parent[e] != e:
            self.parent[e] = self.parent[self.parent[e]]
            e = self.parent[e]
        return e

    def _union(self, a: int, b: int) -> int:
        a, b = self._find(a), self._find(b)
        if a == b:
            return a
        keep, gone = min(a, b), max(a, b)
        self.parent[gone] = keep
        self.span[keep] = [min(self.span[keep][0], self.span[gone][0]), max(self.span[keep][1], self.span[gone][1])]
        self.causes[keep] = self.causes[keep] + self.causes.pop(gone)
        del self.span[gone]
        return keep

    def add(self, frame: int, cells: np.ndarray, causes: Optional[np.ndarray] = None) -> int:
        """Frame ``frame``'s phantom cells (one row per phantom point; ``causes``: a code per point, 0 = none
        known, k = CAUSES[k - 1]); returns how many phantom obstacles the frame has."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        self.recent = [r for r in self.recent if frame - r[0] <= self.reach]
        if not len(cells):
            return 0
        cells = np.asarray(cells, np.int64).reshape(-1, 2)
        keys, first, inverse = np.unique(_keys(cells), return_index=True, return_inverse=True)
        unique_cells = cells[first]
        a, b = _neighbour_pairs(unique_cells, keys)
        n = len(keys)
        count, comp = connected_components(coo_matrix((np.ones(len(a)), (a, b)), shape=(n, n)), directed=False)
        point_comp = comp[inverse.ravel()]
        codes = np.zeros(len(cells), np.int64) if causes is None else np.asarray(causes, np.int64)
        per_comp = np.zeros((count, len(CAUSES) + 1), np.int64)
        np.add.at(per_comp, (point_comp, codes), 1)
        linked: List[set] = [set() for _ in range(count)]
        for _, old_keys, old_events in self.recent:
            i, j = _neighbour_pairs(unique_cells, old_keys)
            for c, e in zip(comp[i].tolist(), old_events[j].tolist()):
                linked[c].add(e)
        events = np.empty(count, np.int64)
        for c in range(count):
            roots = {self._find(e) for e in linked[c]}
            if roots:
                root = min(roots)
                for other in roots:
                    root = self._union(root, other)
                self.span[root][1] = frame
            else:
                root = len(self.parent)
                self.parent[root] = root
                self.span[root] = [frame, frame]
                self.causes[root] = np.zeros(len(CAUSES) + 1, np.int64)
            self.causes[root] = self.causes[root] + per_comp[c]
            events[c] = root
        self.recent.append((frame, keys, events[comp]))
        return int(count)

    def durations(self) -> List[Tuple[int, str]]:
        """(frames, cause) of every phantom event so far; cause: what most of its phantom points lay on."""
        out = []
        for root, (first, last) in sorted(self.span.items()):
            c = self.causes[root]
            cause = "other" if c[1:].max(initial=0) <= c[0] else CAUSES[int(np.argmax(c[1:]))]
            out.append((last - first + 1, cause))
        return out


@dataclasses.dataclass
class ObstacleCounts:
    """One sequence's obstacle counts (or several pooled): every field a sum, a list or a dict of sums."""

    frames: int = 0
    bands: Dict[str, List[int]] = dataclasses.field(default_factory=dict)  # range label -> [in view, detected]
    det_voxels: int = 0
    det_matched: int = 0
    gt_voxels: int = 0
    gt_matched: int = 0
    phantom_points: int = 0
    phantom_cells: int = 0
    phantom_obstacles: int = 0
    phantom_frames: int = 0
    phantom_frames_near: int = 0
    phantom_durations: List[int] = dataclasses.field(default_factory=list)
    phantom_duration_causes: List[str] = dataclasses.field(default_factory=list)
    phantom_points_by_cause: Dict[str, int] = dataclasses.field(default_factory=dict)
    first_detections: List[Dict[str, Any]] = dataclasses.field(default_factory=list)
    component_frames: int = 0  # frames whose cables were the label's connected components (no instance image)
    frame_kinds: List[str] = dataclasses.field(default_factory=list)
    fps: Optional[float] = None

    @classmethod
    def pooled(cls, parts: Sequence["ObstacleCounts"]) -> "ObstacleCounts":
        out = cls()
        for p in parts:
            for f in dataclasses.fields(cls):
                mine, theirs = getattr(out, f.name), getattr(p, f.name)
                if f.name == "fps":
                    out.fps = theirs if out.fps in (None, theirs) else out.fps
                elif f.name == "frame_kinds":
                    out.frame_kinds = sorted(set(mine) | set(theirs))
                elif f.name == "bands":
                    for k, (v, d) in theirs.items():
                        mine.setdefault(k, [0, 0])
                        mine[k] = [mine[k][0] + v, mine[k][1] + d]
                elif f.name == "phantom_points_by_cause":
                    for k, v in theirs.items():
                        mine[k] = mine.get(k, 0) + v
                elif isinstance(mine, list):
                    mine.extend(theirs)
                else:
                    setattr(out, f.name, mine + theirs)
        return out

    def scores(self, settings: Optional[ObstacleSettings] = None) -> Dict[str, Any]:
        """Rates from the counts; None where a rate has nothing to count (no cable in view in that band)."""
        def rate(a, b):
            return a / b if b else None

        near = next((k for k in self.bands if k.startswith("within")), None)
        if settings is not None:
            near = settings.near_label
        d = np.array(self.phantom_durations, np.int64)
        out: Dict[str, Any] = {
            "frames": self.frames,
            "recall_by_band": {k: rate(v[1], v[0]) for k, v in self.bands.items() if not k.startswith("within")},
            "in_view_by_band": {k: v[0] for k, v in self.bands.items() if not k.startswith("within")},
            "near_recall": rate(*self.bands.get(near, [0, 0])[::-1]) if near else None,
            "near_in_view": self.bands.get(near, [0, 0])[0] if near else 0,
            "voxel_precision": rate(self.det_matched, self.det_voxels),
            "voxel_recall": rate(self.gt_matched, self.gt_voxels),
            "phantom_frame_rate": rate(self.phantom_frames, self.frames),
            "phantom_frame_rate_near": rate(self.phantom_frames_near, self.frames),
            "phantom_obstacles_per_frame": rate(self.phantom_obstacles, self.frames),
            "phantom_cells_per_frame": rate(self.phantom_cells, self.frames),
            "phantom_events": int(len(d)),
            "phantom_duration_median": float(np.median(d)) if len(d) else None,
            "phantom_duration_p90": float(np.percentile(d, 90)) if len(d) else None,
            "phantom_duration_max": int(d.max()) if len(d) else None,
            "phantom_events_3_frames_or_more": int((d >= 3).sum()),
            "phantom_duration_histogram": duration_histogram(self.phantom_durations),
            "phantom_points_by_cause": dict(self.phantom_points_by_cause),
            "phantom_events_by_cause": _events_by_cause(self.phantom_durations, self.phantom_duration_causes),
            "cables": _first_detection_summary(self.first_detections, self.fps),
            "frame": "/".join(self.frame_kinds) or None,
            "instances": "connected components of the label mask" if self.component_frames else "instance images",
        }
        if self.component_frames and self.component_frames < self.frames:
            out["instances"] = f"instance images, and connected components in {self.component_frames} frames"
        return out


def duration_histogram(durations: Iterable[int]) -> Dict[str, int]:
    d = np.asarray(list(durations), np.int64)
    out = {}
    for lo, hi in DURATION_BINS:
        label = f"{lo}" if lo == hi else (f"{lo}-{hi}" if hi else f">{lo - 1}")
        out[label] = int(((d >= lo) & (d <= (hi if hi else np.iinfo(np.int64).max))).sum())
    return out


def _events_by_cause(durations: List[int], causes: List[str]) -> Dict[str, Dict[str, Any]]:
    out: Dict[str, Dict[str, Any]] = {}
    for cause in sorted(set(causes)):
        d = np.array([x for x, c in zip(durations, causes) if c == cause])
        out[cause] = {"events": int(len(d)), "median_frames": float(np.median(d)), "max_frames": int(d.max())}
    return out


def _first_detection_summary(records: List[Dict[str, Any]], fps: Optional[float]) -> Dict[str, Any]:
    if not records:
        return {"tracked": 0}
    entered = [r for r in records if r["entered"]]
    delays = [r["delay_frames"] for r in entered if r["delay_frames"] is not None]
    out = {"tracked": len(records), "detected": sum(r["delay_frames"] is not None for r in records),
           "entered_view": len(entered), "entered_and_detected": len(delays),
           "median_delay_frames_after_entering": float(np.median(delays)) if delays else None,
           "max_delay_frames_after_entering": int(max(delays)) if delays else None,
           "missed": [{"sequence": r.get("sequence"), "cable": r["cable"]} for r in records if r["delay_frames"] is None]}
    if fps and delays:
        out["median_delay_s_after_entering"] = float(np.median(delays)) / fps
        out["max_delay_s_after_entering"] = float(max(delays)) / fps
    # each cable's own record, so that a report can be checked against what was drawn, cable by cable
    out["per_cable"] = [{"sequence": r.get("sequence"), "cable": r["cable"], "in_view_frame": r["in_view_frame"],
                         "entered": r["entered"], "detected_frame": r["detected_frame"],
                         "delay_frames": r["delay_frames"],
                         "delay_s": None if r["delay_frames"] is None or not fps else r["delay_frames"] / fps,
                         "range_in_view_m": r["range_in_view_m"], "range_detected_m": r.get("range_detected_m")}
                        for r in records]
    return out


class SequenceObstacles:
    """Accumulates one sequence's frames, in temporal order, into :class:`ObstacleCounts`."""

    def __init__(self, settings: ObstacleSettings, kind: str, stable_ids: bool = True, fps: Optional[float] = None,
                 name: str = ""):
        self.settings, self.kind, self.stable_ids, self.name = settings, kind, stable_ids, name
        self.counts = ObstacleCounts(frame_kinds=[kind], fps=fps)
        self.counts.bands = {label: [0, 0] for label, _, _ in settings.ranges()}
        self.tracker = PhantomTracker(settings.decay_frames)
        self.cables: Dict[int, Dict[str, Any]] = {}
        self.first_frame: Optional[int] = None

    def add(self, frame: int, match: FrameMatch, pose: Optional[Tuple[float, float, float]] = None,
            causes: Optional[np.ndarray] = None, components: bool = False) -> int:
        """Count one frame (in temporal order); returns its number of phantom obstacles."""
        c = self.counts
        c.frames += 1
        c.component_frames += int(components)
        if self.first_frame is None:
            self.first_frame = frame
        for label in match.in_view:
            c.bands[label][0] += len(match.in_view[label])
            c.bands[label][1] += len(match.detected[label])
        c.det_voxels += match.det_voxels
        c.det_matched += match.det_matched
        c.gt_voxels += match.gt_voxels
        c.gt_matched += match.gt_matched
        cells = phantom_cells(match.phantoms, self.settings, self.kind, pose)
        obstacles = self.tracker.add(frame, cells, causes)
        c.phantom_points += len(match.phantoms)
        c.phantom_cells += int(len(np.unique(_keys(cells)))) if len(cells) else 0
        c.phantom_obstacles += obstacles
        c.phantom_frames += int(obstacles > 0)
        c.phantom_frames_near += int(match.phantom_near)
        if causes is not None and len(causes):
            for code in np.unique(causes):
                name = "other" if code == 0 else CAUSES[int(code) - 1]
                c.phantom_points_by_cause[name] = c.phantom_points_by_cause.get(name, 0) + int((causes == code).sum())
        if self.stable_ids and not components:
            for cable, nearest in match.any_in_view.items():
                rec = self.cables.setdefault(cable, {"cable": cable, "sequence": self.name, "in_view_frame": frame,
                                                     "entered": frame > self.first_frame,
                                                     "range_in_view_m": nearest, "detected_frame": None})
                if rec["detected_frame"] is None and cable in match.any_detected:
                    rec["detected_frame"], rec["range_detected_m"] = frame, nearest
        return obstacles

    def finish(self) -> ObstacleCounts:
        c = self.counts
        events = self.tracker.durations()
        c.phantom_durations = [d for d, _ in events]
        c.phantom_duration_causes = [k for _, k in events]
        c.first_detections = [{**r, "delay_frames": None if r["detected_frame"] is None else
                               r["detected_frame"] - r["in_view_frame"]} for r in self.cables.values()]
        return c


def counts_from_dict(d: Dict[str, Any]) -> ObstacleCounts:
    """An :class:`ObstacleCounts` back from its JSON form (corpus results)."""
    names = {f.name for f in dataclasses.fields(ObstacleCounts)}
    unknown = set(d) - names
    if unknown:
        raise AscswError(f"stored obstacle counts have unknown fields {sorted(unknown)}; re-run the recording")
    return ObstacleCounts(**d)
