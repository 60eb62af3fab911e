"""ascsw-export: checkpoint -> ONNX / TorchScript / torch.export, fp16, int8; parity-verified bundle.

With no checkpoint it exports the bundled `ascnet`; with no profile, the `host` profile.
`ascsw-export --verify BUNDLE` re-checks a bundle's hashes and parity with the project's tolerances (exit 0: every
checked artifact passed; 1: a failure, or nothing could be checked). Without torch the ONNX artifacts are checked
and the TorchScript / torch.export ones listed as not checked. `--expect-sha256` pins the manifest itself.
"""
from __future__ import annotations

import argparse
import shlex
import sys
from typing import List, Optional

from ascsw.cli import _options as opt
from ascsw.cli._common import Bound, check_bounds, require_export_extra, run_cli
from ascsw.runtime.contract import FORMATS, RESIZE_POLICIES
from ascsw.runtime.sizes import parse_network_size

MAX_LISTED_PROBLEMS = 20  # --verify names the first ones and counts the rest (a damaged manifest can list thousands)
EXPORT_BOUNDS = {"calib_frames": Bound(1, 1024, why="each frame is held in memory"),
                 "parity_frames": Bound(16, 256, why="the frames are stored in the bundle's parity reference"),
                 "opset": Bound(7, 30)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-export", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", nargs="?", help="checkpoint file or bundled name (default: bundled ascnet)")
    p.add_argument("-o", "--out", help="bundle folder to write")
    p.add_argument("--verify", metavar="BUNDLE", help="verify an existing bundle instead of exporting")
    opt.add_expect_sha256(p, "with --verify: the manifest.json sha256 the bundle must have (what your robot's "
                          "config pins); anything else fails")
    p.add_argument("--profile", default="host", help="device profile (host, orin-nano, orin-nano-4gb, tx1) or .toml")
    p.add_argument("--formats", nargs="+", action=opt.Several, allowed=FORMATS, noun="format", metavar="FORMAT",
                   help=f"{', '.join(FORMATS)}, space or comma separated (default: the profile's)")
    opt.add_precision(p, several=True, default_help="the profile's")
    p.add_argument("--opset", type=int, help="ONNX opset (default: the profile's highest, 18 with the new exporter)")
    opt.add_input_size(p, "the operating point ascsw-frontier chose for the profile, else the checkpoint's")
    p.add_argument("--resize", choices=RESIZE_POLICIES, help="how frames are fitted to the input "
                   "(default: the checkpoint's, stretch)")
    p.add_argument("--dynamic-batch", action="store_true", help="export a dynamic batch dimension")
    p.add_argument("--calib", help="calibration frames: image folder, ROS bag, or 'synthetic' (default)")
    p.add_argument("--calib-method", default="minmax", help="minmax, entropy or percentile")
    p.add_argument("--calib-frames", type=int, default=64)
    p.add_argument("--keep-fp32", nargs="+", default=[], metavar="NODE", help="nodes to leave in fp32 in the int8 graph")
    p.add_argument("--int8-report", action="store_true", help="write the per-node int8 sensitivity report "
                   "(parity/int8_sensitivity.md; always written when int8 misses its tolerance)")
    p.add_argument("--no-auto-fallback", action="store_true",
                   help="when int8 misses its tolerance, do not retry it with one more node in fp32 each try (up to four: "
                        "the int8 report's most sensitive first)")
    p.add_argument("--parity-data", help="frames for parity: image folder (with masks/ for IoU) or 'synthetic'")
    p.add_argument("--parity-frames", type=int, default=16)
    p.add_argument("--tol", nargs="+", default=[], metavar="PRECISION.MEASURE=VALUE",
                   help="override a parity tolerance, e.g. int8.mask_iou_min=0.9 (export and --verify)")
    p.add_argument("--archive", action="store_true", help="also write DIR.tar.gz")
    opt.add_force_quiet(p, "an existing output")
    return p


def _overrides(items: List[str]) -> dict:
    import math

    from ascsw.errors import AscswError
    from ascsw.export.parity import DEFAULT_TOLERANCES

    out = {}
    for item in items:
        key, _, value = item.partition("=")
        precision, _, measure = key.partition(".")
        if precision not in DEFAULT_TOLERANCES or measure not in DEFAULT_TOLERANCES[precision] or not value:
            valid = ", ".join(f"{p}.{m}" for p, t in DEFAULT_TOLERANCES.items() for m in t)
            raise AscswError(f"--tol {item!r}: write PRECISION.MEASURE=VALUE with one of {valid}")
        try:
            out[key] = float(value)
        except ValueError:
            raise AscswError(f"--tol {item!r}: {value!r} is not a number") from None
        if not math.isfinite(out[key]):
            raise AscswError(f"--tol {item!r}: the tolerance must be a finite number")
        if out[key] < 0:  # a negative minimum is a typo for 0, which accepts anything; a maximum below 0 is no bound
            why = "a minimum of 0 already accepts any value" if measure.endswith("_min") else "a maximum is a bound >= 0"
            raise AscswError(f"--tol {item!r}: a tolerance is at least 0 ({why})")
    return out


def say_overrides(overrides: dict) -> None:
    """Each tolerance the command line changed, beside the project's, so a CI log shows a loosened check for what
    it is (with -q too)."""
    from ascsw.export.parity import DEFAULT_TOLERANCES

    for key, value in overrides.items():
        precision, measure = key.split(".", 1)
        default = DEFAULT_TOLERANCES[precision][measure]
        looser = value < default if measure.endswith("_min") else value > default
        print(f"tolerance from --tol: {key} = {value!r} (the project's {default!r}; "
              f"{'looser' if looser else 'stricter' if value != default else 'the same'})")


VERIFY_OPTIONS = {"verify", "tol", "expect_sha256", "quiet"}  # what --verify reads; the rest are the export's


def _refuse_export_options(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """--verify checks a bundle as it is: an export option beside it (-o, --formats, a checkpoint) would be silently
    ignored, and a CI job that meant to export and check would only check."""
    from ascsw.errors import AscswError

    given = {}  # dest -> the option's name, once per dest (an alias shares its dest)
    for a in parser._actions:
        if a.dest not in VERIFY_OPTIONS | {"help"} and getattr(args, a.dest, None) != a.default:
            given.setdefault(a.dest, a.option_strings[-1] if a.option_strings else a.dest.upper())
    if given:
        one = len(given) == 1
        raise AscswError(f"--verify checks an existing bundle; {', '.join(given.values())} "
                         f"{'belongs' if one else 'belong'} to exporting: drop {'it' if one else 'them'}, or export "
                         "first and then run --verify on the bundle")


def export_command(argv: Optional[List[str]]) -> int:
    from ascsw.errors import AscswError

    parser = build_parser()
    args = parser.parse_args(argv)
    check_bounds(args, EXPORT_BOUNDS)

    input_size = parse_network_size(args.input_size) if args.input_size else None
    overrides = _overrides(args.tol)
    if args.verify:
        _refuse_export_options(parser, args)
        return verify_main(args.verify, overrides, args.expect_sha256)
    if args.expect_sha256:
        raise AscswError("--expect-sha256 goes with --verify BUNDLE")
    require_export_extra("exporting (--verify of ONNX artifacts works without it)")
    from ascsw.export.build import build
    from ascsw.export.options import ExportOptions

    if not args.out:
        raise AscswError("-o/--out DIR is required: the bundle folder to write")
    opts = ExportOptions(
        checkpoint=args.checkpoint, out=args.out, profile=args.profile, formats=args.formats,
        precisions=args.precision, opset=args.opset,
        input_size=input_size, resize=args.resize,
        dynamic_batch=args.dynamic_batch, calib=args.calib, calib_method=args.calib_method,
        calib_frames=args.calib_frames, keep_fp32=args.keep_fp32, parity_data=args.parity_data,
        parity_frames=args.parity_frames, auto_fallback=not args.no_auto_fallback, int8_report=args.int8_report, archive=args.archive, force=args.force, quiet=args.quiet,
        command=" ".join(shlex.quote(a) for a in ["ascsw-export"] + list(sys.argv[1:] if argv is None else argv)))
    opts.tolerance_overrides = overrides
    say_overrides(overrides)
    manifest = build(opts)
    print(f"wrote {args.out} (profile {manifest.profile}, {manifest.extra['timings_s']['total']:.0f} s)")
    for a in manifest.artifacts:
        p = a.parity.result.measures if a.parity.result is not None else {}
        extra = f", cable IoU {p['cable_iou']:.3f} (drop {p['cable_iou_drop']:+.3f})" if "cable_iou" in p else ""
        print(f"  {a.file:18s} {a.format:12s} {a.precision:5s} mask agreement {100 * p.get('mask_agreement', 0):.2f}%, "
              f"mask IoU {p.get('mask_iou', 0):.4f}{extra}: {'pass' if a.parity.passed else 'FAIL'}")
    if not manifest.parity.passed:
        for f in manifest.parity.failures:
            print(f"parity failure: {f}", file=sys.stderr)
        advice = manifest.extra.get("int8_keep_fp32_suggestion")
        if advice:
            print(f"int8 is outside its tolerance: try `--keep-fp32 {' '.join(advice)}` or loosen --tol", file=sys.stderr)
        print(f"the bundle was written with its failures recorded: {args.out}/parity/parity.md", file=sys.stderr)
        return 1
    return 0


def verify_main(path: str, overrides: dict, expect_sha256: Optional[str]) -> int:
    from ascsw.export.verify import expect_sha256_arg, verify

    say_overrides(overrides)
    report = verify(path, tolerance_overrides=overrides, expect_sha256=expect_sha256_arg(expect_sha256))
    print(f"verify {path} (manifest sha256 {report.manifest_sha256}): reference {report.note}")
    for r in report.results:
        m = r["measures"]
        print(f"  {r['file']:18s} {r['precision']:5s} {r['backend']}/{r['device']} ({r['inference_precision']}): "
              f"logits max abs {m['logits_max_abs']:.3g}, mask agreement {100 * m['mask_agreement']:.3f}%, "
              f"mask IoU {m['mask_iou']:.4f}: {'pass' if r['passed'] else 'FAIL'}")
    for line in report.skipped:
        print(f"  {line}")
    for line in report.warnings:
        print(f"  warning: {line}")
    for msg in report.problems[:MAX_LISTED_PROBLEMS]:
        print(f"  {msg}", file=sys.stderr)
    if len(report.problems) > MAX_LISTED_PROBLEMS:
        print(f"  ... and {len(report.problems) - MAX_LISTED_PROBLEMS} more problems ({len(report.problems)} in all)",
              file=sys.stderr)
    print("verify: " + ("passed" if report.ok else "FAILED"))
    return 0 if report.ok else 1


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-export", export_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
