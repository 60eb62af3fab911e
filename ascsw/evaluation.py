"""Evaluation with and without SW on labelled sequences in temporal order (what `ascsw-eval` does).

Scores are confusion counts summed over all frames (dataset-level IoU), for the cable class and the 2-class
mean (cable, background); the mean of per-frame cable IoU is reported too, because it is most likely what
the paper's "Mean IoU" is: Table I lists values below 0.5 (0.0281 for Grounded-FastSAM), which a 2-class
mIoU on thin cables cannot reach, since the background class alone scores near 1 and contributes half.
Raw masks are computed once per model and kept bit-packed, so the SW sweep re-runs only the filter.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.filter import SlidingWindowFilter

SWEEP_KERNELS = ((1, 1), (1, 2), (2, 1), (2, 2))
SWEEP_WINDOWS = (5, 15, 25, 35, 45, 55, 65)
SWEEP_TOLERANCES = (2, 5, 10, 20)


def iou(pred: np.ndarray, gt: np.ndarray) -> float:
    """IoU of two boolean masks (or stacks of them); 1 when both are empty."""
    union = np.logical_or(pred, gt).sum()
    return float(np.logical_and(pred, gt).sum() / union) if union else 1.0


@dataclasses.dataclass
class Counts:
    inter: int = 0
    union: int = 0
    bg_inter: int = 0
    bg_union: int = 0
    frame_ious: List[float] = dataclasses.field(default_factory=list)

    def add(self, pred: np.ndarray, gt: np.ndarray) -> None:
        i = int(np.count_nonzero(pred & gt))
        u = int(np.count_nonzero(pred | gt))
        self.inter += i
        self.union += u
        n = pred.size
        self.bg_inter += n - u  # background: neither predicted nor labelled
        self.bg_union += n - i
        self.frame_ious.append(i / u if u else 1.0)

    @classmethod
    def pooled(cls, parts: Sequence["Counts"]) -> "Counts":
        """The counts of all parts' frames together (each frame is counted once, in its part)."""
        out = cls()
        for c in parts:
            out.inter, out.union = out.inter + c.inter, out.union + c.union
            out.bg_inter, out.bg_union = out.bg_inter + c.bg_inter, out.bg_union + c.bg_union
            out.frame_ious.extend(c.frame_ious)
        return out

    def scores(self) -> Dict[str, float]:
        cable = self.inter / self.union if self.union else 1.0
        bg = self.bg_inter / self.bg_union if self.bg_union else 1.0
        return {"cable_iou": cable, "miou": (cable + bg) / 2, "background_iou": bg,
                "mean_frame_cable_iou": float(np.mean(self.frame_ious)) if self.frame_ious else 1.0,
                "frames": len(self.frame_ious)}


class BundlePredictor:
    """An exported ONNX artifact through the torch-free runtime."""

    def __init__(self, bundle: str, precision: str = "auto", threads: Optional[int] = None, backend: str = "auto",
                 expect_sha256: Optional[str] = None):
        from ascsw.runtime.pipeline import Pipeline

        # SW runs here per setting over the stored raw masks (the sweep re-runs it hundreds of times), so the
        # pipeline is built without it
        self.seg = Pipeline.from_bundle(bundle, precision=precision, threads=threads, backend=backend, sw=False,
                                        expect_sha256=expect_sha256).segmenter
        meta = self.seg.metadata
        self.sw = meta.sw
        self.name = meta.architecture
        self.label = f"{self.name} ({self.seg.model_file}, {self.seg.precision}, {self.seg.backend})"
        self.training_view = "manipulator (synthetic top-down)" if meta.source_checkpoint.get("name") in (
            "ascnet", "deeplabv3plus_mobilenetv2") else "unknown"

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return self.seg.segment(rgb) > 0


class CheckpointPredictor:
    """A PyTorch checkpoint with its own (reference) preprocessing; needs torch."""

    def __init__(self, path: str):
        from ascsw import checkpoint

        from ascsw.runtime.contract import SWSettings

        self.model = checkpoint.load(path)
        self.name = self.model.config.architecture
        sw = self.model.config.sw
        self.sw = None if sw is None else SWSettings.from_dict(sw, f"{path}: sw")
        self.label = f"{self.name} (PyTorch, {path})"
        prov = self.model.metadata.get("provenance", {})
        view = prov.get("data_info", {}).get("view")
        self.training_view = f"{view} ({prov.get('data_info', {}).get('kind', '')})" if view else "unknown"

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        import torch

        from ascsw.export.reference import reference_preprocess
        from ascsw.runtime.preprocess import Preprocessor, cable_score, score_threshold

        with torch.no_grad():
            logits = self.model(torch.from_numpy(reference_preprocess(rgb, self.model.config))).numpy()
        cfg = self.model.config
        post = Preprocessor(cfg.input_size, cfg.mean, cfg.std, cfg.colour_order, cfg.resize)
        return post.mask(cable_score(logits, cfg.cable_channel), rgb.shape[:2], score_threshold(cfg.threshold)) > 0


def raw_masks(predictor, sequences, progress=None) -> List[List[Tuple[np.ndarray, np.ndarray, tuple]]]:
    """Per sequence, per frame: (packed raw mask, packed ground truth or None when unlabelled, shape)."""
    out = []
    for seq in sequences:
        frames = []
        for i, (rgb, gt, _) in enumerate(seq.frames()):
            pred = predictor(rgb)
            if gt is not None and gt.shape != pred.shape:
                # packed masks carry one shape: a label of another size would be scored against the wrong pixels
                raise AscswError(f"{seq.root}: the label of frame {i} is {gt.shape[1]}x{gt.shape[0]}, its image "
                                 f"{pred.shape[1]}x{pred.shape[0]}; labels must match their images pixel for pixel")
            frames.append((np.packbits(pred), None if gt is None else np.packbits(gt), pred.shape))
            if progress:
                progress(1)
        out.append(frames)
    return out


def unpack(packed: np.ndarray, shape) -> np.ndarray:
    return np.unpackbits(packed, count=shape[0] * shape[1]).reshape(shape).astype(bool)


def count(masks, sw: Optional[Dict[str, Any]]) -> List[Counts]:
    """Confusion counts per sequence, SW run in temporal order when ``sw`` is given. Frames are (packed mask,
    packed label or None, shape), or already unpacked with shape None."""
    sequences = []
    for seq in masks:
        filt = SlidingWindowFilter(**sw) if sw is not None else None
        own = Counts()
        for pred, gt, shape in seq:
            if shape is not None:
                pred, gt = unpack(pred, shape), None if gt is None else unpack(gt, shape)
            if filt is not None:
                pred = filt.update(pred)
            if gt is not None:  # unlabelled: filtered, so SW keeps its history, but not scored
                own.add(pred, gt)
        sequences.append(own)
    return sequences


def scores_of(sequences: Sequence[Counts], per_sequence: bool = False) -> Dict[str, Any]:
    """Pooled scores of per-sequence counts (and each sequence's own, with ``per_sequence``)."""
    out: Dict[str, Any] = Counts.pooled(sequences).scores()
    if per_sequence:
        out["per_sequence"] = [_sequence_row(c.scores()) for c in sequences]
    return out


def score(masks, sw: Optional[Dict[str, Any]], per_sequence: bool = False) -> Dict[str, Any]:
    """Dataset-level scores; with ``per_sequence`` also each sequence's 2-class mIoU and cable IoU, because
    whether SW helps varies from sequence to sequence and a handful of them decide a pooled figure."""
    return scores_of(count(masks, sw), per_sequence)


def _sequence_row(scores: Dict[str, float]) -> Dict[str, float]:
    return {"miou": scores["miou"], "cable_iou": scores["cable_iou"], "frames": scores["frames"]}


def sw_effect(without: Dict[str, Any], with_sw: Dict[str, Any], resamples: int = 2000, seed: int = 0) -> Dict[str, Any]:
    """How SW changes the 2-class mIoU: pooled difference, on how many sequences it helps, and a 95% interval
    from resampling whole sequences (frames within a sequence are not independent, sequences are)."""
    # a sequence without a single labelled frame says nothing about SW
    scored = [i for i, s in enumerate(without["per_sequence"]) if s.get("frames", 1)]
    a = np.array([without["per_sequence"][i]["miou"] for i in scored])
    b = np.array([with_sw["per_sequence"][i]["miou"] for i in scored])
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(a), (resamples, len(a)))
    means = (b[picks] - a[picks]).mean(axis=1)
    return {"delta_miou": with_sw["miou"] - without["miou"], "mean_sequence_delta": float((b - a).mean()),
            "sequences_improved": int((b > a).sum()), "sequences": int(len(a)),
            "interval_95": [float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))]}


def sw_effect_with_morphology(masks, without: Dict[str, Any], with_sw: Dict[str, Any],
                              sw: Dict[str, Any]) -> Dict[str, Any]:
    """:func:`sw_effect`, plus how much of the change the morphology alone makes (the same kernel with a one-frame
    window: no vote), so a gain that is only the erosion is not credited to the temporal filter."""
    morphology_only = score(masks, {**sw, "window": 1, "tolerance": 0})
    return {**sw_effect(without, with_sw), "morphology_only_delta_miou": morphology_only["miou"] - without["miou"]}


def most_consistent(sweep_rows: List[Dict[str, Any]], without: Dict[str, Any]) -> Dict[str, Any]:
    """The sweep point whose gain over ``without`` is surest across sequences: the highest lower end of the 95%
    interval of the mean per-sequence change; ties by pooled mIoU, then the shorter window (less lag).
    The pooled maximum can be carried by a few sequences gaining a lot while most lose (it was, on the bundled
    checkpoints' first tuning: chosen among 448, it helped 5 of 12 validation sequences and lost on the test).
    Settings whose vote can never drop a component (tolerance >= window - 1: every count is >= 1 >= n - K) are
    the morphology alone, not SW, and are not chosen."""
    def key(row):
        return (sw_effect(without, row)["interval_95"][0], row["miou"], -row["window"])

    voting = [r for r in sweep_rows if votes(r)]
    if not voting:
        raise AscswError("no sweep point has a tolerance below its window - 1: none of them filters over time")
    return max(voting, key=key)


def votes(sw: Dict[str, Any]) -> bool:
    """Whether the temporal vote can drop anything at these settings (else SW is its morphology alone)."""
    return sw["tolerance"] < sw["window"] - 1


SWEEP_UNPACKED_BYTES = 2 * 1024 ** 3  # per sweep process; longer recordings stay packed and unpack per use
_SWEEP_MASKS: List[List[tuple]] = []


def _unpack_for_sweep(masks) -> None:
    # each sweep process unpacks once where that fits: the sweep re-runs the filter hundreds of times over the
    # same frames, and unpacking is a good part of each run
    size = sum(2 * shape[0] * shape[1] for seq in masks for _, _, shape in seq)
    if size > SWEEP_UNPACKED_BYTES:
        _SWEEP_MASKS[:] = masks
    else:
        _SWEEP_MASKS[:] = [[(unpack(p, shape), None if g is None else unpack(g, shape), None) for p, g, shape in seq]
                           for seq in masks]


def _sweep_point(sw: Dict[str, Any]) -> Dict[str, Any]:
    # per sequence too, so that a setting can be chosen for helping most sequences, not a few by a lot
    return score(_SWEEP_MASKS, sw, per_sequence=True)


SWEEP_CHUNKS_PER_CPU = 2  # on Ray: enough chunks to even out hosts of different speed, few enough to unpack rarely


def _sweep_chunk(chunk: Tuple[int, List[Dict[str, Any]]], masks) -> List[Dict[str, Any]]:
    """One Ray task: a run of consecutive sweep points over the masks (unpacked once for the chunk)."""
    _unpack_for_sweep(masks)
    try:
        return [_sweep_point(sw) for sw in chunk[1]]
    finally:
        _SWEEP_MASKS.clear()


def _sweep_on_ray(address: str, masks, points: List[Dict[str, Any]], progress,
                  execution: Optional[Dict[str, Any]]) -> List[Dict[str, Any]]:
    from ascsw.cluster import Cluster

    with Cluster(address) as cluster:
        n = max(1, min(len(points), SWEEP_CHUNKS_PER_CPU * int(cluster.summary()["cpus"] or 1)))
        size = -(-len(points) // n)
        chunks = [(i, points[i:i + size]) for i in range(0, len(points), size)]
        masks_ref = cluster.put(masks)  # into the object store once; each host fetches it once

        def done(o) -> None:
            if progress and o.ok:
                progress(len(o.item[1]))

        outcomes = cluster.map(_sweep_chunk, chunks, args=(masks_ref,), on_outcome=done,
                               label=lambda c: f"sweep points {c[0]}-{c[0] + len(c[1]) - 1}")
        bad = [o for o in outcomes if not o.ok]
        if bad:
            raise AscswError(f"--ray {address}: {len(bad)} sweep chunk(s) failed on the cluster; first: "
                             f"{bad[0].label}: {bad[0].error}")
        if execution is not None:
            execution.update(cluster.summary(), chunks=len(chunks), points_per_chunk=size)
    return [r for o in outcomes for r in o.value]


def sweep(masks, kernels: Sequence[tuple] = SWEEP_KERNELS, windows: Sequence[int] = SWEEP_WINDOWS,
          tolerances: Sequence[int] = SWEEP_TOLERANCES, match_distances: Sequence[Optional[float]] = (None,),
          progress=None, workers: int = 1, ray_address: Optional[str] = None,
          execution: Optional[Dict[str, Any]] = None) -> List[Dict[str, Any]]:
    """Score every (kernel, window, tolerance, match distance); ``None`` is the filter's default distance.
    With ``workers`` > 1 the points run in parallel processes, each holding its own unpacked copy of the masks;
    with ``ray_address``, in chunks of consecutive points as Ray tasks on that cluster (the masks shipped once
    through its object store; ``execution`` receives where the chunks ran). The rows are the same either way."""
    points = [{"kernel": tuple(k), "window": w, "tolerance": t, **({} if d is None else {"match_distance": d})}
              for d in match_distances for k in kernels for w in windows for t in tolerances]
    if ray_address:
        results = _sweep_on_ray(ray_address, masks, points, progress, execution)
    elif workers > 1 and len(points) > 1:
        from concurrent.futures import ProcessPoolExecutor

        with ProcessPoolExecutor(workers, initializer=_unpack_for_sweep, initargs=(masks,)) as pool:
            results = []
            for r in pool.map(_sweep_point, points):
                results.append(r)
                if progress:
                    progress(1)
    else:
        _unpack_for_sweep(masks)
        results = []
        for sw in points:
            results.append(_sweep_point(sw))
            if progress:
                progress(1)
        _SWEEP_MASKS.clear()
    return [{**sw, "kernel": list(sw["kernel"]), "match_distance": sw.get("match_distance"), **r}
            for sw, r in zip(points, results)]


def plot_sweep(rows: List[Dict[str, Any]], raw_miou: float, path: str, title: str) -> Optional[str]:
    """The paper's Figure "para": mIoU against window size, one line per tolerance, one panel per kernel."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    best_distance = max(rows, key=lambda r: r["miou"]).get("match_distance")
    rows = [r for r in rows if r.get("match_distance") == best_distance]
    kernels = sorted({tuple(r["kernel"]) for r in rows})
    fig, axes = plt.subplots(1, len(kernels), figsize=(4 * len(kernels), 3.4), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, k in zip(axes, kernels):
        for t in sorted({r["tolerance"] for r in rows}):
            pts = sorted((r["window"], r["miou"]) for r in rows if tuple(r["kernel"]) == k and r["tolerance"] == t)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], marker="o", label=f"K={t}")
        ax.axhline(raw_miou, color="grey", linestyle="--", label="no SW")
        ax.set_title(f"kernel {k}")
        ax.set_xlabel("window (frames)")
    axes[0].set_ylabel("2-class mIoU")
    axes[-1].legend(fontsize=8)
    fig.suptitle(title if best_distance is None else f"{title} (match distance {best_distance:g} px)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
