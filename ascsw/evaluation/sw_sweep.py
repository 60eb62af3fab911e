"""The paper's SW parameter sweep (kernel x window x tolerance, and match distances) over stored raw masks, in
parallel processes, and its plot (the paper's Figure "para"). Given the sequences' obstacle truth, each point
is also scored for obstacles (what a robot objective chooses by), in the same SW pass."""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ascsw.errors import AscswError
from ascsw.evaluation.scoring import score, unpack
from ascsw.fsutil import save_figure

SWEEP_KERNELS = ((1, 1), (1, 2), (2, 1), (2, 2))
SWEEP_WINDOWS = (5, 15, 25, 35, 45, 55, 65)
SWEEP_TOLERANCES = (2, 5, 10, 20)

SWEEP_UNPACKED_BYTES = 2 * 1024 ** 3  # per sweep process; longer recordings stay packed and unpack per use
_SWEEP_MASKS: List[List[tuple]] = []
_SWEEP_TRUTH: List[Any] = []  # [truths, ObstacleSettings] when points are scored for obstacles too


def _unpack_for_sweep(masks) -> None:
    # each sweep process unpacks once where that fits: the sweep re-runs the filter hundreds of times over the
    # same frames, and unpacking is a good part of each run
    size = sum(2 * shape[0] * shape[1] for seq in masks for _, _, shape in seq)
    if size > SWEEP_UNPACKED_BYTES:
        _SWEEP_MASKS[:] = masks
    else:
        _SWEEP_MASKS[:] = [[(unpack(p, shape), None if g is None else unpack(g, shape), None) for p, g, shape in seq]
                           for seq in masks]


def _sweep_worker(masks, truth=None) -> None:
    from ascsw.fsutil import quiet_worker

    quiet_worker()  # SIGTERM / Ctrl-C end it silently; the parent reports once
    _unpack_for_sweep(masks)
    _SWEEP_TRUTH[:] = truth or []


def _sweep_point(sw: Dict[str, Any]) -> Dict[str, Any]:
    # per sequence too, so that a setting can be chosen for helping most sequences, not a few by a lot
    if not _SWEEP_TRUTH:
        return score(_SWEEP_MASKS, sw, per_sequence=True)
    from ascsw.evaluation.obstacle_scoring import count_with_obstacles, obstacle_scores_of
    from ascsw.evaluation.scoring import scores_of

    truths, settings = _SWEEP_TRUTH
    ious, obstacles = count_with_obstacles(_SWEEP_MASKS, truths, sw, settings)
    return {**scores_of(ious, per_sequence=True), "obstacles": obstacle_scores_of(obstacles, settings)}


def sweep_points(kernels: Sequence[tuple] = SWEEP_KERNELS, windows: Sequence[int] = SWEEP_WINDOWS,
                 tolerances: Sequence[int] = SWEEP_TOLERANCES, match_distances: Sequence[Optional[float]] = (None,),
                 morphology_only: bool = False, voting_only: bool = False,
                 erosion_kernels: Optional[Sequence[tuple]] = None) -> List[Dict[str, Any]]:
    """The grid's settings (kernel x window x tolerance x match distance; ``None``: the filter's default distance).
    ``voting_only`` leaves out the settings whose vote drops nothing; ``morphology_only`` adds the morphology alone
    (a one-frame window), the candidate a robot objective may choose, for every kernel of ``erosion_kernels`` that
    changes the mask (None: the grid's and scoring.EROSION_KERNELS)."""
    from ascsw.evaluation.scoring import morphology_only_points, votes

    points = [{"kernel": tuple(k), "window": w, "tolerance": t, **({} if d is None else {"match_distance": d})}
              for d in match_distances for k in kernels for w in windows for t in tolerances]
    if voting_only:
        points = [p for p in points if votes(p)]
    if erosion_kernels is None:
        erosion_kernels = default_erosion_kernels(kernels)
    return points + (morphology_only_points(erosion_kernels) if morphology_only else [])


def default_erosion_kernels(kernels: Sequence[tuple]) -> List[tuple]:
    """The kernels the erosion alone is tried on when none are given: the grid's and scoring.EROSION_KERNELS."""
    from ascsw.evaluation.scoring import EROSION_KERNELS

    return list(kernels) + list(EROSION_KERNELS)


def sweep(masks, kernels: Sequence[tuple] = SWEEP_KERNELS, windows: Sequence[int] = SWEEP_WINDOWS,
          tolerances: Sequence[int] = SWEEP_TOLERANCES, match_distances: Sequence[Optional[float]] = (None,),
          progress=None, workers: int = 1, truths=None, obstacle_settings=None, ray_address: Optional[str] = None,
          execution: Optional[Dict[str, Any]] = None, points: Optional[List[Dict[str, Any]]] = None
          ) -> List[Dict[str, Any]]:
    """Score every (kernel, window, tolerance, match distance), or the given ``points`` (:func:`sweep_points`).
    With ``workers`` > 1 the points run in parallel processes, each holding its own unpacked copy of the masks;
    with ``ray_address``, as Ray tasks on that cluster (ascsw.evaluation.on_ray; ``execution`` receives where
    they ran). The rows are the same either way. With ``truths`` (ascsw.evaluation.ground_truth) and
    ``obstacle_settings``, each row also carries its ``obstacles`` scores."""
    truth = [truths, obstacle_settings] if truths is not None and any(t is not None for t in truths) else None
    if points is None:
        points = sweep_points(kernels, windows, tolerances, match_distances)
    points = [{**p, "kernel": tuple(p["kernel"])} for p in points]
    if ray_address:
        from ascsw.evaluation.on_ray import sweep_on_ray

        results = sweep_on_ray(ray_address, masks, points, progress, execution, truth)
    elif workers > 1 and len(points) > 1:
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool

        with ProcessPoolExecutor(workers, initializer=_sweep_worker, initargs=(masks, truth)) as pool:
            results = []
            try:
                for r in pool.map(_sweep_point, points):
                    results.append(r)
                    if progress:
                        progress(1)
            except BrokenProcessPool:
                raise AscswError("a SW sweep worker process was killed (out of memory, or a signal); nothing was "
                                 "written: try fewer --workers") from None
    else:
        _unpack_for_sweep(masks)
        _SWEEP_TRUTH[:] = truth or []
        results = []
        try:
            for sw in points:
                results.append(_sweep_point(sw))
                if progress:
                    progress(1)
        finally:
            _SWEEP_MASKS.clear()
            _SWEEP_TRUTH.clear()
    return [{**sw, "kernel": list(sw["kernel"]), "match_distance": sw.get("match_distance"), **r}
            for sw, r in zip(points, results)]


def plot_sweep(rows: List[Dict[str, Any]], raw_miou: float, path: str, title: str,
               force: bool = False) -> Optional[str]:
    """The paper's Figure "para": mIoU against window size, one line per tolerance, one panel per kernel."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    from ascsw.evaluation.scoring import MORPHOLOGY_ONLY

    # the morphology alone (a one-frame window) is a line of its own, not a point on the window axis
    alone = {tuple(r["kernel"]): r["miou"] for r in rows if all(r[k] == v for k, v in MORPHOLOGY_ONLY.items())}
    rows = [r for r in rows if not all(r[k] == v for k, v in MORPHOLOGY_ONLY.items())] or rows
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
        if k in alone:
            ax.axhline(alone[k], color="black", linestyle=":", label="erosion only")
        ax.set_title(f"kernel {k}")
        ax.set_xlabel("window (frames)")
    axes[0].set_ylabel("2-class mIoU")
    axes[-1].legend(fontsize=8)
    fig.suptitle(title if best_distance is None else f"{title} (match distance {best_distance:g} px)")
    fig.tight_layout()
    save_figure(fig, path, dpi=110, force=force)
    plt.close(fig)
    return path

