"""ascsw-data: generate the synthetic cross-view sets (top-down training, oblique test sequences)."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import List, Optional

from ascsw.cli import _options as opt
from ascsw.cli._common import Bound, check_bounds, run_cli, workers_bound
from ascsw.runtime.sizes import MAX_RENDERED_PIXELS, MIN_RENDERED_SIDE, RENDERED_PIXELS_WHY, parse_hw

DATA_BOUNDS = {"count": Bound(1, 10 ** 6), "sequences": Bound(1, 10 ** 4),
               "frames": Bound(1, 10 ** 5), "workers": workers_bound(), "seed": Bound(0, 2 ** 32 - 1),
               "hard_negatives": Bound(0.0, 1.0, integer=False, unit="(a probability)")}
RENDER_MAX_SIDE = 8192
TOPDOWN_MAX_SIDE = 4096


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-data", description=__doc__)
    sub = p.add_subparsers(dest="kind", required=True)
    td = sub.add_parser("topdown", help="manipulator-view training images with masks")
    td.add_argument("-o", "--out", required=True, type=Path)
    td.add_argument("-n", "--count", type=int, default=2000)
    opt.add_frame_size(td, "256x256", "image HEIGHTxWIDTH (default 256x256)")
    opt.deprecated(td, "--size", "frame_size", "--frame-size HxW")
    td.add_argument("--hard-negatives", type=float, default=0.0, metavar="P",
                    help="probability of adding non-cable line structures (bands, straight shadows, edges)")
    ob = sub.add_parser("oblique", help="mobile-robot test sequences with masks, depth, intrinsics, poses")
    ob.add_argument("-o", "--out", required=True, type=Path)
    ob.add_argument("--sequences", type=int, default=4)
    ob.add_argument("--frames", type=int, default=150)
    opt.add_frame_size(ob, "480x640", "frame HEIGHTxWIDTH (default 480x640, the D455's)")
    opt.add_workers(ob, "rendering sequences in parallel")
    for s in (td, ob):
        s.add_argument("--seed", type=int, default=2026)
        opt.add_force_quiet(s, "an existing output folder")
    return p


def generate_command(argv: Optional[List[str]]) -> int:
    from ascsw.data.io import write_oblique, write_topdown
    from ascsw.fsutil import atomic_dir
    from ascsw.progress import progress_bar

    args = build_parser().parse_args(argv)
    check_bounds(args, DATA_BOUNDS)
    if args.kind == "topdown":
        side = _square_side(args.frame_size)
        with atomic_dir(args.out, args.force) as tmp, progress_bar(args.count, "top-down images", args.quiet) as bar:
            write_topdown(tmp, args.count, args.seed, side, args.hard_negatives, progress=bar.update)
    else:
        h, w = parse_hw(args.frame_size, "--frame-size", RENDER_MAX_SIDE, MIN_RENDERED_SIDE, MAX_RENDERED_PIXELS,
                        RENDERED_PIXELS_WHY)
        total = args.sequences * args.frames
        with atomic_dir(args.out, args.force) as tmp, progress_bar(total, "oblique frames", args.quiet) as bar:
            write_oblique(tmp, args.sequences, args.frames, args.seed, width=w, height=h, progress=bar.update,
                          workers=max(1, args.workers))
    print(f"wrote {args.out}")
    return 0


def _square_side(text: str) -> int:
    """The top-down generator draws square images: one side, 32 to TOPDOWN_MAX_SIDE pixels."""
    from ascsw.errors import AscswError

    h, w = parse_hw(text, "--frame-size", TOPDOWN_MAX_SIDE)
    if h != w or h < 32:
        raise AscswError(f"--frame-size {text}: top-down images are square, 32 to {TOPDOWN_MAX_SIDE} pixels a side; "
                         "write e.g. 256x256")
    return h


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-data", generate_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
