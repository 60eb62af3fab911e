"""Inputs for ascsw-run and the other tools: the one rule for what a path is, and the folder and video sources.

:func:`input_kind` decides, once for every tool: a `.bag`, `.mcap` or `.db3` file, or a folder holding
`metadata.yaml` or such files, is a bag; a file with a video suffix is a video; any other folder is an image
folder; anything else (an image file, a text file) is refused with the kinds that are accepted, and so is a
path that is neither a regular file nor a folder (a named pipe called x.mcap would block the reader forever),
or a bag folder holding one (:func:`check_bag_folder`: its metadata.yaml a pipe blocked rosbags forever).
Frames are decoded through ascsw.runtime.io.images, which sizes every image before decoding it.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Dict, Iterator, Optional, Union

import cv2

from ascsw.errors import AscswError
from ascsw.runtime.io.frames import CameraFrame, Source, synthetic_stamp
from ascsw.runtime.io.images import check_size, read_image_file

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
VIDEO_EXTS = (".mp4", ".avi", ".mkv", ".mov", ".webm")
BAG_EXTS = (".bag", ".mcap", ".db3")
MAX_CONTAINER_FRAMES = 10 ** 9  # over a year at 30 fps: a larger count is a container that does not know

ACCEPTED = "a ROS 1 .bag, a ROS 2 bag (folder, .mcap or .db3), an image folder or a video file"
# a sequence.json's frame rate, where it stamps frames that carry no stamps: camera rates, with room both ways
MIN_FPS, MAX_FPS = 0.01, 10000.0


def input_kind(path: Union[Path, str]) -> str:
    """'bag', 'video' or 'folder'; an AscswError for anything else."""
    p = Path(path)
    if not p.exists():
        raise AscswError(f"input {p} does not exist; give {ACCEPTED}")
    if p.is_dir():
        if os.path.lexists(p / "metadata.yaml") or any(q.suffix.lower() in (".mcap", ".db3") for q in p.iterdir()):
            check_bag_folder(p)
            return "bag"
        return "folder"
    if not p.is_file():
        raise AscswError(f"input {p} is not a regular file (a pipe, socket or device), which could block the reader "
                         f"forever; give {ACCEPTED}")
    suffix = p.suffix.lower()
    if suffix in BAG_EXTS:
        return "bag"
    if suffix in VIDEO_EXTS:
        return "video"
    raise AscswError(f"input {p} is neither a bag nor a video ({suffix or 'no suffix'}); give {ACCEPTED}")


def check_bag_folder(path: Path) -> None:
    """The one rule for a bag folder: every file in it must be a regular file. Readers open metadata.yaml and
    whatever it lists (rosbags), or every .mcap file (the mcap reader); a named pipe among them blocks the reader
    forever, waiting for a writer. Subfolders are opened by no reader and may stay."""
    from ascsw.runtime.documents import what_is

    for q in sorted(path.iterdir()):
        what = what_is(q)
        if what not in ("a regular file", "a folder"):
            raise AscswError(f"input {path}: {q.name} is {what}, not a regular file; every file in a bag folder must "
                             "be one (a pipe or device would block the bag reader forever): remove it or copy the "
                             "bag's files")


def _positive(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v > 0


def read_sequence_json(path: Path) -> Dict[str, Any]:
    """A sequence folder's sequence.json, sized for what it holds (``MAX_SEQUENCE_JSON_BYTES``), with the numbers
    that reach geometry checked."""
    from ascsw.runtime.documents import read_json
    from ascsw.runtime.limits import MAX_SEQUENCE_JSON_BYTES

    info = read_json(path, MAX_SEQUENCE_JSON_BYTES, "it holds a sequence's intrinsics and per-frame stamps and poses "
                     "(~0.45 kB a frame): remove what else it carries", what="sequence.json")
    if not isinstance(info, dict):
        raise AscswError(f"{path}: must be a JSON object")
    if "fps" in info and not (_positive(info["fps"]) and MIN_FPS <= info["fps"] <= MAX_FPS):
        raise AscswError(f"{path}: `fps` must be a number from {MIN_FPS:g} to {MAX_FPS:g} (frames per second), "
                         f"got {info['fps']!r}")
    k = info.get("intrinsics")
    if k is not None:
        if not isinstance(k, dict) or not all(_positive(k.get(n)) for n in ("fx", "fy")) or not all(
                isinstance(k.get(n), (int, float)) and math.isfinite(k.get(n)) for n in ("cx", "cy")):
            raise AscswError(f"{path}: `intrinsics` needs fx, fy > 0 and finite cx, cy, got {k!r}")
    return info


class FolderSource(Source):
    """Frames in name order from DIR (or DIR/rgb, DIR/images); depth from DIR/depth/ with the same names."""

    def __init__(self, path: Path, fps: float = 30.0):
        super().__init__()
        self.path = Path(path)
        sub = next((self.path / d for d in ("rgb", "images") if (self.path / d).is_dir()), self.path)
        self.files = sorted(p for p in sub.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not self.files:
            raise AscswError(f"{self.path} holds no images ({', '.join(IMAGE_EXTS)}); nothing to run")
        self.depth_dir = self.path / "depth" if (self.path / "depth").is_dir() else None
        meta = self.path / "sequence.json"
        self.info: Dict[str, Any] = read_sequence_json(meta) if meta.is_file() else {}
        self.fps = float(self.info.get("fps", fps))
        self.count, self.has_depth = len(self.files), self.depth_dir is not None

    def camera_info(self) -> Optional[Dict[str, Any]]:
        k = self.info.get("intrinsics")
        if not k:
            return None
        info: Dict[str, Any] = {"k": [k["fx"], 0, k["cx"], 0, k["fy"], k["cy"], 0, 0, 1]}
        if all(isinstance(k.get(n), int) and not isinstance(k.get(n), bool) and k[n] > 0 for n in ("width", "height")):
            info.update(width=k["width"], height=k["height"])  # the image the intrinsics describe
        return info

    def describe(self) -> Dict[str, Any]:
        return {"colour_topic": None, "depth_topic": "depth/" if self.depth_dir else None}

    def frames(self) -> Iterator[CameraFrame]:
        for i, f in enumerate(self.files):
            t, stamp_ns, log_time = synthetic_stamp(i, self.fps)
            rgb, error = None, None
            try:
                rgb = cv2.cvtColor(read_image_file(f, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            except AscswError as exc:
                error = str(exc)  # names the file
            frame = CameraFrame(i, t, stamp_ns, log_time, "camera_color_optical_frame", rgb, error=error)
            if self.depth_dir is not None:
                d = self.depth_dir / f.name
                if not d.is_file():
                    self.stats["unpaired"] += 1
                else:
                    try:
                        depth = read_image_file(d, cv2.IMREAD_UNCHANGED)
                    except AscswError as exc:
                        frame.depth_error = str(exc)
                    else:
                        if depth.ndim != 2:
                            frame.depth_error = f"cannot read depth/{f.name} as a single-channel image"
                        else:
                            frame.depth = depth
            yield frame


def container_count(value: float) -> Optional[int]:
    """A video's own frame count, or None where the container does not say: OpenCV gives 0, a negative number
    (a raw MJPEG stream: -2**63) or NaN then, and taking those as counts made a bogus "N extra frames" note."""
    if not math.isfinite(value) or not 1 <= value <= MAX_CONTAINER_FRAMES:
        return None
    return int(value)


def _refuse_raw_jpeg_stream(path: Path) -> None:
    """JPEGs back to back with no container (what a camera's MJPEG dump gives, under any name): FFmpeg probes it
    by content and OpenCV scales every frame to the first one's size, so a 16000x16000 frame among 160x120 ones
    is decoded whole (hundreds of MB) before any size can be checked. In a container each frame's size is
    checked; an image folder checks each JPEG's header before decoding."""
    try:
        with open(path, "rb") as f:
            head = f.read(3)
    except OSError:
        return  # VideoCapture says what is wrong with it
    if head == b"\xff\xd8\xff":
        raise AscswError(f"{path} is a raw MJPEG stream (JPEG images back to back, no video container), whose frame "
                         "sizes cannot be checked before they are decoded: put the frames in an image folder, or "
                         "remux it into a container (ffmpeg -i IN -c copy OUT.mkv)")


class VideoSource(Source):
    def __init__(self, path: Path):
        super().__init__()
        self.path = Path(path)
        _refuse_raw_jpeg_stream(self.path)
        self.cap = cv2.VideoCapture(str(self.path))
        if not self.cap.isOpened():
            raise AscswError(f"cannot open video {self.path}: unreadable or an unsupported codec")
        width, height = (self.cap.get(p) for p in (cv2.CAP_PROP_FRAME_WIDTH, cv2.CAP_PROP_FRAME_HEIGHT))
        if width and height and math.isfinite(width * height):
            try:
                check_size(int(width), int(height), str(self.path))  # before the first frame is decoded
            except AscswError:
                self.cap.release()
                raise
        fps = self.cap.get(cv2.CAP_PROP_FPS)
        self.fps = fps if fps and math.isfinite(fps) and fps > 0 else 30.0
        self.count = container_count(self.cap.get(cv2.CAP_PROP_FRAME_COUNT))

    def frames(self) -> Iterator[CameraFrame]:
        i = 0
        while True:
            try:
                ok, img = self.cap.read()
            except cv2.error as exc:  # a decoder failure mid-stream (out of memory, a corrupt packet)
                raise AscswError(f"{self.path}: cannot decode frame {i}: {str(exc).strip().splitlines()[-1][:200]}") from None
            if not ok:
                break
            check_size(img.shape[1], img.shape[0], f"{self.path}: frame {i}")  # a container that did not say
            t, stamp_ns, log_time = synthetic_stamp(i, self.fps)
            yield CameraFrame(i, t, stamp_ns, log_time, "camera_color_optical_frame", cv2.cvtColor(img, cv2.COLOR_BGR2RGB))
            i += 1
        if i == 0:
            raise AscswError(f"{self.path}: the video holds no decodable frames")

    def close(self) -> None:
        self.cap.release()


def open_source(path: Union[str, Path], **bag_options: Any) -> Source:
    kind = input_kind(path)
    if kind == "video":
        return VideoSource(Path(path))
    if kind == "bag":
        from ascsw.runtime.io.bags import BagSource

        return BagSource(Path(path), **bag_options)
    return FolderSource(Path(path))
