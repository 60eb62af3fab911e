"""ascsw-frontier: which operating point (input size, resize, precision, backend, SW) a robot should run.

For each point it exports (cached), scores on labelled sequences (pixel IoU and, where they have depth and
intrinsics, what the robot's costmap gets: cables found by distance, phantom obstacles), re-tunes SW on the
validation sequences by the profile's objective (by default the robot's: recall within 2 m never lowered,
phantoms surely cut, the erosion alone a candidate, else SW off), measures the host pipeline (all points
interleaved in one run) and estimates the device's (or measures it on the device). Writes OUT.md, OUT.json,
OUT.csv and OUT.png; recommends, of the points whose device pipeline fits the budget, the fastest as good as the
best on validation by the objective (robot: recall within 2 m, then phantoms; iou: cable IoU). With --record,
the choice goes where `ascsw-export --profile P` finds it.
Default data: the synthetic validation (seed 2025) and test (seed 2026) sequences, first --frames of each.
"""
from __future__ import annotations

import argparse
import os
import shlex
import sys
from pathlib import Path
from typing import List, Optional

from ascsw.cli import _options as opt
from ascsw.cli._common import Bound, check_bounds, report_stem, run_cli, seconds_bound, threads_bound, workers_bound
from ascsw.runtime.contract import RESIZE_POLICIES
from ascsw.runtime.sizes import parse_network_size

DEFAULT_FRAMES = 75


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-frontier", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", help="checkpoint file or bundled name (default: bundled ascnet)")
    p.add_argument("--profile", default="host", help="device profile (name, alias like orin, or .toml)")
    p.add_argument("--data", help="labelled test sequences (rgb/ + mask/ per sequence; default: the synthetic test set)")
    p.add_argument("--val-data", help="labelled validation sequences SW is tuned on (default: synthetic, seed 2025)")
    opt.add_input_size(p, "224x224 240x320 288x384 352x480 480x640", several=True)
    opt.deprecated(p, "--sizes", "input_size", "--input-size HxW ...", nargs="+")
    opt.add_precision(p, several=True, default_help="what the profile runs: fp16 rather than fp32 on GPUs, int8")
    opt.add_backend(p, several=True, default_help="host profile: every CPU backend installed, compared")
    p.add_argument("--resize", nargs="+", default=list(RESIZE_POLICIES), choices=RESIZE_POLICIES,
                   help="resize policies (letterbox only where it differs from stretch)")
    p.add_argument("--budget-ms", type=float, help="device pipeline budget (default: the profile's, 30 FPS with a margin)")
    p.add_argument("--frames", type=int, default=DEFAULT_FRAMES, help="first N frames of each sequence (0: all)")
    p.add_argument("--duration", type=float, help="seconds of latency measurement per pipeline (default 2)")
    opt.add_threads(p, "the profile's")
    opt.add_workers(p, "the SW sweeps")
    p.add_argument("--ray", metavar="ADDRESS", help="run exports, points and the latency run as Ray tasks on the "
                   "cluster at HOST:PORT (the data must be on storage every host reads); needs the [cluster] extra")
    p.add_argument("--objective", choices=("robot", "iou"), help="override the profile's [objective] kind: robot "
                   "(SW and the recommendation by recall within 2 m and phantom obstacles) or iou (by cable IoU, as "
                   "the paper)")
    p.add_argument("--record", action="store_true", help="record the recommendation beside the checkpoint for "
                   "`ascsw-export --profile P`")
    p.add_argument("-o", "--out", help="report stem (default frontier-results/PROFILE-DATE)")
    opt.add_force_quiet(p, "existing reports")
    return p


def frontier_command(argv: Optional[List[str]]) -> int:
    from ascsw.cli._common import require_export_extra
    from ascsw.errors import AscswError
    from ascsw.frontier import grid
    from ascsw.frontier import report as rep
    from ascsw.fsutil import atomic_file, check_writable
    from ascsw.profiles import load_profile

    args = build_parser().parse_args(argv)
    check_bounds(args, {"threads": threads_bound(), "workers": workers_bound(), "duration": seconds_bound(3600.0),
                        "frames": Bound(0, 10 ** 6, why="0: all"),
                        "budget_ms": Bound(0.0, 1e5, integer=False, low_open=True, unit="milliseconds")})
    profile = load_profile(args.profile)  # every option is checked before any work
    from ascsw.evaluation.objective import Objective

    objective = Objective.from_profile(profile)
    if args.objective:
        import dataclasses

        objective = dataclasses.replace(objective, kind=args.objective)
    sizes = [parse_network_size(s) for s in args.input_size] if args.input_size else list(grid.DEFAULT_SIZES)
    if args.precision:
        grid.check_precisions(args.precision, profile)
    for path, option in ((args.data, "--data"), (args.val_data, "--val-data")):
        if path is not None and not Path(path).exists():
            raise AscswError(f"{option} {path} does not exist")
    stem = report_stem(args.out, "frontier-results", profile.name, (".md", ".json", ".csv", ".png"))
    outputs = {k: Path(f"{stem}.{k}") for k in ("md", "json", "csv", "png")}
    for path in outputs.values():
        check_writable(path, args.force, inputs=[args.checkpoint, args.data, args.val_data])
    require_export_extra("ascsw-frontier (it exports each operating point)")
    from ascsw.frontier.run import run_frontier

    command = " ".join(shlex.quote(a) for a in ["ascsw-frontier"] + list(sys.argv[1:] if argv is None else argv))
    report = run_frontier(args.profile, args.checkpoint, args.data, args.val_data, sizes, args.precision, args.resize,
                          args.budget_ms, args.frames or None, args.duration, args.threads, max(1, args.workers),
                          args.quiet, command, args.backend, ray_address=args.ray, objective=objective)
    report["objective_overridden"] = bool(args.objective)
    texts = {"md": rep.markdown(report), "json": rep.to_json(report), "csv": rep.to_csv(report)}
    for kind in ("md", "json", "csv"):
        with atomic_file(outputs[kind], force=args.force) as tmp:
            tmp.write_text(texts[kind])
    with atomic_file(outputs["png"], force=args.force) as tmp:
        made = rep.plot(report, str(tmp) + ".png")
        if made:
            os.replace(made, tmp)
    print(texts["md"])
    print(f"wrote {', '.join(str(p) for p in outputs.values())}" + ("" if made else " (no plot: matplotlib missing, "
                                                                             "pip install 'ascsw[plot]')"))
    rec = report["recommended"]
    if rec["point"] is None:
        print(f"ascsw-frontier: {rec['note']}", file=sys.stderr)
        if args.record:
            raise AscswError("nothing recorded: no point fits the budget")
        return 0
    if args.record:
        from ascsw.checkpoint import record_operating_point
        from ascsw.frontier.run import operating_point

        path = record_operating_point(report["checkpoint"]["path"], report["profile"],
                                      operating_point(report, str(outputs["json"])))
        print(f"recorded {rec['row']['label']} for profile {report['profile']} in {path}")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-frontier", frontier_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
