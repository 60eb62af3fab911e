"""ROS 1 (.bag) and ROS 2 (mcap / sqlite3) bags: RealSense topic discovery, pairing by stamp, mcap output.

ROS 2 mcap bags are read and written with the mcap libraries (mcap, mcap-ros2-support: pure Python, Python
3.7+, part of the base install), so a robot on JetPack 5's Python 3.8 replays and records without ROS and
without rosbags. ROS 1 bags and ROS 2 sqlite3 bags need rosbags (the [bags] extra, Python 3.10+), and say so.

Topics are found by realsense2_camera's naming (ROS 1 `/camera/...`, ROS 2 `/camera/camera/...`) unless
given; only depth aligned to colour (aligned_depth_to_color) is paired: realsense2_camera's unaligned depth
(depth/image_rect_raw) is refused with one note, masks still made. camera_info pairs with each frame like depth:
the latest at or before the frame's stamp, or one for the frame's size (a camera that changes mode, a
recalibration), at most MAX_CAMERA_INFOS distinct ones kept. Depth (and, for labelled recordings, label masks) pair with the colour frames by header stamp, the
nearest within a tolerance, streaming in colour order (ascsw.runtime.io.pairing: bounded memory, stamps that
jump or run backwards cost only the frames they touch, depth that pairs with nothing is counted).
"""
from __future__ import annotations

import json
from collections import OrderedDict
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Tuple, Union

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.io.frames import CameraFrame, Source
from ascsw.runtime.io.images import decode_image, decode_label
from ascsw.runtime.io.ros_messages import header_stamp

COLOUR_TOPICS = ("/camera/camera/color/image_raw", "/camera/color/image_raw",
                 "/camera/camera/color/image_raw/compressed", "/camera/color/image_raw/compressed")
# only depth aligned to colour pairs with it: colour-mask pixels index depth pixels one to one
DEPTH_TOPICS = ("/camera/camera/aligned_depth_to_color/image_raw", "/camera/aligned_depth_to_color/image_raw")
# depth in the depth camera's own frame and resolution (realsense2_camera without align_depth): never paired
UNALIGNED_DEPTH_TOPICS = ("/camera/camera/depth/image_rect_raw", "/camera/depth/image_rect_raw",
                          "/camera/camera/depth/image_raw", "/camera/depth/image_raw")
INFO_TOPICS = ("/camera/camera/aligned_depth_to_color/camera_info", "/camera/aligned_depth_to_color/camera_info",
               "/camera/camera/color/camera_info", "/camera/color/camera_info")
MAX_CAMERA_INFOS = 8  # distinct camera_info kept for pairing (camera modes, recalibrations): a few hundred bytes each
BAG_SUFFIXES = (".bag", ".mcap", ".db3")

Message = Tuple[str, int, Callable[[], Any]]  # topic, log time (ns), decode() -> message (may raise)


def reason(exc: BaseException) -> str:
    """An exception as words for a message: some (MemoryError, many struct errors) have none of their own, and
    "cannot read bag x.mcap: ; ..." said nothing."""
    if isinstance(exc, MemoryError):
        return "ran out of memory reading it"
    return str(exc).strip() or type(exc).__name__


class RosbagsReader:
    """ROS 1 bags and ROS 2 sqlite3 bags, through rosbags."""

    def __init__(self, path: Path):
        try:
            from rosbags.highlevel import AnyReader
        except ImportError:
            raise AscswError(f"{path}: reading ROS 1 and sqlite3 bags needs the [bags] extra (rosbags, Python 3.10+): "
                             "pip install 'ascsw[bags]'; ROS 2 mcap bags need no extra") from None
        self.path = path
        _refuse_compressed_sqlite3(path)
        try:
            self.reader = AnyReader([path])
            self.reader.open()
        except Exception as exc:  # rosbags raises several types for damaged files
            raise AscswError(f"cannot read bag {path}: {reason(exc)}; the file is truncated, corrupt or not a bag") from None
        self._bound_chunks()
        self.topics = {c.topic: c.msgtype for c in self.reader.connections}
        self.counts: Dict[str, Optional[int]] = {}
        for c in self.reader.connections:
            self.counts[c.topic] = (self.counts.get(c.topic) or 0) + c.msgcount

    def _bound_chunks(self) -> None:
        """ROS 1 chunks inflated with the mcap chunk cap: rosbags inflates a bz2 or lz4 chunk whole, whatever size
        it turns out to be. Its readers keep each chunk's decompressor beside the chunk's offset (Reader1.chunks);
        each is replaced by a bounded one. A rosbags without that structure keeps its own (ROS 2 sqlite3 bags
        have no chunks)."""
        from functools import partial

        from ascsw.runtime.io.mcap_chunks import bounded_inflate, check_chunk_size

        try:
            from rosbags.rosbag1.reader import decompressors
        except ImportError:
            return
        names = {id(fn): name for name, fn in decompressors.items()}
        for reader in getattr(self.reader, "readers", []):
            chunks = getattr(reader, "chunks", None)
            if not isinstance(chunks, dict):
                continue
            for pos, chunk in chunks.items():
                compression = names.get(id(getattr(chunk, "decompressor", None)))
                if compression is None or not hasattr(chunk, "_replace"):
                    continue
                check_chunk_size(self.path, int(getattr(chunk, "datasize", 0)))  # its bytes on disk, before a read
                if compression != "none":
                    chunks[pos] = chunk._replace(decompressor=partial(bounded_inflate, compression, path=self.path))

    def messages(self, topics: List[str]) -> Iterator[Message]:
        conns = [c for c in self.reader.connections if c.topic in topics]
        try:
            for conn, log_time, raw in self.reader.messages(connections=conns):
                yield conn.topic, log_time, (lambda raw=raw, t=conn.msgtype: self.reader.deserialize(raw, t))
        except AscswError:  # a chunk refused at the cap names the file itself
            raise
        except Exception as exc:
            raise AscswError(f"cannot read bag {self.path}: {reason(exc)}; the file is truncated or corrupt") from None

    def close(self) -> None:
        self.reader.close()


def _refuse_compressed_sqlite3(path: Path) -> None:
    """A compressed ROS 2 sqlite3 bag is refused before rosbags opens it: rosbags inflates each message (or each
    whole storage file, into a temporary folder) with no bound on the size, so a small bag could take any amount
    of memory or disk. mcap bags with compressed chunks are read directly, within the chunk cap."""
    import re

    from ascsw.runtime.documents import MAX_JSON_BYTES, read_limited

    meta = path / "metadata.yaml" if path.is_dir() else path.parent / "metadata.yaml"
    if path.suffix.lower() == ".bag" or not meta.is_file():
        return
    text = read_limited(meta, MAX_JSON_BYTES, "bag metadata", "a bag's metadata.yaml").decode("utf-8", "replace")
    mode = re.search(r"^\s*compression_mode:\s*['\"]?([A-Za-z]+)", text, re.MULTILINE)
    if mode and mode.group(1).lower() in ("message", "file"):
        raise AscswError(f"{path}: a compressed ROS 2 sqlite3 bag (compression_mode: {mode.group(1)}), which is "
                         "read only decompressed: run `ros2 bag decompress` on it first, or record to mcap "
                         "(`ros2 bag record -s mcap`), whose compressed chunks are read directly")


class McapReader:
    """ROS 2 bags in mcap (a .mcap file, or a bag folder of them), through the mcap libraries."""

    def __init__(self, path: Path):
        from ascsw.runtime.io.mcap_chunks import open_summary

        self.path = path
        self.files = sorted(path.glob("*.mcap")) if path.is_dir() else [path]
        self.topics: Dict[str, str] = {}
        self.counts: Dict[str, Optional[int]] = {}
        self._streams = []
        self._summaries = []
        try:
            for f in self.files:
                stream = open(f, "rb")
                self._streams.append(stream)
                summary = open_summary(stream, f)  # every chunk and record sized before it is read
                self._summaries.append(summary)
                counts = summary.statistics.channel_message_counts if summary.statistics else {}
                for cid, ch in summary.channels.items():
                    schema = summary.schemas.get(ch.schema_id)
                    self.topics[ch.topic] = schema.name if schema is not None else ""
                    self.counts[ch.topic] = (self.counts.get(ch.topic) or 0) + int(counts.get(cid, 0))
        except AscswError:
            self.close()
            raise
        except Exception as exc:  # mcap raises its own types, struct and value errors for damaged files
            self.close()
            raise AscswError(f"cannot read bag {path}: {reason(exc)}; the file is truncated, corrupt or not an mcap "
                             "bag") from None

    def messages(self, topics: List[str]) -> Iterator[Message]:
        from mcap_ros2.decoder import DecoderFactory

        from ascsw.runtime.io.mcap_chunks import iter_messages

        factory = DecoderFactory()
        decoders: Dict[int, Any] = {}
        try:
            for f, stream, summary in zip(self.files, self._streams, self._summaries):
                for schema, channel, message in iter_messages(stream, summary, topics, f):
                    if channel.id not in decoders:
                        decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
                    decode = decoders[channel.id]
                    if decode is None:
                        raise AscswError(f"{self.path}: topic {channel.topic} is not CDR-encoded ROS 2 messages "
                                         f"({channel.message_encoding}); cannot decode it")
                    yield channel.topic, message.log_time, (lambda data=message.data, d=decode: d(data))
        except AscswError:
            raise
        except Exception as exc:
            raise AscswError(f"cannot read bag {self.path}: {reason(exc)}; the file is truncated or corrupt") from None

    def close(self) -> None:
        for s in self._streams:
            s.close()
        self._streams = []


def open_reader(path: Path) -> Union[McapReader, RosbagsReader]:
    """mcap files and folders of them with the mcap libraries, everything else with rosbags; a bag folder is
    checked by the one rule for bag folders first (every file in it regular: a pipe would block the reader)."""
    if path.is_dir():
        from ascsw.runtime.io.sources import check_bag_folder

        check_bag_folder(path)
    if path.suffix.lower() == ".mcap" or (path.is_dir() and any(path.glob("*.mcap"))):
        return McapReader(path)
    return RosbagsReader(path)


class BagSource(Source):
    """Colour frames of a bag in order, each with its paired depth (and label) by header stamp."""

    def __init__(self, path: Union[Path, str], colour_topic: Optional[str] = None, depth_topic: Optional[str] = None,
                 info_topic: Optional[str] = None, pair_tolerance: float = 0.02, label_topic: Optional[str] = None,
                 label_tolerance: float = 0.005, find_depth: bool = True):
        self.path = Path(path)
        if not self.path.exists():
            raise AscswError(f"bag {self.path} does not exist")
        self.reader = open_reader(self.path)
        self.topics = self.reader.topics
        super().__init__()
        try:
            self.colour_topic = self._pick(colour_topic, COLOUR_TOPICS, "colour", "--colour-topic", required=True)
            self.depth_topic = self._pick(depth_topic, DEPTH_TOPICS if find_depth else (), "depth", "--depth-topic",
                                          required=False)
            self.depth_refused = self._refuse_unaligned(depth_topic, find_depth)
            self.info_topic = self._pick(info_topic, INFO_TOPICS, "camera_info", "--info-topic", required=False)
            self.label_topic = self._pick(label_topic, (), "label", "--label-topic", required=False)
        except AscswError:
            self.reader.close()
            raise
        self.tolerance, self.label_tolerance = float(pair_tolerance), float(label_tolerance)
        self.count = self.reader.counts.get(self.colour_topic)
        self.has_depth = self.depth_topic is not None
        self._infos: "OrderedDict[Tuple, Tuple[float, Optional[Tuple[int, int]], Any]]" = OrderedDict()

    def _pick(self, given: Optional[str], defaults, what: str, flag: str, required: bool) -> Optional[str]:
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(self.topics.items())) or "none"
        if given:
            if given not in self.topics:
                raise AscswError(f"{self.path}: {flag} {given} is not in the bag; topics: {listing}")
            wanted = ("CameraInfo",) if what == "camera_info" else ("Image", "CompressedImage")
            msgtype = self.topics[given]
            if msgtype and msgtype.rsplit("/", 1)[-1] not in wanted:  # else every frame would fail to decode
                raise AscswError(f"{self.path}: {flag} {given} carries {msgtype}, not sensor_msgs/"
                                 f"{' or '.join(wanted)}; topics: {listing}")
            return given
        found = next((t for t in defaults if t in self.topics), None)
        if found is None and required:
            raise AscswError(f"{self.path}: no {what} topic found by RealSense naming ({', '.join(defaults[:2])}); "
                             f"name it with {flag}. Topics in the bag: {listing}")
        return found

    def _refuse_unaligned(self, given: Optional[str], find_depth: bool) -> bool:
        """Depth not aligned to colour is refused, found by default or named: projecting colour-mask pixels
        through it indexes the wrong depth pixel (the two cameras differ in place and often not in size)."""
        unaligned = given if given in UNALIGNED_DEPTH_TOPICS else None
        if unaligned is None and given is None and self.depth_topic is None and find_depth:
            unaligned = next((t for t in UNALIGNED_DEPTH_TOPICS if t in self.topics), None)
        if unaligned is None:
            return False
        self.depth_topic = None
        self.notes.append(f"depth on {unaligned} is not aligned to the colour image: not used (masks only, no "
                          "obstacle points); record with realsense2_camera align_depth.enable:=true "
                          "(aligned_depth_to_color), or name an aligned depth topic with --depth-topic")
        return True

    def describe(self) -> Dict[str, Any]:
        return {"colour_topic": self.colour_topic, "depth_topic": self.depth_topic, "label_topic": self.label_topic}

    def close(self) -> None:
        self.reader.close()

    def camera_info(self) -> Optional[Any]:
        if not self.info_topic:
            return None
        for _, _, decode in self.reader.messages([self.info_topic]):
            try:
                return decode()
            except Exception as exc:
                raise AscswError(f"{self.path}: cannot decode the camera_info on {self.info_topic}: {reason(exc)}") from None
        return None

    def frames(self) -> Iterator[CameraFrame]:
        """Colour frames in order with paired depth and label (None when unpaired, counted in ``stats``)."""
        from ascsw.runtime.intrinsics import info_key
        from ascsw.runtime.io.pairing import StampPairer

        pairers = {name: (topic, StampPairer(tol)) for name, topic, tol in
                   (("depth", self.depth_topic, self.tolerance), ("label", self.label_topic, self.label_tolerance))
                   if topic}
        by_topic = {topic: name for name, (topic, _) in pairers.items()}
        pending: Dict[int, Tuple[CameraFrame, Dict[str, Any]]] = {}
        next_out = index = 0

        def take(name: str, released) -> None:
            for r in released:
                pending[r.primary][1][name] = r

        infos = [self.info_topic] if self.info_topic and self.has_depth else []
        for topic, log_time, decode in self.reader.messages([self.colour_topic] + list(by_topic) + infos):
            now = log_time * 1e-9
            if topic == self.info_topic and topic not in by_topic and topic != self.colour_topic:
                self._keep_info(decode, info_key)
                continue
            if topic in by_topic:
                name = by_topic[topic]
                try:
                    msg = decode()
                    stamp = header_stamp(msg)[0]
                except Exception:  # no stamp to pair by: it cannot belong to any frame
                    self.stats[f"{name}_undecodable"] = self.stats.get(f"{name}_undecodable", 0) + 1
                    continue
                take(name, pairers[name][1].add_secondary(stamp, now, msg))
            else:
                frame, stamp = self._colour_frame(index, log_time, decode)
                pending[index] = (frame, {})
                index += 1
                if stamp is None:
                    self.stats["colour_unstamped"] = self.stats.get("colour_unstamped", 0) + 1
                for name, (_, pairer) in pairers.items():  # a frame whose image failed still takes its depth
                    take(name, pairer.add_primary(stamp, now, frame.index))
            while next_out in pending and len(pending[next_out][1]) == len(pairers):
                yield self._complete(*pending.pop(next_out))
                next_out += 1
        for name, (_, pairer) in pairers.items():
            take(name, pairer.flush())
            self.stats.update({("unpaired" if (name, k) == ("depth", "unpaired") else f"{name}_{k}"): v
                               for k, v in pairer.stats.items() if k != "paired"})
        while next_out in pending:
            yield self._complete(*pending.pop(next_out))
            next_out += 1

    def _colour_frame(self, index: int, log_time: int, decode) -> Tuple[CameraFrame, Optional[float]]:
        """The frame and the stamp to pair it by (None when its header could not be read: only then does its
        depth belong to no frame)."""
        try:
            msg = decode()
        except Exception as exc:
            return CameraFrame(index, 0.0, (0, 0), log_time, "", None, error=f"cannot deserialise: {reason(exc)}"), None
        try:
            stamp, stamp_ns = header_stamp(msg)
            frame_id = str(msg.header.frame_id)
        except Exception as exc:
            return CameraFrame(index, 0.0, (0, 0), log_time, "", None, error=f"malformed header: {reason(exc)}"), None
        try:
            rgb, error = decode_image(msg, self.colour_topic, expect="colour"), None
        except AscswError as exc:
            rgb, error = None, str(exc)
        return CameraFrame(index, stamp, stamp_ns, log_time, frame_id, rgb, error=error), stamp

    def _keep_info(self, decode, info_key) -> None:
        """Keep a camera_info for pairing: distinct ones (by what they say) with the stamp each was last seen at,
        the oldest dropped past MAX_CAMERA_INFOS."""
        from ascsw.runtime.intrinsics import intrinsics_from_camera_info

        try:
            msg = decode()
            stamp = header_stamp(msg)[0]
            key = info_key(msg)
        except Exception:
            self.stats["camera_info_undecodable"] = self.stats.get("camera_info_undecodable", 0) + 1
            return
        old = self._infos.pop(key, None)
        if old is not None:  # the same camera_info again (a driver publishes one per frame): the one object kept, so
            size, msg = old[1], old[2]  # a frame's consumer can tell a repeat by identity, without re-deriving it
        else:
            try:
                size = intrinsics_from_camera_info(msg).image_size
            except AscswError:
                size = None  # refused when a frame uses it, naming why
        self._infos[key] = (stamp, size, msg)
        while len(self._infos) > MAX_CAMERA_INFOS:
            self._infos.popitem(last=False)

    def _info_for(self, frame: CameraFrame) -> Optional[Any]:
        """The camera_info of a frame: the latest at or before its stamp (within the pairing tolerance), unless it
        is for another size than the frame's depth and one for that size was seen (a camera changing mode)."""
        if not self._infos:
            return None
        entries = list(self._infos.values())
        before = [e for e in entries if e[0] <= frame.stamp + self.tolerance] or entries
        chosen = max(before, key=lambda e: e[0])
        if frame.depth is not None and chosen[1] is not None and chosen[1] != frame.depth.shape[:2]:
            same = [e for e in entries if e[1] == frame.depth.shape[:2]]
            if same:
                chosen = max(same, key=lambda e: e[0])
        return chosen[2]

    def _complete(self, frame: CameraFrame, pairings: Dict[str, Any]) -> CameraFrame:
        for name, pairing in pairings.items():
            if frame.error is not None or pairing.secondary is None:
                continue
            topic = getattr(self, f"{name}_topic")
            try:  # a label is read by the one label rule (nonzero = cable) as it is from a folder
                value = decode_image(pairing.secondary, topic, expect="depth") if name == "depth" else \
                    decode_label(pairing.secondary, topic)
                error = None
            except AscswError as exc:
                value, error = None, str(exc)
            if name == "depth":
                frame.depth, frame.depth_error = value, error
            else:
                frame.label, frame.label_error = value, error
        if frame.error is None and self.has_depth:
            frame.camera_info = self._info_for(frame)
        return frame


class McapBagWriter:
    """A ROS 2 bag (folder with metadata.yaml and one mcap file) of the cable mask (mono8 Image) and obstacle cloud
    (PointCloud2), written with the mcap library; rosbags and ros2 bag read it."""

    def __init__(self, path: Path, mask_topic: str = "/ascsw/cable_mask", cloud_topic: str = "/ascsw/cable_points",
                 overlay_topic: Optional[str] = None):
        from mcap.writer import CompressionType, Writer

        from ascsw.runtime.io.ros_messages import MESSAGE_DEFINITIONS

        self.path = Path(path)
        self.path.mkdir(parents=True)
        self.file = self.path / f"{self.path.name}_0.mcap"
        self._stream = open(self.file, "wb")
        self.writer = Writer(self._stream, compression=CompressionType.ZSTD)
        self.writer.start(profile="ros2", library="ascsw")
        schemas = {t: self.writer.register_schema(t, "ros2msg", d.encode()) for t, d in MESSAGE_DEFINITIONS.items()}
        self.topics: Dict[str, Tuple[int, str]] = {}
        for topic, msgtype in ((mask_topic, "sensor_msgs/msg/Image"), (cloud_topic, "sensor_msgs/msg/PointCloud2"),
                               (overlay_topic, "sensor_msgs/msg/Image")):
            if topic:
                cid = self.writer.register_channel(topic, "cdr", schemas[msgtype])
                self.topics[topic] = (cid, msgtype)
        self.mask_topic, self.cloud_topic, self.overlay_topic = mask_topic, cloud_topic, overlay_topic
        self.counts: Dict[str, int] = {t: 0 for t in self.topics}
        self.first = self.last = None

    def _write(self, topic: str, log_time: int, data: bytes) -> None:
        cid, _ = self.topics[topic]
        self.writer.add_message(cid, log_time=int(log_time), data=data, publish_time=int(log_time),
                                sequence=self.counts[topic])
        self.counts[topic] += 1
        self.first = log_time if self.first is None else min(self.first, log_time)
        self.last = log_time if self.last is None else max(self.last, log_time)

    def write_mask(self, log_time: int, stamp_ns: Tuple[int, int], frame_id: str, mask: np.ndarray) -> None:
        from ascsw.runtime.io.ros_messages import encode_image

        self._write(self.mask_topic, log_time, encode_image(stamp_ns, frame_id, mask))

    def write_overlay(self, log_time: int, stamp_ns: Tuple[int, int], frame_id: str, rgb: np.ndarray) -> None:
        from ascsw.runtime.io.ros_messages import encode_image

        self._write(self.overlay_topic, log_time, encode_image(stamp_ns, frame_id, rgb))

    def write_cloud(self, log_time: int, stamp_ns: Tuple[int, int], frame_id: str, points: np.ndarray) -> None:
        from ascsw.runtime.io.ros_messages import encode_pointcloud2

        self._write(self.cloud_topic, log_time, encode_pointcloud2(stamp_ns, frame_id, points))

    def close(self) -> None:
        if self._stream.closed:
            return
        self.writer.finish()
        self._stream.close()
        (self.path / "metadata.yaml").write_text(self._metadata(), encoding="utf-8")

    def _metadata(self) -> str:
        """rosbag2 metadata, version 5 (what ROS 2 Humble writes; newer distros read it)."""
        start, end = self.first or 0, self.last or 0
        total = sum(self.counts.values())
        q = _yaml_string
        topics = "".join(
            f"    - topic_metadata:\n        name: {q(t)}\n        type: {m}\n        serialization_format: cdr\n"
            f"        offered_qos_profiles: ''\n      message_count: {self.counts[t]}\n"
            for t, (_, m) in self.topics.items())
        return ("rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: mcap\n"
                f"  duration:\n    nanoseconds: {end - start}\n  starting_time:\n    nanoseconds_since_epoch: {start}\n"
                f"  message_count: {total}\n  topics_with_message_count:\n{topics}"
                "  compression_format: ''\n  compression_mode: ''\n"
                f"  relative_file_paths:\n    - {q(self.file.name)}\n"
                f"  files:\n    - path: {q(self.file.name)}\n      starting_time:\n        nanoseconds_since_epoch: {start}\n"
                f"      duration:\n        nanoseconds: {end - start}\n      message_count: {total}\n")


def _yaml_string(text: str) -> str:
    """A JSON string is a YAML scalar: a name with ": " or " #" in it (an -o path) stays one string. Not ASCII-only:
    YAML readers take the \\u escapes of a character beyond the BMP as two lone surrogates."""
    return json.dumps(text, ensure_ascii=False)


def read_colour_frames(path: Union[Path, str], limit: Optional[int] = None) -> List[np.ndarray]:
    src = BagSource(path, find_depth=False)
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
