"""ascsw-run: replay a ROS 1/2 bag, an image folder or a video through a bundle into a ROS 2 mcap bag."""
from __future__ import annotations

import argparse
from typing import List, Optional

from ascsw.cli._common import run_cli


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-run", description=__doc__)
    p.add_argument("input", help="ROS 1 .bag, ROS 2 bag (folder, .mcap or .db3), image folder, or video file")
    p.add_argument("--bundle", required=True, help="bundle folder from ascsw-export")
    p.add_argument("-o", "--out", required=True, help="output ROS 2 bag folder (mcap)")
    p.add_argument("--colour-topic", "--color-topic", dest="colour_topic")
    p.add_argument("--depth-topic")
    p.add_argument("--info-topic")
    p.add_argument("--pair-tolerance", type=float, default=0.02, help="max colour/depth stamp difference (s)")
    p.add_argument("--require-depth", action="store_true", help="fail when the input has no depth")
    p.add_argument("--intrinsics", nargs=4, type=float, metavar=("FX", "FY", "CX", "CY"))
    p.add_argument("--precision", default="auto", help="auto, fp32, fp16 or int8")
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
    from ascsw.errors import AscswError
    from ascsw.runtime import Pipeline, SlidingWindowFilter
    from ascsw.runtime.pipeline import sw_parameters
    from ascsw.runtime.replay import replay

    args = build_parser().parse_args(argv)
    if args.constant_z is not None and args.height is None:
        raise AscswError("--constant-z is a base-frame height: give --height (and --pitch) too")
    pipe = Pipeline.from_bundle(args.bundle, precision=args.precision, threads=args.threads, sw=False)
    if not args.no_sw:
        params = sw_parameters(pipe.segmenter.metadata)
        for key, value in (("window", args.sw_window), ("tolerance", args.sw_tolerance), ("kernel", args.sw_kernel)):
            if value is not None:
                params[key] = tuple(value) if key == "kernel" else value
        pipe.sw = SlidingWindowFilter(**params)
    projector_options = {"voxel_size": args.voxel, "height": args.height, "pitch_deg": args.pitch,
                         "constant_z": args.constant_z}
    bag_options = dict(colour_topic=args.colour_topic, depth_topic=args.depth_topic, info_topic=args.info_topic,
                       pair_tolerance=args.pair_tolerance) if _is_bag_like(args.input) else {}
    s = replay(args.input, pipe, args.out, force=args.force, require_depth=args.require_depth,
               save_masks=args.save_masks, save_overlays=args.save_overlays, projector_options=projector_options,
               intrinsics=args.intrinsics, base_frame=args.base_frame, progress=not args.quiet, **bag_options)
    print(f"wrote {args.out}: {s['frames']} frames, {s['processed']} processed, {s['failed']} failed, "
          f"{s['unpaired']} without paired depth, {s['frames_with_points']} clouds ({s['points']} points)")
    for note in s["notes"]:
        print(f"note: {note}")
    for stage, p in s["stages_ms"].items():
        print(f"  {stage:12s} p50 {p['median']:7.2f} ms   p99 {p['p99']:7.2f} ms")
    print(f"  pipeline {s['pipeline_fps']:.1f} FPS on {s['segmenter']}")
    for f in s["failures"][:5]:
        print(f"  failed frame {f['index']}: {f['error']}")
    return 0 if s["processed"] else 1


def _is_bag_like(path: str) -> bool:
    from pathlib import Path

    from ascsw.runtime.io.sources import IMAGE_EXTS, VIDEO_EXTS

    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file() or any(p.glob("*.mcap")) or any(p.glob("*.db3"))
    return p.suffix.lower() not in VIDEO_EXTS + IMAGE_EXTS


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-run", body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
