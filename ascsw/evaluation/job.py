"""The evaluation job ascsw-eval runs: models and labelled sequences in, the report's data out.

Raw masks are computed once per model; every SW setting (on, off, the sweep) re-runs only the filter over them.
Where the sequences have depth and intrinsics, every row also carries the obstacle metrics (what the robot's
costmap gets: ascsw.evaluation.obstacles) and every SW effect its effect on them; the sweep's choice follows
the profile's objective (ascsw.evaluation.objective).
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
    sweep_kernels: Optional[Sequence[tuple]] = None  # None: the paper's grid (sw_sweep.SWEEP_*)
    sweep_windows: Optional[Sequence[int]] = None
    sweep_tolerances: Optional[Sequence[int]] = None
    # the erosion alone's kernels (robot objective); None: the sweep's kernels where given, else the paper's grid's
    # and the wider erosions (scoring.EROSION_KERNELS)
    sweep_erosion_kernels: Optional[Sequence[tuple]] = None
    workers: int = 1
    ray_address: Optional[str] = None  # the sweep as Ray tasks on this cluster (the [cluster] extra)
    plot_stem: Optional[Path] = None  # sweep plots go to STEM_NAME_sweep.png, obstacle pictures beside them
    force: bool = False  # replace plots an earlier run left at those names
    quiet: bool = False
    obstacles: bool = True  # obstacle metrics where the data allow (depth, intrinsics)
    objective: Optional[Any] = None  # an ascsw.evaluation.objective.Objective; None: the profile's
    profile: str = "host"  # whose [objective] the sweep's choice follows when ``objective`` is None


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
    from ascsw.evaluation import sw_sweep
    from ascsw.evaluation.ground_truth import TruthCollector
    from ascsw.evaluation.objective import Objective, choose_sw, verdict
    from ascsw.evaluation.obstacle_scoring import count_with_obstacles, obstacle_effect, obstacle_scores_of
    from ascsw.evaluation.predictors import raw_masks
    from ascsw.evaluation.scoring import MORPHOLOGY_ONLY, score, scores_of, sw_effect
    from ascsw.profiles import load_profile
    from ascsw.progress import progress_bar
    from ascsw.runtime.contract import PAPER_SW

    objective = opts.objective or Objective.from_profile(load_profile(opts.profile))
    settings = objective.obstacles
    _refuse_topics_for_folders(opts.data, opts)  # before the default data are rendered
    data = opts.data or str(default_oblique(quiet=opts.quiet))
    sequences = load_sequences(data, opts.mask_topic, opts.colour_topic)
    models = default_models(opts)
    if not models:
        raise AscswError("no model to evaluate: pass --bundle or --checkpoint")
    sweep_stem = check_plot_paths(opts, [m.name for m in models])
    total = sum(len(s) for s in sequences)
    rows: List[Dict[str, Any]] = []
    effects, sweeps, raw_miou, choices, notes, pictures, sweep_execution = [], {}, {}, {}, [], [], {}
    for m in models:
        base = PAPER_SW if opts.paper_sw else (m.sw or PAPER_SW)
        sw_cfg = base.replace(**opts.sw_overrides).filter_options()
        dilating = sw_cfg.get("morph", "erode") != "erode"
        collector = TruthCollector(settings.voxel_m, settings.z_range,
                                   tuple(sw_cfg["kernel"]) if dilating else None) if opts.obstacles else None
        with progress_bar(total, f"eval {m.name}", disable=opts.quiet) as bar:
            masks = raw_masks(m, sequences, bar.update, observe=collector)
        if not any(gt is not None for seq in masks for _, gt, _ in seq):
            raise AscswError(f"{data}: no frame has a label; a bag's masks must carry the colour frames' header "
                             "stamps (within 5 ms)")
        truths = collector.finish(len(sequences)) if collector is not None else None
        if collector is not None and not notes:
            notes = _summarise_notes(collector.notes, len(sequences))
        if truths is not None and not any(t is not None for t in truths):
            truths = None
        own, logs = [], {}
        for sw in opts.sw_modes:
            logs["on" if sw else "off"] = []
            ious, obstacles = count_with_obstacles(masks, truths, sw_cfg if sw else None, settings,
                                                   log=logs["on" if sw else "off"])
            own.append({"model": m.name, "artifact": m.label, "sw": sw, "sw_params": sw_cfg if sw else None,
                        "training_view": m.training_view, "testing_view": "mobile robot (oblique)",
                        **scores_of(ious, per_sequence=True),
                        "obstacles": obstacle_scores_of(obstacles, settings) if truths else None})
        if len(own) == 2:
            # how much of the change the morphology alone makes (the same kernel, a one-frame window: no vote)
            morph_ious, morph_obstacles = count_with_obstacles(masks, truths, {**sw_cfg, **MORPHOLOGY_ONLY}, settings)
            effect = {"model": m.name, "artifact": m.label, **sw_effect(own[0], own[1]),
                      "morphology_only_delta_miou": scores_of(morph_ious)["miou"] - own[0]["miou"]}
            if truths:
                morph = obstacle_scores_of(morph_obstacles, settings)
                effect["obstacles"] = obstacle_effect(own[0]["obstacles"], own[1]["obstacles"])
                effect["obstacles_morphology_only"] = obstacle_effect(own[0]["obstacles"], morph)
                if objective.kind == "robot":
                    v = verdict(own[0]["obstacles"], own[1]["obstacles"], objective)
                    effect["meets_objective"] = {"eligible": v["eligible"], "reasons": v["reasons"]}
            effects.append(effect)
        rows += own
        if opts.sweep:
            raw_miou[m.name] = score(masks, None)["miou"]
            distances = list(opts.sweep_match_distances or [None])
            grid = dict(kernels=tuple(map(tuple, opts.sweep_kernels or sw_sweep.SWEEP_KERNELS)),
                        windows=tuple(opts.sweep_windows or sw_sweep.SWEEP_WINDOWS),
                        tolerances=tuple(opts.sweep_tolerances or sw_sweep.SWEEP_TOLERANCES))
            robot = objective.kind == "robot" and truths is not None
            # the erosion alone (a one-frame window) is a candidate of its own where the objective allows it
            erosion = opts.sweep_erosion_kernels if opts.sweep_erosion_kernels is not None else \
                (grid["kernels"] if opts.sweep_kernels else None)
            points = sw_sweep.sweep_points(match_distances=distances, morphology_only=robot and objective.erosion_only,
                                           erosion_kernels=erosion, **grid)
            with progress_bar(len(points), f"SW sweep {m.name}", disable=opts.quiet) as bar:
                sweep_execution[m.name] = {}
                sweeps[m.name] = sw_sweep.sweep(masks, progress=bar.update, points=points,
                                                workers=max(1, opts.workers), truths=truths if robot else None,
                                                obstacle_settings=settings, ray_address=opts.ray_address,
                                                execution=sweep_execution[m.name])
            without = next((r for r in own if not r["sw"]), None)
            if without is None:
                without = {"model": m.name, **score(masks, None, per_sequence=True),
                           "obstacles": obstacle_scores_of(count_with_obstacles(masks, truths, None, settings)[1],
                                                           settings) if truths else None}
            if objective.kind == "robot" and not robot:
                iou = Objective(kind="iou", obstacles=settings)
                choices[m.name] = {**choose_sw(sweeps[m.name], without, iou), "objective_unavailable":
                                   "no obstacle metrics (the data have no depth and intrinsics): chosen by the surest "
                                   "mIoU gain instead of the robot objective"}
            else:
                choices[m.name] = choose_sw(sweeps[m.name], without, objective)
        if opts.plot_stem and truths and len(own) == 2:
            from ascsw.evaluation import robot_plots

            pictures += robot_plots.eval_pictures(Path(opts.plot_stem), m.name, own[0], own[1], masks, truths,
                                                  sequences, sw_cfg, settings, logs, force=opts.force)
    plots = []
    if opts.sweep:
        for name, sw_rows in sweeps.items():
            p = sw_sweep.plot_sweep(sw_rows, raw_miou[name], sweep_plot_path(sweep_stem, name), f"SW sweep, {name}",
                                    force=opts.force)
            plots.append(p or "matplotlib not installed: no plot (pip install 'ascsw[plot]')")
    return {"data": data, "sequences": len(sequences), "frames": total, "rows": rows, "sw_effect": effects,
            "sweep": sweeps, **({"sweep_execution": sweep_execution} if opts.ray_address else {}),
            "sweep_choice": choices, "objective": objective.to_dict(), "obstacle_notes": notes,
            # what a labelled bag's pairing cost its labels (ascsw/data/labelled_bag.py), once the frames were read
            "label_notes": [f"{getattr(s, 'root', '')}: {n}" for s in sequences for n in getattr(s, "notes", [])],
            "plots": plots + pictures, "paper_mean_iou_is_most_likely": "mean_frame_cable_iou"}


def _refuse_topics_for_folders(data: Optional[str], opts: EvalOptions) -> None:
    """A folder's labels are its mask/ images: a topic given for it would be silently ignored. (A corpus may mix
    bags and folders, so this is for one --data only.) No data: the default test sequences, folders too."""
    from ascsw.runtime.io.sources import input_kind

    given = [o for o, v in (("--label-topic", opts.mask_topic), ("--colour-topic", opts.colour_topic)) if v]
    folder = data is None or (Path(data).is_dir() and input_kind(Path(data)) != "bag")
    if given and folder:
        what = "the default test sequences are folders" if data is None else f"{data} is a folder of labelled sequences"
        raise AscswError(f"{' and '.join(given)} name{'' if len(given) > 1 else 's'} a bag's topic"
                         f"{'s' if len(given) > 1 else ''}, but {what}: drop "
                         f"{'them' if len(given) > 1 else 'it'}, or give the bag with --data")


def sweep_plot_path(stem: Path, name: str) -> str:
    return f"{stem}_{name}_sweep.png"


def check_plot_paths(opts: EvalOptions, names: Sequence[str]) -> Path:
    """Every picture this run will write, checked before any frame is scored: one an earlier run left (a report
    of another format has the same stem) is replaced only with ``force``. Returns the sweep plots' stem: the
    report's, else a fresh eval-results/sw_sweep-DATE, as ascsw-frontier names its default reports."""
    from ascsw.evaluation.robot_plots import PICTURES, picture_path
    from ascsw.fsutil import check_writable, dated_stem

    if not opts.plot_stem:
        # a name of its own, so a second run in the same second does not meet the first's plots
        date = dated_stem("eval-results", "sw_sweep")
        stem = next(s for s in (Path(date if k == 1 else f"{date}-{k}") for k in range(1, 1000))
                    if not opts.sweep or not any(Path(sweep_plot_path(s, n)).exists() for n in names))
    else:
        stem = Path(opts.plot_stem)
    paths = [sweep_plot_path(stem, n) for n in names] if opts.sweep else []
    if opts.plot_stem and opts.obstacles and len(opts.sw_modes) == 2:
        paths += [picture_path(stem, n, kind) for n in names for kind in PICTURES]
    for path in paths:
        check_writable(path, opts.force)
    return stem


def _summarise_notes(notes: List[str], sequences: int) -> List[str]:
    """One note for the sequences whose obstacle metrics were skipped, others as they are."""
    skipped = [n for n in notes if "no depth" in n or "no intrinsics" in n or "no camera_info" in n]
    rest = [n for n in notes if n not in skipped]
    out = []
    if skipped:
        out.append(f"obstacle metrics skipped for {len(skipped)} of {sequences} sequences (IoU is still reported): "
                   + "; ".join(skipped[:3]) + (f"; and {len(skipped) - 3} more" if len(skipped) > 3 else "")
                   + ". They need depth/ beside rgb/ and the intrinsics in sequence.json (a bag: an aligned depth "
                   "topic and a camera_info)")
    return out + rest
