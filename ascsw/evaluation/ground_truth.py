"""Ground truth in the robot's terms: where each labelled cable lies on the floor, frame by frame.

A sequence with depth and intrinsics gets, per frame, the projector the robot would run (ascsw.runtime's
DepthProjector: the same z range and voxel leaf) in the best frame its sequence.json allows:

- ``world``: per-frame camera poses (``frames[i].pose.position`` and ``.rotation``, optical -> world, floor at
  z = 0, as ascsw-data writes them). Points are in the robot's base frame (origin on the floor under the camera,
  x forward along the camera's heading, z up), and the base's pose on the floor is known, so phantoms can be
  followed in a world-fixed grid, as a costmap keeps them.
- ``base``: a fixed camera height and pitch (``camera_height_m``, ``pitch_deg``) or a 4x4 ``extrinsic``
  (optical -> base): base-frame points, no pose, so persistence is measured in the base frame (a phantom the
  robot drives past moves in that frame and its persistence is underestimated).
- ``camera``: neither: the optical frame; distances are 3-D and persistence is measured in the camera frame. A
  labelled bag with an aligned depth topic and a camera_info is measured so (its intrinsics from the camera_info).

Each cable's ground truth is the projection of its pixels (its instance id in ``instance/``; without instance
images, each 8-connected component of the frame's label mask, whose ids do not last from frame to frame) with
the frame's own depth, voxelised like the detections, so truth and detection share every geometric error
except the mask's. The depth, not the renderer's exact geometry, is used because a user's recordings have no
other truth.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import cv2
import numpy as np

from ascsw.errors import AscswError

FRAME_KINDS = ("world", "base", "camera")
DISTRACTOR_CAUSES = {255: "door_threshold", 254: "baseboard"}  # ascsw.data.oblique; 1..253: flickering shadows


@dataclasses.dataclass
class Geometry:
    """How one sequence's depth becomes points: intrinsics, depth scale, and per frame the optical -> base
    extrinsic (None in the camera frame) and the base's planar pose in the world (x, y, yaw; None without)."""

    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float
    kind: str  # one of FRAME_KINDS
    extrinsics: Dict[int, np.ndarray]  # frame index -> 4x4; empty in the camera frame
    static_extrinsic: Optional[np.ndarray] = None
    poses: Dict[int, Tuple[float, float, float]] = dataclasses.field(default_factory=dict)
    image_size: Optional[Tuple[int, int]] = None

    @property
    def planar(self) -> bool:
        """Distances on the floor (x, y of the base frame), else 3-D in the optical frame."""
        return self.kind != "camera"

    def extrinsic(self, index: int) -> Optional[np.ndarray]:
        return self.extrinsics.get(index, self.static_extrinsic)

    def projector(self, index: int, voxel_m: float, z_range: Tuple[float, float]):
        from ascsw.runtime.projector import DepthProjector

        return DepthProjector(self.fx, self.fy, self.cx, self.cy, depth_scale=self.depth_scale, z_range=z_range,
                              voxel_size=voxel_m, extrinsic=self.extrinsic(index), image_size=self.image_size)


def _matrix(value: Any, shape: Tuple[int, ...], what: str) -> np.ndarray:
    try:
        m = np.asarray(value, np.float64)
    except (TypeError, ValueError):
        raise AscswError(f"{what} must be numbers, got {value!r}") from None
    if m.shape != shape or not np.isfinite(m).all():
        raise AscswError(f"{what} must be {'x'.join(map(str, shape))} finite numbers, got shape {m.shape}")
    return m


def base_pose(position: np.ndarray, rotation: np.ndarray) -> Tuple[np.ndarray, Tuple[float, float, float]]:
    """The camera's optical -> base extrinsic and the base's planar pose (x, y, yaw) in the world, from the
    camera's world pose (floor at z = 0): the base sits on the floor under the camera, its x axis along the
    camera's heading (the optical axis projected on the floor)."""
    forward = rotation[:, 2]
    yaw = math.atan2(forward[1], forward[0])
    c, s = math.cos(yaw), math.sin(yaw)
    world_from_base = np.array([[c, -s, 0, position[0]], [s, c, 0, position[1]], [0, 0, 1, 0], [0, 0, 0, 1.0]])
    world_from_camera = np.eye(4)
    world_from_camera[:3, :3], world_from_camera[:3, 3] = rotation, position
    return np.linalg.inv(world_from_base) @ world_from_camera, (float(position[0]), float(position[1]), yaw)


def geometry_of(sequence) -> Tuple[Optional[Geometry], Optional[str]]:
    """The sequence's geometry, or None and why obstacle metrics cannot be computed for it."""
    from ascsw.runtime.geometry import extrinsic_from_height_pitch

    seq = getattr(sequence, "sequence", sequence)  # the frontier's first-frames view of a sequence
    root = getattr(seq, "root", "")
    info = getattr(seq, "info", None) or {}
    if info.get("kind") == "bag":
        return _bag_geometry(seq, info)
    if not hasattr(seq, "pairs"):
        return None, f"{root}: not a labelled sequence folder or bag: no depth to project"
    if not (seq.root / "depth").is_dir():
        return None, f"{root}: no depth/ folder"
    k = info.get("intrinsics")
    if not k:
        return None, f"{root}: no intrinsics in sequence.json"
    size = None
    if all(isinstance(k.get(n), int) and not isinstance(k.get(n), bool) and k[n] > 0 for n in ("width", "height")):
        size = (int(k["height"]), int(k["width"]))
    scale = info.get("depth_scale", 0.001)
    if not isinstance(scale, (int, float)) or isinstance(scale, bool) or not math.isfinite(scale) or scale <= 0:
        raise AscswError(f"{root}/sequence.json: depth_scale must be a positive number, got {scale!r}")
    common = dict(fx=float(k["fx"]), fy=float(k["fy"]), cx=float(k["cx"]), cy=float(k["cy"]),
                  depth_scale=float(scale), image_size=size)
    records = info.get("frames") if isinstance(info.get("frames"), list) else []
    by_file = {r.get("file"): r for r in records if isinstance(r, dict)}
    extrinsics, poses = {}, {}
    for i, (img, _) in enumerate(seq.pairs):
        pose = (by_file.get(img.name) or {}).get("pose")
        if isinstance(pose, dict) and "position" in pose and "rotation" in pose:
            what = f"{root}/sequence.json: frame {img.name} pose"
            extrinsics[i], poses[i] = base_pose(_matrix(pose["position"], (3,), what + " position"),
                                                _matrix(pose["rotation"], (3, 3), what + " rotation"))
    if extrinsics and len(extrinsics) == len(seq.pairs):
        return Geometry(kind="world", extrinsics=extrinsics, poses=poses, **common), None
    if "extrinsic" in info:
        static = _matrix(info["extrinsic"], (4, 4), f"{root}/sequence.json: extrinsic")
        return Geometry(kind="base", extrinsics={}, static_extrinsic=static, **common), None
    h, p = info.get("camera_height_m"), info.get("pitch_deg")
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in (h, p)):
        return Geometry(kind="base", extrinsics={}, static_extrinsic=extrinsic_from_height_pitch(h, p), **common), None
    return Geometry(kind="camera", extrinsics={}, **common), None


def _bag_geometry(bag, info: Dict[str, Any]) -> Tuple[Optional[Geometry], Optional[str]]:
    """A labelled bag's geometry: its camera_info's intrinsics, depth in millimetres (uint16) or metres (float32),
    points in the camera's optical frame (a bag carries no camera height or pitch that ascsw reads)."""
    if not info.get("depth_topic"):
        return None, f"{bag.root}: the bag has no depth (no aligned depth topic found by RealSense naming)"
    k = bag.intrinsics() if hasattr(bag, "intrinsics") else None
    if not k:
        return None, f"{bag.root}: the bag has depth but no camera_info (no intrinsics)"
    size = (k["height"], k["width"]) if "height" in k and "width" in k else None
    return Geometry(fx=k["fx"], fy=k["fy"], cx=k["cx"], cy=k["cy"], depth_scale=0.001, kind="camera", extrinsics={},
                    image_size=size), None


def instance_masks(ids: Optional[np.ndarray], label: np.ndarray) -> Tuple[Dict[int, np.ndarray], bool]:
    """{instance id: bool mask} of one frame, and whether the ids are the sequence's own (stable over frames):
    from its instance image where there is one (only pixels the label marks), else the label's 8-connected
    components."""
    label = label > 0
    if ids is not None:
        if ids.shape != label.shape:
            raise AscswError(f"an instance image is {ids.shape[1]}x{ids.shape[0]} but its label "
                             f"{label.shape[1]}x{label.shape[0]}; they must match pixel for pixel")
        ids = np.where(label, ids, 0)
        return {int(v): ids == v for v in np.unique(ids) if v != 0}, True
    n, comp = cv2.connectedComponents(label.astype(np.uint8), connectivity=8)
    return {int(v): comp == v for v in range(1, n)}, False


def distractor_masks(ids: Optional[np.ndarray]) -> Dict[str, np.ndarray]:
    """{cause: bool mask} of a synthetic frame's visible distractors (flickering shadows grouped)."""
    if ids is None:
        return {}
    out = {cause: ids == v for v, cause in DISTRACTOR_CAUSES.items() if (ids == v).any()}
    shadows = (ids > 0) & (ids < min(DISTRACTOR_CAUSES))
    if shadows.any():
        out["flickering_shadow"] = shadows
    return out


@dataclasses.dataclass
class FrameTruth:
    """What one labelled frame needs for obstacle scoring under any SW setting: each cable's true points,
    the visible distractors' points (synthetic data), and the depth under the pixels SW can keep."""

    cables: Dict[int, np.ndarray]  # instance id -> (M, 3) float32 true voxels
    distractors: Dict[str, np.ndarray]  # cause -> (K, 3) points
    depth: np.ndarray  # depth values at the support pixels, in row-major order
    support: Optional[np.ndarray] = None  # packed support mask when it is not the frame's raw mask
    components: bool = False  # the cables are the label's connected components (no instance image)


@dataclasses.dataclass
class SequenceTruth:
    geometry: Geometry
    name: str
    shape: Tuple[int, int]
    depth_dtype: Any
    stable_ids: bool
    fps: Optional[float]
    frames: Dict[int, FrameTruth] = dataclasses.field(default_factory=dict)
    missing_depth: int = 0  # labelled frames without a depth image (not scored for obstacles)


class TruthCollector:
    """The observer :func:`ascsw.evaluation.predictors.raw_masks` calls with every frame it segments: keeps each
    labelled frame's :class:`FrameTruth` (or, for a sequence without depth or intrinsics, one note)."""

    def __init__(self, voxel_m: float = 0.02, z_range: Tuple[float, float] = (0.1, 10.0),
                 support_kernel: Optional[Tuple[int, int]] = None):
        self.voxel_m, self.z_range, self.support_kernel = voxel_m, z_range, support_kernel
        self.truths: List[Optional[SequenceTruth]] = []
        self.notes: List[str] = []
        self._started: Dict[int, bool] = {}

    def _start(self, index: int, sequence) -> None:
        while len(self.truths) <= index:
            self.truths.append(None)
        self._started[index] = True
        geometry, why = geometry_of(sequence)
        if geometry is None:
            self.notes.append(why)
            return
        seq = getattr(sequence, "sequence", sequence)
        info = getattr(seq, "info", {}) or {}
        fps = info.get("fps") if isinstance(info.get("fps"), (int, float)) else None
        self.truths[index] = SequenceTruth(geometry=geometry, name=str(getattr(seq, "root", index)), shape=(0, 0),
                                           depth_dtype=None, stable_ids=bool(getattr(seq, "has_instances", False)),
                                           fps=fps)

    def __call__(self, seq_index: int, sequence, frame_index: int, frame, raw: np.ndarray) -> None:
        if seq_index not in self._started:
            self._start(seq_index, sequence)
        truth = self.truths[seq_index]
        if truth is None or frame.label is None:
            return
        if frame.depth is None:
            truth.missing_depth += 1
            return
        seq = getattr(sequence, "sequence", sequence)
        try:
            projector = truth.geometry.projector(frame_index, self.voxel_m, self.z_range)
            problem = projector.geometry_error(frame.depth.shape, raw.shape)
            if problem is None and frame.depth.shape != raw.shape:
                problem = f"depth {frame.depth.shape[1]}x{frame.depth.shape[0]} is not aligned to the colour image"
            if problem is not None:
                raise AscswError(problem)
            ids = seq.instances(frame_index) if hasattr(seq, "instances") else None
            cables, stable = instance_masks(ids, frame.label)
            points = {k: projector.project(m, frame.depth) for k, m in cables.items()}
            distractors = {c: projector.project(m, frame.depth) for c, m in
                           distractor_masks(seq.distractors(frame_index) if hasattr(seq, "distractors") else None).items()}
        except AscswError as exc:
            self.notes.append(f"{truth.name}: frame {frame_index}: {exc}; obstacle metrics skipped for this sequence")
            self.truths[seq_index] = None
            return
        support, packed = raw, None
        if self.support_kernel is not None:
            support = cv2.dilate(raw.astype(np.uint8), np.ones(self.support_kernel, np.uint8)) > 0
            packed = np.packbits(support)
        truth.shape, truth.depth_dtype = raw.shape, frame.depth.dtype
        truth.stable_ids = truth.stable_ids and stable
        truth.frames[frame_index] = FrameTruth(cables={k: p for k, p in points.items() if len(p)},
                                               distractors={c: p for c, p in distractors.items() if len(p)},
                                               depth=frame.depth.ravel()[np.flatnonzero(support)].copy(),
                                               support=packed, components=not stable)

    def finish(self, count: int) -> List[Optional[SequenceTruth]]:
        """One entry per sequence (None where obstacle metrics are skipped), with the notes completed."""
        while len(self.truths) < count:
            self.truths.append(None)
        for t in self.truths:
            if t is not None and t.missing_depth:
                self.notes.append(f"{t.name}: {t.missing_depth} labelled frames have no depth image and are not "
                                  "scored for obstacles")
        components = [t.name for t in self.truths if t is not None and any(f.components for f in t.frames.values())]
        if components:
            self.notes.append(f"{len(components)} sequence(s) have no instance images: each frame's cables are the "
                              "8-connected components of its label mask (ids do not last from frame to frame, so no "
                              "time to first detection): " + ", ".join(Path(n).name for n in components[:5]))
        return self.truths


def pack_truths(truths: List[Optional[SequenceTruth]], notes: List[str]) -> Dict[str, np.ndarray]:
    """Collected truth as plain arrays (no pickle), for a cache kept beside raw masks (ascsw-frontier's). Each
    sequence's frames concatenated: cable points with (frame, cable id, count) rows, distractor points with (frame,
    cause, count), the depth under the support with (frame, count, components, support bytes). The geometry is not
    kept: :func:`unpack_truths` reads it again from the sequences (their sequence.json), which costs nothing."""
    import json

    meta: Dict[str, Any] = {"notes": list(notes), "sequences": []}
    out: Dict[str, np.ndarray] = {}
    for s, t in enumerate(truths):
        if t is None:
            meta["sequences"].append(None)
            continue
        causes = sorted({c for f in t.frames.values() for c in f.distractors})
        rows: Dict[str, List[List[int]]] = {"cables": [], "distractors": [], "frames": []}
        parts: Dict[str, List[np.ndarray]] = {"cables": [], "distractors": [], "depth": [], "support": []}
        for i in sorted(t.frames):
            f = t.frames[i]
            for cable, pts in sorted(f.cables.items()):
                rows["cables"].append([i, cable, len(pts)])
                parts["cables"].append(np.asarray(pts, np.float32).reshape(-1, 3))
            for cause, pts in sorted(f.distractors.items()):
                rows["distractors"].append([i, causes.index(cause), len(pts)])
                parts["distractors"].append(np.asarray(pts, np.float32).reshape(-1, 3))
            support = np.zeros(0, np.uint8) if f.support is None else np.asarray(f.support, np.uint8)
            rows["frames"].append([i, len(f.depth), int(f.components), len(support) if f.support is not None else -1])
            parts["depth"].append(np.asarray(f.depth))
            parts["support"].append(support)
        for name in ("cables", "distractors"):
            out[f"{name}_rows{s}"] = np.array(rows[name], np.int64).reshape(-1, 3)
            out[f"{name}{s}"] = np.concatenate(parts[name]) if parts[name] else np.zeros((0, 3), np.float32)
        out[f"frame_rows{s}"] = np.array(rows["frames"], np.int64).reshape(-1, 4)
        dtype = np.dtype(t.depth_dtype) if t.depth_dtype is not None else np.dtype(np.uint16)
        out[f"depth{s}"] = np.concatenate(parts["depth"]).astype(dtype) if parts["depth"] else np.zeros(0, dtype)
        out[f"support{s}"] = np.concatenate(parts["support"]) if parts["support"] else np.zeros(0, np.uint8)
        meta["sequences"].append({"name": t.name, "shape": list(t.shape), "depth_dtype": dtype.str,
                                  "stable_ids": t.stable_ids, "fps": t.fps, "missing_depth": t.missing_depth,
                                  "causes": causes})
    out["meta"] = np.array(json.dumps(meta))
    return out


def unpack_truths(arrays: Any, sequences: List[Any]) -> Tuple[List[Optional[SequenceTruth]], List[str]]:
    """:func:`pack_truths` back, with each sequence's geometry read again; ValueError when the arrays do not fit
    the sequences (a stale cache entry)."""
    import json

    meta = json.loads(str(arrays["meta"]))
    if len(meta["sequences"]) != len(sequences):
        raise ValueError("cached truth is for another number of sequences")
    truths: List[Optional[SequenceTruth]] = []
    for s, (m, seq) in enumerate(zip(meta["sequences"], sequences)):
        if m is None:
            truths.append(None)
            continue
        geometry, why = geometry_of(seq)
        if geometry is None:
            raise ValueError(f"cached truth for a sequence without geometry now: {why}")
        t = SequenceTruth(geometry=geometry, name=m["name"], shape=tuple(m["shape"]), depth_dtype=np.dtype(m["depth_dtype"]),
                          stable_ids=bool(m["stable_ids"]), fps=m["fps"], missing_depth=int(m["missing_depth"]))
        split: Dict[str, Dict[int, Dict[Any, np.ndarray]]] = {"cables": {}, "distractors": {}}
        for name in split:
            pts, at = arrays[f"{name}{s}"], 0
            for i, key, n in arrays[f"{name}_rows{s}"].tolist():
                key = key if name == "cables" else m["causes"][key]
                split[name].setdefault(i, {})[key] = pts[at:at + n]
                at += n
        depth, support, d_at, s_at = arrays[f"depth{s}"], arrays[f"support{s}"], 0, 0
        for i, n, components, nbytes in arrays[f"frame_rows{s}"].tolist():
            packed = None
            if nbytes >= 0:
                packed, s_at = support[s_at:s_at + nbytes], s_at + nbytes
            t.frames[i] = FrameTruth(cables=split["cables"].get(i, {}), distractors=split["distractors"].get(i, {}),
                                     depth=depth[d_at:d_at + n], support=packed, components=bool(components))
            d_at += n
        truths.append(t)
    return truths, list(meta["notes"])


def collect_from_masks(sequences: List[Any], masks, collector: "TruthCollector", progress=None) -> None:
    """Feed ``collector`` every labelled frame of ``sequences`` with its raw mask from ``masks`` (packed, as
    ascsw.evaluation.predictors.raw_masks keeps them), without segmenting again: the truth for masks computed
    earlier. Sequences without the geometry for obstacles get their note without their frames being read."""
    from ascsw.evaluation.scoring import unpack

    for s, (seq, packed) in enumerate(zip(sequences, masks)):
        if geometry_of(seq)[0] is None:
            collector._start(s, seq)
            if progress:
                progress(len(packed))
            continue
        for i, (frame, (pred, _, shape)) in enumerate(zip(seq.frames(), packed)):
            collector(s, seq, i, frame, unpack(pred, shape) if shape is not None else pred)
            if progress:
                progress(1)
