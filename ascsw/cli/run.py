"""ascsw-run: replay a ROS 1/2 bag, an image folder or a video through a bundle into a ROS 2 mcap bag.

Exit status: 0 every frame processed; 3 the output was written but some frames failed or lost their depth (each
named with its reason in summary.json); 1 the run as a whole failed (unreadable input, missing topic, unusable
bundle, no frame that could be processed), with one message and nothing written (an earlier output is kept, even
with --force).
"""
from __future__ import annotations

import argparse
from typing import List, Optional

from ascsw.cli import _options as opt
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
    opt.add_corpus(p, "replay a corpus (folders, globs or list files of recordings) into -o OUTDIR/bags/NAME, "
                   "resumable", "with --corpus: Ray tasks on the cluster at HOST:PORT or 'auto'")
    opt.add_workers(p, "--corpus")
    p.add_argument("--bundle", required=True, help="bundle folder from ascsw-export")
    p.add_argument("-o", "--out", required=True, help="output ROS 2 bag folder (mcap)")
    opt.add_colour_topic(p)
    p.add_argument("--depth-topic")
    p.add_argument("--info-topic")
    p.add_argument("--pair-tolerance", type=float, default=0.02,
                   help="largest colour/depth stamp difference that pairs (s; default 0.02)")
    p.add_argument("--require-depth", action="store_true", help="fail when the input has no depth")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"))
    opt.add_precision(p, several=False, default_help="the bundle's best for this machine")
    opt.add_backend(p, several=False, default_help="OpenVINO on a CPU when installed, else onnxruntime")
    opt.add_expect_sha256(p, "the bundle's manifest.json sha256; anything else is refused")
    opt.add_threads(p, "the backend's")
    opt.add_sw(p, both=False, match_distance=True)
    p.add_argument("--voxel", type=float, default=0.02, help="voxel leaf in metres (0: off)")
    p.add_argument("--height", type=float, help="camera height above the floor (m): points in the base frame")
    p.add_argument("--pitch", type=float, default=0.0, help="camera pitch down (degrees), with --height")
    p.add_argument("--constant-z", type=float, help="set every point's z (base frame), e.g. 0.05 for nav2")
    p.add_argument("--output-frame", default="base_link", help="frame_id of the points with --height (default base_link)")
    opt.deprecated(p, "--base-frame", "output_frame", "--output-frame FRAME")
    p.add_argument("--save-masks", action="store_true")
    p.add_argument("--save-overlays", action="store_true")
    opt.add_force_quiet(p, "an existing output")
    return p


def replay_command(argv: Optional[List[str]]) -> int:
    from ascsw.cli._common import EXIT_PARTIAL
    from ascsw.errors import AscswError
    from ascsw.fsutil import check_writable
    from ascsw.runtime import Pipeline
    from ascsw.runtime.io.sources import input_kind, open_source
    from ascsw.runtime.replay import replay

    args = build_parser().parse_args(argv)
    check_bounds(args, {**RUN_BOUNDS, **opt.sw_bounds()})  # every number that makes threads, processes or points
    if args.corpus or args.ray:
        from ascsw.cli._corpus import corpus_main

        return corpus_main("run", args, opt.corpus_sw(args.bundle, args) if args.sw == "on" else False)
    if not args.input:
        raise AscswError("give an INPUT recording, or --corpus SPEC ...")
    if args.constant_z is not None and args.height is None:
        raise AscswError("--constant-z is a base-frame height: give --height (and --pitch) too")
    if args.pitch and args.height is None:  # it would be ignored: points in the optical frame
        raise AscswError("--pitch is the camera's pitch above the floor: give --height too")
    opt.refuse_corpus_only(args)
    if not args.output_frame.strip():
        raise AscswError(f"--output-frame {args.output_frame!r}: a ROS frame_id names a frame; give one, "
                         "e.g. base_link")
    check_writable(args.out, args.force, inputs=[args.input, args.bundle])  # before any work
    is_bag = input_kind(args.input) == "bag"
    topics = [o for o, v in (("--colour-topic", args.colour_topic), ("--depth-topic", args.depth_topic),
                             ("--info-topic", args.info_topic)) if v]
    if topics and not is_bag:  # they had been ignored without a word
        raise AscswError(f"{topics[0]} names a topic of a bag; {args.input} is not one: drop it")
    bag_options = dict(colour_topic=args.colour_topic, depth_topic=args.depth_topic, info_topic=args.info_topic,
                       pair_tolerance=args.pair_tolerance) if is_bag else {}
    with open_source(args.input, **bag_options) as source:
        notes, camera_info = [], None
        if not source.has_depth:
            if args.require_depth:
                why = "; ".join(source.notes) or "name the topic with --depth-topic"
                raise AscswError(f"{args.input}: no depth found (no aligned depth topic / depth folder) and "
                                 f"--require-depth was given; {why}")
            if not source.depth_refused:  # a refused depth says why in the source's own note
                notes.append("no depth in the input: masks only, no obstacle points")
        else:
            k = args.intrinsics
            camera_info = {"k": [k[0], 0, k[2], 0, k[1], k[3], 0, 0, 1]} if k else source.camera_info()
            if camera_info is None:
                raise AscswError(f"{args.input}: depth but no camera_info; give --intrinsics FX FY CX CY")
        projector = _projector(args, source, camera_info)
        pipe = Pipeline.from_bundle(
            args.bundle, precision=args.precision, backend=args.backend, threads=args.threads,
            expect_sha256=args.expect_sha256, sw=args.sw == "on" and opt.sw_overrides(args), projector=projector)
        s = replay(source, pipe, args.out, force=args.force, save_masks=args.save_masks,
                   save_overlays=args.save_overlays, base_frame=args.output_frame, progress=not args.quiet, notes=notes,
                   inputs=[args.bundle], follow_camera_info=not args.intrinsics)
    print(f"wrote {args.out}: {s['frames']} frames, {s['processed']} processed, {s['failed']} failed, "
          f"{s['unpaired']} without paired depth, {s['depth_undecodable']} with undecodable depth, "
          f"{s['depth_mismatched']} with depth not matching the colour image or the intrinsics, "
          f"{s['frames_with_points']} clouds ({s['points']} points)")
    for note in s["notes"]:
        print(f"note: {note}")
    for stage, p in s["stages_ms"].items():
        print(f"  {stage:12s} p50 {p['median']:7.2f} ms   p99 {p['p99']:7.2f} ms")
    ahead = ", the network one frame ahead" if s["overlap"] else ""
    print(f"  pipeline {s['pipeline_fps']:.1f} FPS by its own time per frame, the replay {s['replay_fps']:.1f} FPS end to "
          f"end (decoding and writing included{ahead}) on {s['segmenter']}")
    for f in s["failures"][:5] + s["depth_failures"][:5]:
        print(f"  frame {f['index']}: {f['error']}")
    return 0 if s["complete"] else EXIT_PARTIAL  # a run that processed no frame raised: nothing written


def _projector(args, source, camera_info):
    """The projector from the intrinsics, a bad one named by where it came from (--intrinsics, or the bag's
    camera_info topic or the folder's sequence.json): the projector's own message names only the field. The
    other projector options were checked with the command's bounds, so what it refuses here is the intrinsics."""
    from ascsw.errors import AscswError
    from ascsw.runtime import DepthProjector

    if camera_info is None:
        return None
    if args.intrinsics:
        origin, fix = "--intrinsics " + " ".join(f"{v:g}" for v in args.intrinsics), "give the camera's FX FY CX CY"
    else:
        topic = getattr(source, "info_topic", None)
        origin = f"{args.input}: the camera_info on {topic}" if topic else f"{args.input}: the intrinsics in sequence.json"
        fix = "fix the recording's camera_info or give --intrinsics FX FY CX CY"
    try:
        return DepthProjector.from_camera_info(camera_info, voxel_size=args.voxel, height=args.height,
                                               pitch_deg=args.pitch, constant_z=args.constant_z)
    except AscswError as exc:
        raise AscswError(f"{origin}: {exc}; {fix}") from None


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-run", replay_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
