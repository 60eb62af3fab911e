"""The evaluation job ascsw-eval runs: models and labelled sequences in, the report's data out.

Raw masks are computed once per model; every SW setting (on, off, the sweep) re-runs only the filter over them.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from ascsw.errors import AscswError


@dataclasses.dataclass
class EvalOptions:
    data: Optional[str] = None  # labelled sequence folder(s) or a labelled bag; None: the synthetic test sequences
    bundles: Sequence[str] = ()
    checkpoints: Sequence[str] = ()
    precision: str = "auto"
    backend: str = "auto"
    mask_topic: Optional[str] = None
    colour_topic: Optional[str] = None
    sw_modes: Sequence[bool] = (False, True)  # without and with SW
    sw_overrides: Dict[str, Any] = dataclasses.field(default_factory=dict)  # on top of the model's recommended SW
    paper_sw: bool = False  # the paper's SW (55, 10, (1, 1)) instead of the model's recommended one
    sweep: bool = False
    sweep_match_distances: Optional[Sequence[float]] = None
    workers: int = 1
    ray_address: Optional[str] = None  # the sweep as Ray tasks on this cluster (the [cluster] extra)
    plot_stem: Optional[Path] = None  # sweep plots go to STEM_NAME_sweep.png
    quiet: bool = False


def default_models(opts: EvalOptions) -> List[Any]:
    """The given bundles and checkpoints; else the bundled checkpoints (with torch) or the default export."""
    from ascsw import checkpoint
    from ascsw.evaluation.predictors import BundlePredictor, CheckpointPredictor

    models = [BundlePredictor(b, opts.precision, backend=opts.backend) for b in opts.bundles]
    models += [CheckpointPredictor(c) for c in opts.checkpoints]
    if models:
        return models
    try:
        import torch  # noqa: F401

        return [CheckpointPredictor(str(checkpoint.bundled(n))) for n in ("ascnet", "deeplabv3plus_mobilenetv2")
                if n in checkpoint.list_bundled()]
    except ImportError:
        from ascsw.bundles import default_bundle

        return [BundlePredictor(str(default_bundle(opts.quiet)), opts.precision, backend=opts.backend)]


def run_evaluation(opts: EvalOptions) -> Dict[str, Any]:
    from ascsw.data.cache import default_oblique
    from ascsw.data.io import load_sequences
    from ascsw.evaluation import scoring, sw_sweep
    from ascsw.evaluation.predictors import raw_masks
    from ascsw.progress import progress_bar
    from ascsw.runtime.contract import PAPER_SW

    data = opts.data or str(default_oblique(quiet=opts.quiet))
    sequences = load_sequences(data, opts.mask_topic, opts.colour_topic)
    models = default_models(opts)
    if not models:
        raise AscswError("no model to evaluate: pass --bundle or --checkpoint")
    total = sum(len(s) for s in sequences)
    rows: List[Dict[str, Any]] = []
    effects, sweeps, raw_miou, sweep_execution = [], {}, {}, {}
    for m in models:
        with progress_bar(total, f"eval {m.name}", disable=opts.quiet) as bar:
            masks = raw_masks(m, sequences, bar.update)
        if not any(gt is not None for seq in masks for _, gt, _ in seq):
            raise AscswError(f"{data}: no frame has a label; a bag's masks must carry the colour frames' header "
                             "stamps (within 5 ms)")
        base = PAPER_SW if opts.paper_sw else (m.sw or PAPER_SW)
        sw_cfg = base.replace(**opts.sw_overrides).filter_options()
        own = []
        for sw in opts.sw_modes:
            s = scoring.score(masks, sw_cfg if sw else None, per_sequence=True)
            own.append({"model": m.name, "artifact": m.label, "sw": sw, "sw_params": sw_cfg if sw else None,
                        "training_view": m.training_view, "testing_view": "mobile robot (oblique)", **s})
        if len(own) == 2:
            effects.append({"model": m.name, "artifact": m.label,
                            **scoring.sw_effect_with_morphology(masks, own[0], own[1], sw_cfg)})
        rows += own
        if opts.sweep:
            raw_miou[m.name] = scoring.score(masks, None)["miou"]
            distances = list(opts.sweep_match_distances or [None])
            n = len(sw_sweep.SWEEP_KERNELS) * len(sw_sweep.SWEEP_WINDOWS) * len(sw_sweep.SWEEP_TOLERANCES) * len(distances)
            with progress_bar(n, f"SW sweep {m.name}", disable=opts.quiet) as bar:
                sweep_execution[m.name] = {}
                sweeps[m.name] = sw_sweep.sweep(masks, match_distances=distances, progress=bar.update,
                                             workers=max(1, opts.workers), ray_address=opts.ray_address,
                                             execution=sweep_execution[m.name])
    plots = []
    if opts.sweep:
        stem = Path(opts.plot_stem) if opts.plot_stem else Path("eval-results") / "sw_sweep"
        stem.parent.mkdir(parents=True, exist_ok=True)
        for name, sw_rows in sweeps.items():
            p = sw_sweep.plot_sweep(sw_rows, raw_miou[name], f"{stem}_{name}_sweep.png", f"SW sweep, {name}")
            plots.append(p or "matplotlib not installed: no plot (pip install 'ascsw[plot]')")
    return {"data": data, "sequences": len(sequences), "frames": total, "rows": rows, "sw_effect": effects,
            "sweep": sweeps, **({"sweep_execution": sweep_execution} if opts.ray_address else {}), "plots": plots,
            "paper_mean_iou_is_most_likely": "mean_frame_cable_iou"}
