"""Accuracy of an operating point: export it (cached), segment the sequences (cached), re-tune SW on validation.

Exports go to ``$ASCSW_CACHE/frontier/exports/<checkpoint sha>-<size>-<resize>`` (ONNX fp32 + int8, host
profile: the artifacts the host runs, and the graph the device estimate is made from). Raw masks are kept
bit-packed per (export, precision, data) in ``$ASCSW_CACHE/frontier/masks``, so a re-run with another budget,
profile or SW grid costs no inference. SW is chosen on the validation sequences by the surest-gain rule
(ascsw.evaluation.most_consistent); the test sequences are scored with that choice and never used to choose.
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


def raw_masks(bundle: Path, precision: str, sequences, key: str, threads: Optional[int], progress=None,
              backend: str = "onnxruntime"):
    """Packed raw masks (and labels) of every frame, from the cache when this export already saw this data."""
    from ascsw.fsutil import cache_root
    from ascsw.runtime.bundle import Bundle

    sha = Bundle(bundle).manifest_sha256[:16]
    tag = "" if backend == "onnxruntime" else f"-{backend}"
    path = cache_root() / "frontier" / "masks" / f"{sha}-{precision}{tag}-{key}.npz"
    if path.is_file():
        try:
            masks = _load(path)
            if progress:
                progress(sum(len(s) for s in sequences))
            return masks
        except (OSError, ValueError, KeyError):
            pass  # a damaged cache entry is re-made
    masks = ev.raw_masks(ev.BundlePredictor(str(bundle), precision, threads, backend), sequences, progress)
    if not any(g is not None for seq in masks for _, g, _ in seq):
        raise AscswError("the data hold no labelled frame: the frontier needs ground truth (mask/ per sequence)")
    _save(path, masks)
    return masks


def tune_and_score(val_masks, test_masks, workers: int) -> Dict[str, Any]:
    """Accuracy without SW and with the SW setting chosen on validation (surest gain), on both sets."""
    val_counts = ev.count(val_masks, None)
    val_off = ev.scores_of(val_counts, per_sequence=True)
    rows = ev.sweep(val_masks, kernels=SW_KERNELS, windows=SW_WINDOWS, tolerances=SW_TOLERANCES,
                    match_distances=SW_MATCH_DISTANCES, workers=workers)
    chosen = ev.most_consistent(rows, val_off)
    val_effect = ev.sw_effect(val_off, chosen)
    sw = {"kernel": tuple(chosen["kernel"]), "window": chosen["window"], "tolerance": chosen["tolerance"],
          "match_distance": chosen["match_distance"]}
    # per validation sequence (cable intersection, union): the recommendation resamples sequences for its noise
    val_off["sequence_counts"] = sequence_counts(val_counts)
    chosen = {**chosen, "sequence_counts": sequence_counts(ev.count(val_masks, sw))}
    test_off = ev.score(test_masks, None, per_sequence=True)
    test_on = ev.score(test_masks, sw, per_sequence=True)
    effect = ev.sw_effect_with_morphology(test_masks, test_off, test_on, sw)
    return {"sw": {**sw, "kernel": list(sw["kernel"])}, "validation_off": _brief(val_off), "validation_on": _brief(chosen),
            "validation_sw_effect": val_effect, "test_off": _brief(test_off), "test_on": _brief(test_on),
            "test_sw_effect": effect, "sweep_points": len(rows)}


def sequence_counts(counts) -> List[List[int]]:
    return [[c.inter, c.union] for c in counts]


def _brief(s: Dict[str, Any]) -> Dict[str, Any]:
    out = {k: s[k] for k in ("cable_iou", "miou", "mean_frame_cable_iou", "frames", "sequence_counts") if k in s}
    if "per_sequence" in s:
        out["per_sequence"] = s["per_sequence"]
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
