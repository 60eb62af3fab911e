"""ascsw-eval: cable IoU and 2-class mIoU with and without SW on labelled sequences, in temporal order, and,
where the sequences have depth and intrinsics, what the robot's costmap gets: each cable found or missed by
distance band, time to first detection, phantom obstacles and how long they last.

Default data: the synthetic oblique test sequences (rendered once into the cache). Default models: the
bundled checkpoints (with torch) or the default export (without). Also prints the cross-view table (trained
top-down, tested oblique: the paper's Table III) and, with --sweep, the SW parameter sweep and its plot and the
setting the profile's objective picks (by default: recall within 2 m kept, phantom obstacles cut, else SW off).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import List, Optional

from ascsw.cli import _options as opt
from ascsw.cli._common import check_bounds, run_cli, seconds_bound, workers_bound


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bundle", action="append", default=[], help="bundle folder (repeatable)")
    opt.add_precision(p, several=False, default_help="the bundle's best for this machine; with --bundle")
    opt.add_backend(p, several=False, default_help="the one a robot here would run; with --bundle: measure "
                    "accuracy on the path that will run")
    p.add_argument("--checkpoint", action="append", default=[], help="checkpoint file or bundled name (repeatable)")
    p.add_argument("--data", help="labelled sequence folder(s), rgb/ + mask/ per sequence, or a bag with a label "
                   "topic (default: the synthetic oblique test sequences)")
    p.add_argument("--label-topic", metavar="TOPIC", help="for a bag: the topic holding the label masks (nonzero = "
                   "cable)")
    opt.deprecated(p, "--mask-topic", "label_topic", "--label-topic TOPIC")
    opt.add_colour_topic(p, "for a bag: the colour topic (default: found by RealSense naming)")
    opt.add_sw(p, both=True, match_distance=True)
    p.add_argument("--paper-sw", action="store_true", help="use the paper's SW settings (55, 10, (1, 1))")
    p.add_argument("--sweep", action="store_true", help="also sweep SW window x tolerance x kernel, with a plot")
    p.add_argument("--sweep-match-distance", type=float, nargs="+", metavar="PX",
                   help="also sweep the SW match distance over these values, in pixels (default: the filter's "
                        "0.05 x mask diagonal only)")
    p.add_argument("--sweep-kernels", type=int, nargs="+", metavar="N", help="only these kernels in the sweep, as "
                   "ROWS COLS pairs (e.g. 1 1 2 1; default the paper's four; where given, the erosion alone, a robot "
                   "objective's candidate, is tried on these only, else on wider erosions too)")
    p.add_argument("--sweep-windows", type=int, nargs="+", metavar="N", help="only these windows (default 5 ... 65)")
    p.add_argument("--sweep-tolerances", type=int, nargs="+", metavar="K", help="only these tolerances (default 2 5 10 20)")
    p.add_argument("--profile", default="host", help="whose [objective] the sweep's choice follows (default host)")
    p.add_argument("--objective", choices=("robot", "iou"), help="override the profile's objective kind: robot "
                   "(recall within 2 m kept, phantom obstacles cut) or iou (the surest mIoU gain)")
    p.add_argument("--obstacles", default="on", choices=("on", "off"), help="score the obstacle metrics where the "
                   "sequences (with --corpus: the recordings) have depth and intrinsics (default on; off: pixel IoU "
                   "only)")
    opt.add_workers(p, "the sweep and the corpus")
    opt.add_corpus(p, "evaluate a corpus: folders, globs or list files of bags and labelled sequence folders (needs "
                   "--bundle and -o OUTDIR; resumable)", "with --corpus: run each recording as a Ray task on the "
                   "cluster at HOST:PORT ('auto': the one this machine joined); with --sweep: the sweep's points, in "
                   "chunks; needs the [cluster] extra")
    opt.add_format(p)
    p.add_argument("-o", "--out", help="write the report here (the sweep plot goes beside it)")
    opt.add_force_quiet(p, "an existing output")
    return p


def evaluate_command(argv: Optional[List[str]]) -> int:
    from ascsw.cli._corpus import corpus_main
    from ascsw.errors import AscswError
    from ascsw.evaluation.job import EvalOptions, run_evaluation
    from ascsw.evaluation.report import markdown
    from ascsw.fsutil import atomic_file, check_writable

    args = build_parser().parse_args(argv)
    sw = opt.sw_bounds()  # the sweep's values too, before a frame is read
    check_bounds(args, {"workers": workers_bound(), "recording_timeout": seconds_bound(), **sw,
                        "sweep_windows": sw["sw_window"], "sweep_tolerances": sw["sw_tolerance"],
                        "sweep_match_distance": sw["sw_match_distance"]})
    sweep_only = [o for o, v in (("--sweep-kernels", args.sweep_kernels), ("--sweep-windows", args.sweep_windows),
                                 ("--sweep-tolerances", args.sweep_tolerances),
                                 ("--sweep-match-distance", args.sweep_match_distance)) if v]
    given = (["--sweep"] if args.sweep else []) + sweep_only
    if args.corpus and given:  # a corpus is scored at one SW setting; they had been ignored
        raise AscswError(f"{', '.join(given)} {'does' if len(given) == 1 else 'do'} not go with --corpus (each "
                         "recording is scored with the SW options given): sweep one recording with --data, or drop "
                         f"{'it' if len(given) == 1 else 'them'}")
    if args.corpus:
        one_bundle = args.bundle[0] if len(args.bundle) == 1 else None
        obstacles = _objective(args).obstacles.to_dict() if args.obstacles == "on" else None
        return corpus_main("eval", args, opt.corpus_sw(one_bundle, args, paper=args.paper_sw), obstacles)
    if args.ray and not args.sweep:
        raise AscswError("--ray goes with --corpus SPEC ... or --sweep")
    if sweep_only and not args.sweep:  # they had been ignored without a word
        raise AscswError(f"{', '.join(sweep_only)} shape the SW sweep: add --sweep, or drop them")
    opt.refuse_corpus_only(args)
    if args.out:
        check_writable(args.out, args.force, inputs=[args.data, *args.bundle, *args.checkpoint])
    _check_sweep_size(args)
    objective = _objective(args)
    opts = EvalOptions(data=args.data, bundles=args.bundle, checkpoints=args.checkpoint, precision=args.precision,
                       backend=args.backend, mask_topic=args.label_topic, colour_topic=args.colour_topic,
                       sw_modes=opt.sw_modes(args), sw_overrides=opt.sw_overrides(args), paper_sw=args.paper_sw,
                       sweep=args.sweep, sweep_match_distances=args.sweep_match_distance, workers=args.workers,
                       sweep_kernels=_kernels(args.sweep_kernels), sweep_windows=args.sweep_windows,
                       sweep_tolerances=args.sweep_tolerances, objective=objective, obstacles=args.obstacles == "on",
                       ray_address=args.ray, plot_stem=Path(args.out).with_suffix("") if args.out else None,
                       force=args.force, quiet=args.quiet)
    report = run_evaluation(opts)
    text = json.dumps(report, indent=2) if args.format == "json" else markdown(report)
    if args.out:
        with atomic_file(args.out, force=args.force) as tmp:
            tmp.write_text(text)
    print(text)
    return 0


MAX_SWEEP_POINTS = 5000  # SW settings one sweep may score (the default grid: 112); each costs a pass over the data


def _check_sweep_size(args) -> None:
    """Each sweep value is range-checked by the filter; their product is bounded here, before any work (a grid of
    640,000 settings ran for minutes and grew past a gigabyte)."""
    from ascsw.errors import AscswError
    from ascsw.evaluation.sw_sweep import SWEEP_KERNELS, SWEEP_TOLERANCES, SWEEP_WINDOWS

    if not args.sweep:
        return
    sizes = {"--sweep-kernels": len(args.sweep_kernels or ()) // 2 or len(SWEEP_KERNELS),
             "--sweep-windows": len(set(args.sweep_windows or SWEEP_WINDOWS)),
             "--sweep-tolerances": len(set(args.sweep_tolerances or SWEEP_TOLERANCES)),
             "--sweep-match-distance": len(set(args.sweep_match_distance or [None]))}
    points = 1
    for n in sizes.values():
        points *= n
    if points > MAX_SWEEP_POINTS:
        given = " x ".join(f"{n} ({name})" for name, n in sizes.items() if n > 1)
        raise AscswError(f"the sweep would score {points:,} SW settings ({given}); at most {MAX_SWEEP_POINTS:,}: "
                         "give fewer --sweep-windows / --sweep-tolerances / --sweep-kernels values")


def _kernels(values: Optional[List[int]]):
    from ascsw.errors import AscswError

    if not values:
        return None
    if len(values) % 2 or any(v < 1 or v > 64 for v in values):
        raise AscswError(f"--sweep-kernels takes ROWS COLS pairs of sizes from 1 to 64, got {' '.join(map(str, values))}")
    return [tuple(values[i:i + 2]) for i in range(0, len(values), 2)]


def _objective(args):
    """The profile's objective, its kind overridden by --objective."""
    import dataclasses

    from ascsw.evaluation.objective import Objective
    from ascsw.profiles import load_profile

    objective = Objective.from_profile(load_profile(args.profile))
    return dataclasses.replace(objective, kind=args.objective) if args.objective else objective


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-eval", evaluate_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
