"""ascsw-bench: latency / FPS in the layout of the paper's edge table (Table II) and Table I.

On the device a profile names, rows are measured (power mode and clock state recorded). Elsewhere the host's
own measurement is reported, plus an estimate for the target, labelled "estimated" everywhere it appears.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import List, Optional

from ascsw.cli import _options as opt
from ascsw.cli._common import check_bounds, report_stem, run_cli, seconds_bound, threads_bound
from ascsw.runtime.sizes import MAX_RENDERED_PIXELS, MIN_RENDERED_SIDE, RENDERED_PIXELS_WHY, parse_hw

MAX_DURATION_S = 3600.0  # per configuration; the protocol's default is a few seconds


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-bench", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--profile", default="host", help="device profile name or .toml file")
    p.add_argument("--list-profiles", action="store_true")
    p.add_argument("--bundle", help="bundle folder (default: the default export, made on first use)")
    opt.add_precision(p, several=True, default_help="what the bundle and device support")
    p.add_argument("--sw", default="both", choices=("on", "off", "both"),
                   help="measure with the Sliding Window filter, without it, or both (default)")
    opt.add_backend(p, several=True, default_help="every one installed here, interleaved")
    opt.add_frame_size(p, "480x640", "camera frame HEIGHTxWIDTH (default 480x640; the network input is the bundle's)")
    opt.add_threads(p, "the profile's")
    p.add_argument("--duration", type=float, help="seconds of measurement per configuration (default: the profile's)")
    p.add_argument("--eval-json", help="ascsw-eval JSON whose mIoU fills Table I's Mean IoU column")
    opt.add_format(p, ("md", "csv", "json"))
    p.add_argument("-o", "--out", help="report file (.md/.csv/.json); JSON and SVG plot are written beside it")
    opt.add_force_quiet(p, "existing report files")
    return p


def benchmark_command(argv: Optional[List[str]]) -> int:
    from ascsw.bench import report as rep
    from ascsw.bench.run import run_bench
    from ascsw.errors import AscswError
    from ascsw.fsutil import atomic_file, check_writable
    from ascsw.profiles import list_profiles, load_profile

    args = build_parser().parse_args(argv)
    check_bounds(args, {"threads": threads_bound(), "duration": seconds_bound(MAX_DURATION_S)})
    if args.list_profiles:
        for name in list_profiles():
            p = load_profile(name)
            label = name + (f" ({', '.join(p.aliases)})" if p.aliases else "")
            print(f"{label:22s} {p.description}; precisions {', '.join(p.software.precisions)}; "
                  f"ONNX opset <= {p.software.max_onnx_opset}")
        return 0
    load_profile(args.profile)  # a mistyped profile fails before any work
    hw = parse_hw(args.frame_size, "--frame-size", min_side=MIN_RENDERED_SIDE,
                  max_pixels=MAX_RENDERED_PIXELS, why=RENDERED_PIXELS_WHY)  # its frames are rendered
    sw_modes = sorted(opt.sw_modes(args), reverse=True)  # with SW first, as the paper's table
    stem = report_stem(args.out, "bench-results", args.profile, (".md", ".json", ".csv"))
    outputs = {"md": stem.with_suffix(".md"), "json": stem.with_suffix(".json"), "csv": stem.with_suffix(".csv"),
               "svg": Path(f"{stem}_stages.svg")}
    for path in outputs.values():
        check_writable(path, args.force, inputs=[args.bundle, args.eval_json])
    if args.eval_json:  # a malformed (or hostile: 100,000 levels deep) file fails here, before the measurement
        from ascsw.bench.run import eval_mean_ious
        from ascsw.runtime.documents import check_input_file

        check_input_file(args.eval_json, "--eval-json")
        eval_mean_ious(args.eval_json)
    if args.backend and "openvino" in args.backend:
        from ascsw.runtime.sessions import openvino_available

        if not openvino_available():
            raise AscswError("--backend openvino needs the [openvino] extra: pip install 'ascsw[openvino]'")
    report = run_bench(args.profile, args.bundle, args.precision, sw_modes, hw, args.threads, args.duration,
                       args.quiet, args.eval_json, args.backend)
    texts = {"md": rep.markdown(report), "csv": rep.to_csv(report["rows"]),
             "json": json.dumps({**report, "mean_iou": [{"model": m, "sw": s, "mean_frame_cable_iou": v}
                                                        for (m, s), v in report["mean_iou"].items()]},
                               indent=2, default=str),
             "svg": rep.stage_svg(report["rows"], f"ascsw-bench {report['profile']}: median stage latency (ms)")}
    for kind, path in outputs.items():
        with atomic_file(path, force=args.force) as tmp:
            tmp.write_text(texts[kind])
    print(texts[args.format])
    if not args.quiet:
        print(f"wrote {', '.join(str(p) for p in outputs.values())}")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-bench", benchmark_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
