"""ascsw-run: replay a ROS 1/2 bag, an image folder or a video through a bundle into a ROS 2 mcap bag.

Exit status: 0 every frame processed; 3 the output was written but some frames failed or lost their depth (each
named with its reason in summary.json); 1 the run as a whole failed (unreadable input, missing topic, unusable
bundle), with one message and nothing written.
"""
from __future__ import annotations

import argparse
from typing import List, Optional

from ascsw.cli._common import Bound, check_bounds, run_cli, seconds_bound, threads_bound, workers_bound

RUN_BOUNDS = {"threads": threads_bound(), "workers": workers_bound(), "recording_timeout": seconds_bound(),
              "pair_tolerance": Bound(0.0, 10.0, integer=False, low_open=True, unit="seconds"),
              "voxel": Bound(1e-3, 10.0, integer=False, off=0.0, unit="metres"),
              "height": Bound(0.0, 100.0, integer=False, low_open=True, unit="metres"),
              "pitch": Bound(-90.0, 90.0, integer=False, unit="degrees"),
              "constant_z": Bound(-100.0, 100.0, integer=False, unit="metres"),
              "intrinsics": Bound(-1e6, 1e6, integer=False, unit="pixels")}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-run", description=__doc__)
    p.add_argument("input", nargs="?", help="ROS 1 .bag, ROS 2 bag (folder, .mcap or .db3), image folder, or video file")
    p.add_argument("--corpus", nargs="+", metavar="SPEC", help="replay a corpus (folders, globs or list files of "
                   "recordings) into -o OUTDIR/bags/NAME, resumable")
    p.add_argument("--workers", type=int, default=1, help="with --corpus: local processes")
    p.add_argument("--recording-timeout", type=float, metavar="SECONDS",
                   help="with --corpus: a recording taking longer is stopped and reported failed (default: none)")
    p.add_argument("--ray", metavar="ADDRESS", help="with --corpus: Ray tasks on the cluster at HOST:PORT or 'auto'")
    p.add_argument("--bundle", required=True, help="bundle folder from ascsw-export")
    p.add_argument("-o", "--out", required=True, help="output ROS 2 bag folder (mcap)")
    p.add_argument("--colour-topic", "--color-topic", dest="colour_topic")
    p.add_argument("--depth-topic")
    p.add_argument("--info-topic")
    p.add_argument("--pair-tolerance", type=float, default=0.02, help="max colour/depth stamp difference (s)")
    p.add_argument("--require-depth", action="store_true", help="fail when the input has no depth")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"))
    p.add_argument("--precision", default="auto", help="auto, fp32, fp16 or int8")
    p.add_argument("--backend", default="auto", help="auto, onnxruntime or openvino")
    p.add_argument("--expect-sha256", metavar="SHA256", help="the bundle's manifest.json sha256; anything else is refused")
    p.add_argument("--threads", type=int)
    p.add_argument("--no-sw", action="store_true", help="skip the Sliding Window filter")
    p.add_argument("--sw-window", type=int, help="default: the bundle's recommended value, else the paper's 55")
    p.add_argument("--sw-tolerance", type=int, help="default: the bundle's recommended value, else the paper's 10")
    p.add_argument("--sw-kernel", type=int, nargs=2, metavar=("ROWS", "COLS"), help="default: recommended, else 1 1")
    p.add_argument("--voxel", type=float, default=0.02, help="voxel leaf in metres (0: off)")
    p.add_argument("--height", type=float, help="camera height above the floor (m): points in the base frame")
    p.add_argument("--pitch", type=float, default=0.0, help="camera pitch down (degrees), with --height")
    p.add_argument("--constant-z", type=float, help="set every point's z (base frame), e.g. 0.05 for nav2")
    p.add_argument("--base-frame", default="base_link")
    p.add_argument("--save-masks", action="store_true")
    p.add_argument("--save-overlays", action="store_true")
    p.add_argument("--force", action="store_true", help="replace an existing output")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def body(argv: Optional[List[str]]) -> int:
    from ascsw.cli._common import EXIT_PARTIAL
    from ascsw.errors import AscswError
    from ascsw.fsutil import check_writable
    from ascsw.runtime import Pipeline
    from ascsw.runtime.io.sources import input_kind, open_source
    from ascsw.runtime.replay import replay

    args = build_parser().parse_args(argv)
    check_bounds(args, RUN_BOUNDS)  # every number that makes threads, processes or points, before any work
    if args.corpus or args.ray:
        from ascsw.cli._corpus import corpus_main

        overrides = {k: v for k, v in (("window", args.sw_window), ("tolerance", args.sw_tolerance),
                                       ("kernel", tuple(args.sw_kernel) if args.sw_kernel else None)) if v is not None}
        sw = None
        if overrides:
            from ascsw.runtime.bundle import Bundle

            sw = Bundle(args.bundle).manifest.metadata.sw_settings.replace(**overrides).filter_options()
        return corpus_main("run", args, sw)
    if not args.input:
        raise AscswError("give an INPUT recording, or --corpus SPEC ...")
    if args.constant_z is not None and args.height is None:
        raise AscswError("--constant-z is a base-frame height: give --height (and --pitch) too")
    check_writable(args.out, args.force, inputs=[args.input, args.bundle])  # before any work
    bag_options = dict(colour_topic=args.colour_topic, depth_topic=args.depth_topic, info_topic=args.info_topic,
                       pair_tolerance=args.pair_tolerance) if input_kind(args.input) == "bag" else {}
    with open_source(args.input, **bag_options) as source:
        notes, camera_info = [], None
        if not source.has_depth:
            if args.require_depth:
                raise AscswError(f"{args.input}: no depth found (no aligned depth topic / depth folder) and "
                                 "--require-depth was given; name the topic with --depth-topic")
            notes.append("no depth in the input: masks only, no obstacle points")
        else:
            k = args.intrinsics
            camera_info = {"k": [k[0], 0, k[2], 0, k[1], k[3], 0, 0, 1]} if k else source.camera_info()
            if camera_info is None:
                raise AscswError(f"{args.input}: depth but no camera_info; give --intrinsics FX FY CX CY")
        overrides = {"window": args.sw_window, "tolerance": args.sw_tolerance,
                     "kernel": tuple(args.sw_kernel) if args.sw_kernel else None}
        pipe = Pipeline.from_bundle(
            args.bundle, precision=args.precision, backend=args.backend, threads=args.threads,
            expect_sha256=args.expect_sha256, sw=False if args.no_sw else {k: v for k, v in overrides.items() if v is not None},
            camera_info=camera_info, voxel_size=args.voxel, height=args.height, pitch_deg=args.pitch,
            constant_z=args.constant_z)
        s = replay(source, pipe, args.out, force=args.force, save_masks=args.save_masks,
                   save_overlays=args.save_overlays, base_frame=args.base_frame, progress=not args.quiet, notes=notes,
                   inputs=[args.bundle])
    print(f"wrote {args.out}: {s['frames']} frames, {s['processed']} processed, {s['failed']} failed, "
          f"{s['unpaired']} without paired depth, {s['depth_failed']} with undecodable depth, "
          f"{s['frames_with_points']} clouds ({s['points']} points)")
    for note in s["notes"]:
        print(f"note: {note}")
    for stage, p in s["stages_ms"].items():
        print(f"  {stage:12s} p50 {p['median']:7.2f} ms   p99 {p['p99']:7.2f} ms")
    print(f"  pipeline {s['pipeline_fps']:.1f} FPS on {s['segmenter']}")
    for f in s["failures"][:5] + s["depth_failures"][:5]:
        print(f"  frame {f['index']}: {f['error']}")
    if not s["processed"]:
        print("no frame could be processed (see summary.json)")
        return 1
    return 0 if s["complete"] else EXIT_PARTIAL


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-run", body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
