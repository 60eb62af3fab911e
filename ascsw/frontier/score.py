"""Accuracy of an operating point: export it (cached), segment the sequences (cached), re-tune SW on validation.

Exports go to ``$ASCSW_CACHE/frontier/exports/<checkpoint sha>-<size>-<resize>`` (ONNX fp32 + int8, host
profile: the artifacts the host runs, and the graph the device estimate is made from). Raw masks are kept
bit-packed per (export, precision, data) in ``$ASCSW_CACHE/frontier/masks``, so a re-run with another budget,
profile or SW grid costs no inference; beside them, the obstacle ground truth under those masks (what each cable
is on the floor, ascsw.evaluation.ground_truth). SW is chosen on the validation sequences by the profile's
objective (ascsw.evaluation.objective: by the obstacle metrics, the erosion alone a candidate and SW off a choice;
or the surest mIoU gain); the test sequences are scored with that choice and never used to choose.
"""
from __future__ import annotations

import hashlib
import itertools
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ascsw import evaluation as ev
from ascsw.errors import AscswError
from ascsw.frontier.grid import SW_KERNELS, SW_MATCH_DISTANCES, SW_TOLERANCES, SW_WINDOWS, Variant

CALIB_FRAMES = 32


class FirstFrames:
    """The first ``limit`` frames of a labelled sequence (the same prefix every run)."""

    def __init__(self, sequence, limit: Optional[int]):
        self.sequence, self.limit = sequence, limit
        self.root = getattr(sequence, "root", "")

    def __len__(self) -> int:
        n = len(self.sequence)
        return n if self.limit is None else min(n, self.limit)

    def frames(self):
        return itertools.islice(self.sequence.frames(), self.limit)


def load_data(path: str, limit: Optional[int], what: str) -> List[FirstFrames]:
    from ascsw.data.io import load_sequences

    seqs = [FirstFrames(s, limit) for s in load_sequences(path)]
    if not seqs or not sum(len(s) for s in seqs):
        raise AscswError(f"{what} {path}: no labelled frames (rgb/ with mask/ per sequence)")
    return seqs


def data_key(path: str, limit: Optional[int]) -> str:
    return hashlib.sha256(f"{Path(path).resolve()}|{limit}".encode()).hexdigest()[:16]


def export_variant(checkpoint: Path, checkpoint_sha: str, variant: Variant, precisions: Sequence[str],
                   frames_from: Optional[str], quiet: bool, parity_from: Optional[str] = None) -> Path:
    """The variant's host bundle, exported once and reused while checkpoint, size, policy, frames and format agree.
    ``frames_from``: a labelled sequence (of the validation set: the camera's own frames, never the test set)
    for int8 calibration, and ``parity_from`` (one with 16 frames or more) for parity, which then also reports
    the cable IoU the artifact costs."""
    out = export_path(checkpoint_sha, variant, precisions, frames_from, parity_from)
    want = export_precisions(precisions)
    if is_exported(out, precisions):
        return out
    from ascsw.export.build import build
    from ascsw.export.options import ExportOptions

    build(ExportOptions(checkpoint=str(checkpoint), out=str(out), profile="host", formats=["onnx"], precisions=want,
                        input_size=variant.input_size, resize=variant.resize, calib=frames_from, parity_data=parity_from,
                        calib_frames=CALIB_FRAMES,
                        force=True, quiet=quiet, command=f"ascsw-frontier (export {variant.label})"))
    return out


def export_precisions(precisions: Sequence[str]) -> List[str]:
    return sorted({"fp32"} | ({"int8"} if "int8" in precisions else set()))


def export_path(checkpoint_sha: str, variant: Variant, precisions: Sequence[str], frames_from: Optional[str],
                parity_from: Optional[str] = None) -> Path:
    """Where :func:`export_variant` keeps the variant's bundle in this machine's cache."""
    from ascsw.fsutil import cache_root

    key = hashlib.sha256(f"{frames_from and Path(frames_from).resolve()}|{parity_from}".encode()).hexdigest()[:8]
    return cache_root() / "frontier" / "exports" / (f"{checkpoint_sha[:16]}-{variant.key}-"
                                                    f"{'-'.join(export_precisions(precisions))}-{key}")


def is_exported(out: Path, precisions: Sequence[str]) -> bool:
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.contract import FORMAT_VERSION

    try:
        m = Bundle(out).manifest
        return m.format_version == FORMAT_VERSION and sorted(m.precisions()) == export_precisions(precisions)
    except AscswError:
        return False


def host_precision(precision: str) -> str:
    """The artifact that stands for a precision on the host: fp16 runs on GPUs, its masks are the fp32 graph's
    (fp16 parity holds mask agreement >= 99.5%, ascsw.export.parity)."""
    return "fp32" if precision == "fp16" else precision


def _save(path: Path, masks) -> None:
    from ascsw.fsutil import atomic_file

    arrays: Dict[str, np.ndarray] = {}
    for i, seq in enumerate(masks):
        arrays[f"pred{i}"] = np.stack([p for p, _, _ in seq]) if seq else np.zeros((0, 0), np.uint8)
        arrays[f"labelled{i}"] = np.array([g is not None for _, g, _ in seq], bool)
        arrays[f"gt{i}"] = np.stack([g for _, g, _ in seq if g is not None]) if any(
            g is not None for _, g, _ in seq) else np.zeros((0, 0), np.uint8)
        arrays[f"shape{i}"] = np.array([s for _, _, s in seq], np.int64).reshape(-1, 2)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(path, force=True) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, sequences=np.array(len(masks)), **arrays)


def _load(path: Path):
    with np.load(path, allow_pickle=False) as z:
        out = []
        for i in range(int(z["sequences"])):
            gts = iter(z[f"gt{i}"])
            out.append([(p, next(gts) if lab else None, tuple(int(v) for v in shape))
                        for p, lab, shape in zip(z[f"pred{i}"], z[f"labelled{i}"], z[f"shape{i}"])])
    return out


def _save_truth(path: Path, truths, notes) -> None:
    from ascsw.evaluation.ground_truth import pack_truths
    from ascsw.fsutil import atomic_file

    with atomic_file(path, force=True) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, **pack_truths(truths, notes))


def _load_truth(path: Path, sequences):
    from ascsw.evaluation.ground_truth import unpack_truths

    with np.load(path, allow_pickle=False) as z:
        return unpack_truths(z, sequences)


def raw_masks(bundle: Path, precision: str, sequences, key: str, threads: Optional[int], progress=None,
              backend: str = "onnxruntime"):
    """Packed raw masks (and labels) of every frame, from the cache when this export already saw this data."""
    return masks_and_truth(bundle, precision, sequences, key, threads, progress, backend)[0]


def masks_and_truth(bundle: Path, precision: str, sequences, key: str, threads: Optional[int], progress=None,
                    backend: str = "onnxruntime", settings=None):
    """(masks, truths, notes): the packed raw masks and labels of every frame, and with ``settings``
    (ascsw.evaluation.obstacles.ObstacleSettings) the obstacle ground truth under those masks (one entry per
    sequence, None where it has no depth or intrinsics; ascsw.evaluation.ground_truth) and its notes. Both are
    cached per export, precision, backend and data; truth missing beside cached masks (masks cached before truth
    was) is gathered from the data without segmenting again."""
    from ascsw.evaluation.ground_truth import TruthCollector, collect_from_masks
    from ascsw.fsutil import cache_root
    from ascsw.runtime.bundle import Bundle

    sha = Bundle(bundle).manifest_sha256[:16]
    tag = "" if backend == "onnxruntime" else f"-{backend}"
    path = cache_root() / "frontier" / "masks" / f"{sha}-{precision}{tag}-{key}.npz"
    truth_path = None
    if settings is not None:  # the truth's points depend on the voxel leaf and the projector's range only
        tkey = hashlib.sha256(f"{settings.voxel_m}|{list(settings.z_range)}".encode()).hexdigest()[:8]
        truth_path = path.with_name(f"{path.stem}.truth-{tkey}.npz")
    masks = truths = None
    notes: List[str] = []
    if path.is_file():
        try:
            masks = _load(path)
        except (OSError, ValueError, KeyError):
            masks = None  # a damaged cache entry is re-made
    if masks is not None and truth_path is not None and truth_path.is_file():
        try:
            truths, notes = _load_truth(truth_path, sequences)
        except (OSError, ValueError, KeyError, AscswError):
            truths = None
    collector = None if truth_path is None or truths is not None else TruthCollector(settings.voxel_m,
                                                                                      settings.z_range)
    if masks is None:
        masks = ev.raw_masks(ev.BundlePredictor(str(bundle), precision, threads, backend), sequences, progress,
                             observe=collector)
        if not any(g is not None for seq in masks for _, g, _ in seq):
            raise AscswError("the data hold no labelled frame: the frontier needs ground truth (mask/ per sequence)")
        _save(path, masks)
    else:
        if collector is not None:
            collect_from_masks(sequences, masks, collector)
        if progress:
            progress(sum(len(s) for s in sequences))
    if collector is not None:
        truths = collector.finish(len(sequences))
        notes = list(collector.notes)
        _save_truth(truth_path, truths, notes)
    return masks, truths, notes


def _has_truth(truths) -> bool:
    return truths is not None and any(t is not None for t in truths)


# what a frontier row keeps of a set's obstacle scores (the eval report has every one)
OBSTACLE_KEYS = ("near_recall", "near_in_view", "recall_by_band", "in_view_by_band", "voxel_precision", "voxel_recall",
                 "phantom_cells_per_frame", "phantom_obstacles_per_frame", "phantom_frame_rate",
                 "phantom_frame_rate_near", "phantom_events", "phantom_duration_median", "phantom_duration_max",
                 "frame", "instances")


def _scored(masks, truths, sw, objective) -> Dict[str, Any]:
    """IoU and (where there is truth) obstacle scores of one set under ``sw`` (None: off), in one SW pass, with the
    per-sequence counts the recommendation resamples."""
    from ascsw.evaluation.obstacle_scoring import count_with_obstacles, obstacle_scores_of, ratio_counts

    settings = objective.obstacles
    have = _has_truth(truths)
    run = None if sw is None else {**sw, "kernel": tuple(sw["kernel"])}
    ious, obstacles = count_with_obstacles(masks, truths if have else None, run, settings)
    out = {**ev.scores_of(ious, per_sequence=True), "sequence_counts": sequence_counts(ious), "obstacles": None}
    if have:
        out["obstacles"] = obstacle_scores_of(obstacles, settings)
        counts = {m: ratio_counts(obstacles, m, settings) for m in ("near_recall", objective.phantom_metric)}
        out["obstacle_sequence_counts"] = counts if all(v is not None for v in counts.values()) else None
    return out


def tune_and_score(val_masks, test_masks, workers: int, objective=None, val_truths=None,
                   test_truths=None) -> Dict[str, Any]:
    """Accuracy without SW and with the SW setting chosen on validation, on both sets. ``objective``
    (ascsw.evaluation.objective.Objective; None: kind "iou") chooses: "iou" the surest mIoU gain, "robot" by the
    obstacle metrics (which need ``val_truths``; without them the surest mIoU gain, said so), where the erosion
    alone is a candidate and "SW off" is a choice. Where there is truth, both sets' rows also carry their obstacle
    scores and the test SW effect its effect on them."""
    from ascsw.evaluation import sw_sweep
    from ascsw.evaluation.objective import Objective, choose_sw, verdict
    from ascsw.evaluation.obstacle_scoring import obstacle_effect

    objective = objective or Objective(kind="iou")
    settings = objective.obstacles
    robot = objective.kind == "robot" and _has_truth(val_truths)
    val_off = _scored(val_masks, val_truths, None, objective)
    # settings whose vote drops nothing are the erosion alone: its one form (a one-frame window) stands for them
    points = sw_sweep.sweep_points(SW_KERNELS, SW_WINDOWS, SW_TOLERANCES, SW_MATCH_DISTANCES, voting_only=True,
                                   morphology_only=robot and objective.erosion_only)
    rows = ev.sweep(val_masks, points=points, workers=workers, truths=val_truths if robot else None,
                    obstacle_settings=settings)
    choice = choose_sw(rows, val_off, objective if robot else Objective(kind="iou", obstacles=settings))
    sw_choice = {k: choice[k] for k in ("kind", "note", "rule", "eligible", "considered")}
    if objective.kind == "robot" and not robot:
        sw_choice["objective_unavailable"] = ("no obstacle metrics on the validation sequences (no depth and "
                                              "intrinsics): SW chosen by the surest mIoU gain instead")
    sw = choice["sw"]
    test_off = _scored(test_masks, test_truths, None, objective)
    out = {"sw": sw, "sw_kind": choice["kind"], "sw_choice": sw_choice, "objective": objective.kind,
           "validation_off": _brief(val_off), "test_off": _brief(test_off), "sweep_points": len(rows),
           "validation_on": None, "test_on": None, "validation_sw_effect": None, "test_sw_effect": None}
    if sw is None:
        return out
    val_on = _scored(val_masks, val_truths, sw, objective)
    test_on = _scored(test_masks, test_truths, sw, objective)
    effect = ev.sw_effect_with_morphology(test_masks, test_off, test_on, {**sw, "kernel": tuple(sw["kernel"])})
    if test_off["obstacles"] is not None:
        effect["obstacles"] = obstacle_effect(test_off["obstacles"], test_on["obstacles"])
        if objective.kind == "robot":  # reported, never used to choose
            v = verdict(test_off["obstacles"], test_on["obstacles"], objective)
            effect["meets_objective"] = {"eligible": v["eligible"], "reasons": v["reasons"]}
    out.update(validation_on=_brief(val_on), test_on=_brief(test_on), validation_sw_effect=ev.sw_effect(val_off, val_on),
               test_sw_effect=effect)
    return out


def sequence_counts(counts) -> List[List[int]]:
    return [[c.inter, c.union] for c in counts]


def _brief(s: Dict[str, Any]) -> Dict[str, Any]:
    out = {k: s[k] for k in ("cable_iou", "miou", "mean_frame_cable_iou", "frames", "sequence_counts",
                             "obstacle_sequence_counts") if k in s}
    if "per_sequence" in s:
        out["per_sequence"] = s["per_sequence"]
    o = s.get("obstacles")
    out["obstacles"] = None if o is None else {k: o.get(k) for k in OBSTACLE_KEYS}
    if o is not None:
        out["obstacles"]["cables"] = {k: v for k, v in (o.get("cables") or {}).items() if k != "per_cable"}
    return out


def describe_data(path: str, sequences, limit: Optional[int]) -> Dict[str, Any]:
    info = {"path": str(path), "sequences": len(sequences), "frames": sum(len(s) for s in sequences),
            "frames_per_sequence": limit}
    ds = Path(path) / "dataset.json"
    if ds.is_file():
        from ascsw.errors import AscswError
        from ascsw.runtime.documents import read_json

        try:
            meta = read_json(ds)
            info.update(seed=meta.get("seed"), generator="ascsw-data oblique")
        except (AscswError, AttributeError):  # a damaged or foreign dataset.json only loses this provenance
            pass
    return info
