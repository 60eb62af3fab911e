"""ascsw-eval: cable IoU and 2-class mIoU with and without SW on labelled sequences, in temporal order.

Default data: the synthetic oblique test sequences (rendered once into the cache). Default models: the
bundled checkpoints (with torch) or the default export (without). Also prints the cross-view table (trained
top-down, tested oblique: the paper's Table III) and, with --sweep, the SW parameter sweep and its plot.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any, Dict, List, Optional

from ascsw.cli._common import check_bounds, run_cli, seconds_bound, workers_bound


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bundle", action="append", default=[], help="bundle folder (repeatable)")
    p.add_argument("--precision", default="auto", help="artifact precision for --bundle (auto, fp32, int8, fp16)")
    p.add_argument("--backend", default="auto", help="inference backend for --bundle (auto, onnxruntime, openvino): "
                   "measure accuracy on the path that will run")
    p.add_argument("--checkpoint", action="append", default=[], help="checkpoint file or bundled name (repeatable)")
    p.add_argument("--data", help="labelled sequence folder(s), rgb/ + mask/ per sequence, or a bag with a label "
                   "topic (default: the synthetic oblique test sequences)")
    p.add_argument("--mask-topic", help="for a bag: the topic holding the label masks (nonzero = cable)")
    p.add_argument("--colour-topic", help="for a bag: the colour topic (default: found by RealSense naming)")
    p.add_argument("--sw", default="both", choices=("on", "off", "both"))
    p.add_argument("--sw-window", type=int, help="default: the model's recommended value, else the paper's 55")
    p.add_argument("--sw-tolerance", type=int, help="default: the model's recommended value, else the paper's 10")
    p.add_argument("--sw-kernel", type=int, nargs=2, metavar=("ROWS", "COLS"), help="default: recommended, else 1 1")
    p.add_argument("--paper-sw", action="store_true", help="use the paper's SW settings (55, 10, (1, 1))")
    p.add_argument("--sweep", action="store_true", help="also sweep SW window x tolerance x kernel, with a plot")
    p.add_argument("--sweep-match-distance", type=float, nargs="+", metavar="PX",
                   help="also sweep the SW match distance over these values, in pixels (default: the filter's "
                        "0.05 x mask diagonal only)")
    p.add_argument("--sw-match-distance", type=float, help="default: the model's recommended value, else "
                   "0.05 x the mask diagonal")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes for the sweep and the corpus")
    p.add_argument("--corpus", nargs="+", metavar="SPEC", help="evaluate a corpus: folders, globs or list files of bags "
                   "and labelled sequence folders (needs --bundle and -o OUTDIR; resumable)")
    p.add_argument("--recording-timeout", type=float, metavar="SECONDS",
                   help="with --corpus: a recording taking longer is stopped and reported failed (default: none)")
    p.add_argument("--ray", metavar="ADDRESS", help="with --corpus: run each recording as a Ray task on the cluster at "
                   "HOST:PORT ('auto': the one this machine joined); with --sweep: the sweep's points, in chunks; "
                   "needs the [cluster] extra")
    p.add_argument("--format", default="md", choices=("md", "json"))
    p.add_argument("-o", "--out", help="write the report here (the sweep plot goes beside it)")
    p.add_argument("--force", action="store_true")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def body(argv: Optional[List[str]]) -> int:
    from ascsw.cli._corpus import corpus_main
    from ascsw.errors import AscswError
    from ascsw.evaluation.job import EvalOptions, run_evaluation
    from ascsw.evaluation.report import markdown
    from ascsw.fsutil import atomic_file, check_writable

    args = build_parser().parse_args(argv)
    check_bounds(args, {"workers": workers_bound(), "recording_timeout": seconds_bound()})
    overrides = {k: v for k, v in (("window", args.sw_window), ("tolerance", args.sw_tolerance),
                                   ("match_distance", args.sw_match_distance),
                                   ("kernel", tuple(args.sw_kernel) if args.sw_kernel else None)) if v is not None}
    if args.corpus:
        return corpus_main("eval", args, _corpus_sw(args, overrides))
    if args.ray and not args.sweep:
        raise AscswError("--ray goes with --corpus SPEC ... or --sweep")
    if args.out:
        check_writable(args.out, args.force)
    opts = EvalOptions(data=args.data, bundles=args.bundle, checkpoints=args.checkpoint, precision=args.precision,
                       backend=args.backend, mask_topic=args.mask_topic, colour_topic=args.colour_topic,
                       sw_modes={"on": [True], "off": [False], "both": [False, True]}[args.sw],
                       sw_overrides=overrides, paper_sw=args.paper_sw, sweep=args.sweep,
                       sweep_match_distances=args.sweep_match_distance, workers=args.workers,
                       ray_address=args.ray, plot_stem=Path(args.out).with_suffix("") if args.out else None,
                       quiet=args.quiet)
    report = run_evaluation(opts)
    text = json.dumps(report, indent=2) if args.format == "json" else markdown(report)
    if args.out:
        with atomic_file(args.out, force=args.force) as tmp:
            tmp.write_text(text)
    print(text)
    return 0


def _corpus_sw(args, overrides) -> Dict[str, Any]:
    """A corpus is scored with the bundle's recommended SW (or the paper's), overrides on top."""
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.contract import PAPER_SW

    base = PAPER_SW if args.paper_sw else Bundle(args.bundle[0]).manifest.metadata.sw_settings if len(args.bundle) == 1 \
        else PAPER_SW
    return base.replace(**overrides).filter_options()


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-eval", body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
