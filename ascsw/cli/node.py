"""ascsw-node: the cable detector live on a ROS graph (ROS 1 with rospy, ROS 2 with rclpy).

Subscribes to colour, aligned depth and camera_info (realsense2_camera's topics by default); publishes the
mono8 cable mask on the colour frame's header, the obstacle points (PointCloud2, float32 x y z), an optional
rgb8 overlay, and diagnostic_msgs/DiagnosticArray on /diagnostics once a second. Parameters are flags or ROS
parameters (ROS 1: `_name:=value`; ROS 2: `--ros-args -p name:=value`); a flag wins. A bundle that cannot be
trusted, or an unknown backend or precision, ends the node with one message before anything subscribes.
SIGINT or SIGTERM stops it with a summary line.

Exit status: 0 stopped by a signal or by ROS shutdown; 1 a startup problem (one message).
"""
from __future__ import annotations

import argparse
import os
from typing import List, Optional, Tuple

from ascsw.cli._common import run_cli


def build_parser() -> argparse.ArgumentParser:
    from ascsw.runtime.node.params import add_flags

    p = argparse.ArgumentParser(prog="ascsw-node", description=__doc__, allow_abbrev=False,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--ros", type=int, choices=(1, 2), help="ROS generation (default: $ROS_VERSION, else whichever "
                   "of rospy or rclpy imports)")
    p.add_argument("--summary-json", metavar="FILE", help="also write the final statistics there when the node stops")
    add_flags(p)
    return p


def split_ros_args(argv: List[str]) -> Tuple[List[str], List[str]]:
    """(our arguments, ROS arguments): everything after --ros-args (ROS 2), and `name:=value` remappings (ROS 1)."""
    if "--ros-args" in argv:
        i = argv.index("--ros-args")
        ours, ros = argv[:i], argv[i + 1:]
    else:
        ours, ros = list(argv), []
    ros += [a for a in ours if ":=" in a]
    return [a for a in ours if ":=" not in a], ros


def ros_generation(asked: Optional[int]) -> int:
    from ascsw.errors import AscswError

    if asked:
        return asked
    env = os.environ.get("ROS_VERSION", "").strip()
    if env in ("1", "2"):
        return int(env)
    import importlib.util

    for generation, module in ((1, "rospy"), (2, "rclpy")):
        if importlib.util.find_spec(module) is not None:
            return generation
    raise AscswError("no ROS client library found (neither rospy nor rclpy imports): source your ROS setup.bash "
                     "first, or choose with --ros 1|2")


def node_command(argv: Optional[List[str]]) -> int:
    import sys

    ours, ros_args = split_ros_args(list(sys.argv[1:] if argv is None else argv))
    args = build_parser().parse_args(ours)
    if args.summary_json:  # again once ROS parameters are read: the bundle may be one (runtime/node/run.py)
        from ascsw.runtime.node.run import check_summary_path

        check_summary_path(args.summary_json, args.bundle)
    generation = ros_generation(args.ros)
    flags = {k: v for k, v in vars(args).items() if k not in ("ros", "summary_json")}
    if generation == 1:
        from ascsw.runtime.node.ros1 import run
    else:
        from ascsw.runtime.node.ros2 import run
    return run(flags, ros_args, summary_json=args.summary_json)


def main(argv: Optional[List[str]] = None) -> int:
    # the adapters install the node's own SIGINT/SIGTERM handlers (a summary line, then a clean stop)
    return run_cli("ascsw-node", node_command, argv)


if __name__ == "__main__":
    raise SystemExit(main())
