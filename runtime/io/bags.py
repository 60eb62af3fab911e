"""ROS 1 (.bag) and ROS 2 (sqlite3 / mcap) bags: RealSense topic discovery, colour/depth pairing, mcap output.

Needs the [bags] extra (rosbags, Python 3.10+). Topics are found by realsense2_camera's naming (ROS 1
`/camera/...`, ROS 2 `/camera/camera/...`) unless given. Colour and depth are paired by header stamp, the
nearest depth within a tolerance; frames stream in colour order with memory bounded by the pairing offset.
"""
from __future__ import annotations

import dataclasses
from collections import deque
from pathlib import Path
from typing import Any, Deque, Dict, Iterator, List, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.io.images import decode_image, encode_image_fields

COLOUR_TOPICS = ("/camera/camera/color/image_raw", "/camera/color/image_raw",
                 "/camera/camera/color/image_raw/compressed", "/camera/color/image_raw/compressed")
DEPTH_TOPICS = ("/camera/camera/aligned_depth_to_color/image_raw", "/camera/aligned_depth_to_color/image_raw",
                "/camera/camera/depth/image_rect_raw", "/camera/depth/image_rect_raw")
INFO_TOPICS = ("/camera/camera/aligned_depth_to_color/camera_info", "/camera/aligned_depth_to_color/camera_info",
               "/camera/camera/color/camera_info", "/camera/color/camera_info")
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")


def _rosbags():
    try:
        from rosbags.highlevel import AnyReader
    except ImportError:
        raise AscswError("reading bags needs the [bags] extra (rosbags, Python 3.10+): "
                         "pip install 'ascsw[bags]'") from None
    return AnyReader


def stamp_of(msg: Any) -> float:
    s = msg.header.stamp
    return float(s.sec) + float(getattr(s, "nanosec", getattr(s, "nsec", 0))) * 1e-9


@dataclasses.dataclass
class BagFrame:
    index: int
    stamp: float  # colour header stamp, seconds
    stamp_ns: Tuple[int, int]  # (sec, nanosec) as in the header
    log_time: int  # bag timestamp of the colour message, ns
    frame_id: str
    rgb: np.ndarray
    depth: Optional[np.ndarray]
    error: Optional[str] = None


class BagSource:
    def __init__(self, path: Path | str, colour_topic: Optional[str] = None, depth_topic: Optional[str] = None,
                 info_topic: Optional[str] = None, pair_tolerance: float = 0.02):
        self.path = Path(path)
        if not self.path.exists():
            raise AscswError(f"bag {self.path} does not exist")
        AnyReader = _rosbags()
        try:
            self.reader = AnyReader([self.path])
            self.reader.open()
        except Exception as exc:  # rosbags raises several types for damaged files
            raise AscswError(f"cannot read bag {self.path}: {exc}; the file is truncated, corrupt or not a bag") from None
        self.topics = {c.topic: c.msgtype for c in self.reader.connections}
        self.colour_topic = self._pick(colour_topic, COLOUR_TOPICS, "colour", "--colour-topic", required=True)
        self.depth_topic = self._pick(depth_topic, DEPTH_TOPICS, "depth", "--depth-topic", required=False)
        self.info_topic = self._pick(info_topic, INFO_TOPICS, "camera_info", "--info-topic", required=False)
        self.tolerance = float(pair_tolerance)
        self.count = sum(c.msgcount for c in self.reader.connections if c.topic == self.colour_topic)
        self.unpaired = 0

    def _pick(self, given: Optional[str], defaults, what: str, flag: str, required: bool) -> Optional[str]:
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())) or "none"
        if given:
            if given not in self.topics:
                raise AscswError(f"{self.path}: {flag} {given} is not in the bag; topics: {listing}")
            return given
        found = next((t for t in defaults if t in self.topics), None)
        if found is None and required:
            raise AscswError(f"{self.path}: no {what} topic found by RealSense naming ({', '.join(defaults[:2])}); "
                             f"name it with {flag}. Topics in the bag: {listing}")
        return found

    def close(self) -> None:
        self.reader.close()

    def camera_info(self) -> Optional[Any]:
        if not self.info_topic:
            return None
        conns = [c for c in self.reader.connections if c.topic == self.info_topic]
        for conn, _, raw in self._messages(conns):
            return self.reader.deserialize(raw, conn.msgtype)
        return None

    def _messages(self, conns):
        try:
            for item in self.reader.messages(connections=conns):
                yield item
        except AscswError:
            raise
        except Exception as exc:
            raise AscswError(f"cannot read bag {self.path}: {exc}; the file is truncated or corrupt") from None

    def _depth_index(self) -> List[float]:
        conns = [c for c in self.reader.connections if c.topic == self.depth_topic]
        return sorted(stamp_of(self.reader.deserialize(raw, c.msgtype)) for c, _, raw in self._messages(conns))

    def frames(self) -> Iterator[BagFrame]:
        """Colour frames in order, each with its paired depth (None when unpaired or no depth topic)."""
        depth_stamps = np.array(self._depth_index() if self.depth_topic else [], np.float64)
        topics = [self.colour_topic] + ([self.depth_topic] if self.depth_topic else [])
        conns = [c for c in self.reader.connections if c.topic in topics]
        pending: Deque[Tuple[BagFrame, Optional[float]]] = deque()
        depths: Dict[float, Optional[np.ndarray]] = {}
        index = 0
        for conn, log_time, raw in self._messages(conns):
            try:
                msg = self.reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                if conn.topic == self.colour_topic:
                    yield BagFrame(index, 0.0, (0, 0), log_time, "", np.zeros((0, 0, 3), np.uint8), None,
                                   error=f"cannot deserialise: {exc}")
                    index += 1
                continue
            stamp = stamp_of(msg)
            if conn.topic == self.depth_topic:
                try:
                    depths[stamp] = decode_image(msg, conn.topic)
                except AscswError as exc:
                    depths[stamp] = None
                    self.last_depth_error = str(exc)
            else:
                want = None
                if len(depth_stamps):
                    j = int(np.argmin(np.abs(depth_stamps - stamp)))
                    if abs(depth_stamps[j] - stamp) <= self.tolerance:
                        want = float(depth_stamps[j])
                try:
                    rgb, error = decode_image(msg, conn.topic), None
                    if rgb.ndim != 3:
                        rgb, error = np.zeros((0, 0, 3), np.uint8), f"{conn.topic} holds {msg.encoding}, not colour"
                except AscswError as exc:
                    rgb, error = np.zeros((0, 0, 3), np.uint8), str(exc)
                s = msg.header.stamp
                frame = BagFrame(index, stamp, (int(s.sec), int(getattr(s, "nanosec", getattr(s, "nsec", 0)))),
                                 log_time, msg.header.frame_id, rgb, None, error)
                index += 1
                pending.append((frame, want))
            while pending and (pending[0][1] is None or pending[0][1] in depths):
                frame, want = pending.popleft()
                if want is None:
                    if self.depth_topic:
                        self.unpaired += 1
                else:
                    frame.depth = depths[want]
                yield frame
            # colour stamps rise, so no later frame can want a depth older than this
            horizon = (pending[0][0].stamp if pending else stamp) - self.tolerance - 1e-6
            for k in [k for k in depths if k < horizon]:
                del depths[k]
        for frame, want in pending:  # depth matched by stamp but never seen in log order
            self.unpaired += 1
            yield frame


def read_colour_frames(path: Path | str, limit: Optional[int] = None) -> List[np.ndarray]:
    src = BagSource(path)
    try:
        out = []
        for f in src.frames():
            if f.error is None:
                out.append(f.rgb)
            if limit and len(out) >= limit:
                break
        return out
    finally:
        src.close()


class McapWriter:
    """A ROS 2 bag in mcap holding the cable mask (mono8 Image) and obstacle cloud (PointCloud2)."""

    def __init__(self, path: Path, mask_topic: str = "/ascsw/cable_mask", cloud_topic: str = "/ascsw/cable_points"):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore

        self.ts = get_typestore(Stores.ROS2_HUMBLE)
        self.writer = Writer(path, version=8, storage_plugin=StoragePlugin.MCAP)
        self.writer.open()
        self.mask_conn = self.writer.add_connection(mask_topic, "sensor_msgs/msg/Image", typestore=self.ts)
        self.cloud_conn = self.writer.add_connection(cloud_topic, "sensor_msgs/msg/PointCloud2", typestore=self.ts)

    def _header(self, stamp_ns: Tuple[int, int], frame_id: str):
        T = self.ts.types
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=stamp_ns[0], nanosec=stamp_ns[1]),
                                        frame_id=frame_id)

    def write_mask(self, log_time: int, stamp_ns: Tuple[int, int], frame_id: str, mask: np.ndarray) -> None:
        h, w, enc, step, data = encode_image_fields(mask)
        msg = self.ts.types["sensor_msgs/msg/Image"](header=self._header(stamp_ns, frame_id), height=h, width=w,
                                                     encoding=enc, is_bigendian=0, step=step, data=data)
        self.writer.write(self.mask_conn, log_time, self.ts.serialize_cdr(msg, msg.__msgtype__))

    def write_cloud(self, log_time: int, stamp_ns: Tuple[int, int], frame_id: str, points: np.ndarray) -> None:
        T = self.ts.types
        pts = np.ascontiguousarray(points, dtype="<f4").reshape(-1, 3)
        fields = [T["sensor_msgs/msg/PointField"](name=n, offset=o, datatype=7, count=1)
                  for n, o in (("x", 0), ("y", 4), ("z", 8))]
        msg = T["sensor_msgs/msg/PointCloud2"](header=self._header(stamp_ns, frame_id), height=1, width=len(pts),
                                               fields=fields, is_bigendian=False, point_step=12,
                                               row_step=12 * len(pts), data=pts.view(np.uint8).ravel(),
                                               is_dense=True)
        self.writer.write(self.cloud_conn, log_time, self.ts.serialize_cdr(msg, msg.__msgtype__))

    def close(self) -> None:
        self.writer.close()
