"""The node's parameters: one table for both ROS generations, given as flags or as ROS parameters.

Every parameter is a flag of ``ascsw-node`` (``--pair-tolerance 0.02``) and a ROS parameter in each generation's
own syntax (ROS 1: ``_pair_tolerance:=0.02`` or ``<param name="pair_tolerance" .../>`` in a launch file, read as
the private ``~pair_tolerance``; ROS 2: ``--ros-args -p pair_tolerance:=0.02`` or a parameters YAML). A flag wins
over a ROS parameter, which wins over the table's default. Topic defaults follow realsense2_camera's naming in
each generation. ROS parameters have no "unset", so 0, "" and false mean "not given" where the help says so.

Values are validated once, here, before the node loads anything, with one message naming the parameter in
both spellings (``--voxel`` / ``voxel``).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import re
from typing import Any, Callable, Dict, List, Optional, Tuple

from ascsw.errors import AscswError
from ascsw.runtime.contract import AUTO, BACKEND_CHOICES, PRECISION_CHOICES
from ascsw.runtime.limits import max_threads

# the bound on every number that creates resources (threads): the runtime's own (4 per core of the machine the node
# runs on, at least 16), which Pipeline.from_bundle would apply after the parameters had passed a looser one
MAX_THREADS = max_threads()
_ROS_NAME = re.compile(r"^[~/]?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")
_MISSING = object()


@dataclasses.dataclass(frozen=True)
class Param:
    name: str
    kind: type
    default: Any
    help: str
    ros1: Any = _MISSING  # the default in ROS 1, where it differs (topics)
    ros2: Any = _MISSING

    def default_for(self, ros: int) -> Any:
        value = self.ros1 if ros == 1 else self.ros2
        return self.default if value is _MISSING else value

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")


def _realsense(ros1: str, ros2: str) -> Dict[str, str]:
    return {"ros1": ros1, "ros2": ros2}


PARAMS: Tuple[Param, ...] = (
    Param("bundle", str, "", "bundle folder from ascsw-export (required)"),
    Param("expect_sha256", str, "", "the bundle's manifest.json sha256; any other bundle is refused ('': not pinned)"),
    Param("precision", str, AUTO, f"artifact precision: {', '.join(PRECISION_CHOICES)}"),
    Param("backend", str, AUTO, f"inference backend: {', '.join(BACKEND_CHOICES)}"),
    Param("threads", int, 0, f"inference threads (0: the backend's default; at most {MAX_THREADS})"),
    Param("sw", bool, True, "run the Sliding Window filter with the bundle's recommended setting"),
    Param("colour_topic", str, "", "colour Image topic",
          **_realsense("/camera/color/image_raw", "/camera/camera/color/image_raw")),
    Param("depth_topic", str, "", "aligned depth Image topic ('': none, masks only)",
          **_realsense("/camera/aligned_depth_to_color/image_raw", "/camera/camera/aligned_depth_to_color/image_raw")),
    Param("info_topic", str, "", "CameraInfo of the aligned depth (the colour camera's intrinsics)",
          **_realsense("/camera/aligned_depth_to_color/camera_info",
                       "/camera/camera/aligned_depth_to_color/camera_info")),
    Param("mask_topic", str, "/ascsw/cable_mask", "mono8 cable mask (0/255) on the colour frame's header"),
    Param("points_topic", str, "/ascsw/cable_points", "PointCloud2 of float32 x, y, z obstacle points"),
    Param("overlay_topic", str, "/ascsw/overlay", "rgb8 overlay of the mask on the colour frame (with overlay)"),
    Param("overlay", bool, False, "also publish the overlay"),
    Param("pair_tolerance", float, 0.02, "largest colour/depth stamp difference that pairs (s)"),
    Param("voxel", float, 0.02, "voxel leaf of the obstacle points in metres (0: every pixel)"),
    Param("height", float, 0.0, "camera height above the floor in metres: points in output_frame (0: optical frame)"),
    Param("pitch", float, 0.0, "camera pitch down in degrees, with height"),
    Param("extrinsic", str, "", "camera -> output_frame transform, 16 numbers row-major (instead of height/pitch)"),
    Param("constant_z", float, float("nan"), "set every point's z in output_frame, e.g. 0.05 for nav2 (nan: off)"),
    Param("output_frame", str, "base_link", "frame_id of the points when height/pitch or extrinsic is given"),
)
BY_NAME = {p.name: p for p in PARAMS}


@dataclasses.dataclass(frozen=True)
class NodeSettings:
    """The validated parameters. ``extrinsic`` is None or 16 floats; ``constant_z`` None when off."""

    bundle: str
    expect_sha256: Optional[str]
    precision: str
    backend: str
    threads: Optional[int]
    sw: bool
    colour_topic: str
    depth_topic: Optional[str]
    info_topic: str
    mask_topic: str
    points_topic: str
    overlay_topic: str
    overlay: bool
    pair_tolerance: float
    voxel: float
    height: Optional[float]
    pitch: float
    extrinsic: Optional[Tuple[float, ...]]
    constant_z: Optional[float]
    output_frame: str

    @property
    def in_output_frame(self) -> bool:
        return self.height is not None or self.extrinsic is not None

    def projector_options(self) -> Dict[str, Any]:
        import numpy as np

        return {"voxel_size": self.voxel, "height": self.height, "pitch_deg": self.pitch if self.height else None,
                "extrinsic": None if self.extrinsic is None else np.array(self.extrinsic, np.float64).reshape(4, 4),
                "constant_z": self.constant_z}

    def describe(self) -> List[Tuple[str, str]]:
        return [(f.name, str(getattr(self, f.name))) for f in dataclasses.fields(self)]


def add_flags(parser: argparse.ArgumentParser) -> None:
    """Every parameter as a flag (default None: "not given", so a ROS parameter can fill it)."""
    for p in PARAMS:
        if p.kind is bool:  # the CLI dialect's on|off (ascsw.cli._options); a bare flag means on
            parser.add_argument(p.flag, dest=p.name, default=None, nargs="?", const="on", choices=("on", "off"),
                                help=f"{p.help} (default: {'on' if p.default else 'off'})")
        else:
            shown = p.default if p.ros1 is _MISSING else f"ROS 1 {p.ros1}, ROS 2 {p.ros2}"
            parser.add_argument(p.flag, dest=p.name, type=p.kind, default=None,
                                help=f"{p.help} (default: {shown!s})")


def resolve(ros: int, flags: Dict[str, Any], ros_param: Callable[[str, Any], Any]) -> NodeSettings:
    """Flag, else ROS parameter, else the table's default for this ROS generation; then validated. Every
    parameter is read (in ROS 2: declared) even when a flag gives it, so that the ROS tools list them all."""
    values = {}
    for p in PARAMS:
        from_ros = ros_param(p.name, p.default_for(ros))
        given = flags.get(p.name)
        values[p.name] = given if given is not None else from_ros
    return validate(values, ros)


def _bad(name: str, text: str) -> AscswError:
    return AscswError(f"parameter {BY_NAME[name].flag} / {name}: {text}")


def _typed(name: str, value: Any) -> Any:
    kind = BY_NAME[name].kind
    if kind is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "on", "off"):
            return value.lower() in ("true", "1", "on")
        raise _bad(name, f"must be true or false (on or off), got {value!r}")
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise _bad(name, f"must be an integer, got {value!r}")
        try:
            f = float(value)
        except ValueError:
            raise _bad(name, f"must be an integer, got {value!r}") from None
        if not math.isfinite(f) or f != int(f):
            raise _bad(name, f"must be an integer, got {value!r}")
        return int(f)
    if kind is float:
        if isinstance(value, bool):
            raise _bad(name, f"must be a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise _bad(name, f"must be a number, got {value!r}") from None
    return "" if value is None else str(value)


def validate(raw: Dict[str, Any], ros: int = 1) -> NodeSettings:
    """Typed and checked settings; a parameter missing from ``raw`` takes its default in ROS generation ``ros``."""

    v = {name: _typed(name, raw.get(name, p.default_for(ros))) for name, p in BY_NAME.items()}
    if not v["bundle"]:
        raise _bad("bundle", "give the bundle folder from ascsw-export")
    sha = v["expect_sha256"].strip().lower()
    if sha and not re.fullmatch(r"[0-9a-f]{64}", sha):
        raise _bad("expect_sha256", f"{v['expect_sha256']!r} is not a sha256 (64 hex digits)")
    for name, choices in (("precision", PRECISION_CHOICES), ("backend", BACKEND_CHOICES)):
        if v[name] not in choices:
            raise _bad(name, f"{v[name]!r} is not one of {', '.join(choices)}")
    if not 0 <= v["threads"] <= MAX_THREADS:
        raise _bad("threads", f"{v['threads']} must be between 0 (the backend's default) and {MAX_THREADS}")
    for name in ("colour_topic", "info_topic", "mask_topic", "points_topic", "overlay_topic", "depth_topic"):
        if (v[name] or name != "depth_topic") and not _ROS_NAME.match(v[name]):
            raise _bad(name, f"{v[name]!r} is not a ROS topic name")
    outputs = [v["mask_topic"], v["points_topic"]] + ([v["overlay_topic"]] if v["overlay"] else [])
    if len(set(outputs)) != len(outputs) or set(outputs) & {v["colour_topic"], v["depth_topic"], v["info_topic"]}:
        raise AscswError("the output topics (mask_topic, points_topic, overlay_topic) must differ from each other "
                         "and from the input topics")
    if not (math.isfinite(v["pair_tolerance"]) and 0 < v["pair_tolerance"] < 10):
        raise _bad("pair_tolerance", f"{v['pair_tolerance']} must be a positive number of seconds below 10")
    if not (math.isfinite(v["voxel"]) and (v["voxel"] == 0 or 1e-3 <= v["voxel"] <= 10)):  # ascsw-run's bound
        raise _bad("voxel", f"{v['voxel']} must be 0 (off) or between 0.001 and 10 metres")
    if not (math.isfinite(v["height"]) and 0 <= v["height"] <= 100):
        raise _bad("height", f"{v['height']} must be between 0 (not given) and 100 metres")
    if not (math.isfinite(v["pitch"]) and -90 <= v["pitch"] <= 90):
        raise _bad("pitch", f"{v['pitch']} must be between -90 and 90 degrees")
    extrinsic = None
    if v["extrinsic"].strip():
        try:
            extrinsic = tuple(float(x) for x in re.split(r"[\s,;]+", v["extrinsic"].strip().strip("[]")) if x)
        except ValueError:
            extrinsic = ()
        if len(extrinsic) != 16 or not all(math.isfinite(x) for x in extrinsic):
            raise _bad("extrinsic", "must be 16 finite numbers (a 4x4 matrix, row-major)")
        if v["height"]:
            raise AscswError("give either parameter extrinsic or height (+ pitch), not both")
        if v["pitch"]:
            raise _bad("pitch", "goes with height; with an extrinsic, put the pitch in the matrix")
    elif v["pitch"] and not v["height"]:  # it would be ignored: points in the optical frame, as if no pitch was given
        raise _bad("pitch", "is the camera's pitch above the floor: give height too (or an extrinsic instead)")
    constant_z = v["constant_z"] if not math.isnan(v["constant_z"]) else None
    if constant_z is not None and (not math.isfinite(constant_z) or (extrinsic is None and not v["height"])):
        raise _bad("constant_z", "is a height in output_frame: finite, and with height (+ pitch) or extrinsic")
    if not v["output_frame"]:
        raise _bad("output_frame", "must name a frame")
    return NodeSettings(
        bundle=v["bundle"], expect_sha256=sha or None, precision=v["precision"], backend=v["backend"],
        threads=v["threads"] or None, sw=v["sw"], colour_topic=v["colour_topic"], depth_topic=v["depth_topic"] or None,
        info_topic=v["info_topic"], mask_topic=v["mask_topic"], points_topic=v["points_topic"],
        overlay_topic=v["overlay_topic"], overlay=v["overlay"], pair_tolerance=v["pair_tolerance"],
        voxel=v["voxel"],
        height=v["height"] or None, pitch=v["pitch"], extrinsic=extrinsic, constant_z=constant_z,
        output_frame=v["output_frame"])
