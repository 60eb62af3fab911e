"""Non-bag inputs for ascsw-run: an image folder (optionally with depth/ and sequence.json) or a video file."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, Iterator, Optional

import cv2
import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.io.bags import BagFrame

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")
VIDEO_EXTS = (".mp4", ".avi", ".mkv", ".mov", ".webm")


class FolderSource:
    """Frames in name order from DIR (or DIR/rgb, DIR/images); depth from DIR/depth/ with the same names."""

    def __init__(self, path: Path, fps: float = 30.0):
        self.path = Path(path)
        sub = next((self.path / d for d in ("rgb", "images") if (self.path / d).is_dir()), self.path)
        self.files = sorted(p for p in sub.iterdir() if p.suffix.lower() in IMAGE_EXTS)
        if not self.files:
            raise AscswError(f"{self.path} holds no images ({', '.join(IMAGE_EXTS)}); nothing to run")
        self.depth_dir = self.path / "depth" if (self.path / "depth").is_dir() else None
        meta = self.path / "sequence.json"
        self.info: Dict[str, Any] = json.loads(meta.read_text()) if meta.is_file() else {}
        self.fps = float(self.info.get("fps", fps))
        self.count, self.unpaired, self.depth_topic = len(self.files), 0, "depth/" if self.depth_dir else None

    def camera_info(self) -> Optional[Dict[str, Any]]:
        k = self.info.get("intrinsics")
        if not k:
            return None
        return {"k": [k["fx"], 0, k["cx"], 0, k["fy"], k["cy"], 0, 0, 1]}

    def frames(self) -> Iterator[BagFrame]:
        for i, f in enumerate(self.files):
            img = cv2.imread(str(f), cv2.IMREAD_COLOR)
            error = None if img is not None else f"cannot read {f.name}"
            rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB) if img is not None else np.zeros((0, 0, 3), np.uint8)
            depth = None
            if self.depth_dir is not None:
                d = self.depth_dir / f.name
                depth = cv2.imread(str(d), cv2.IMREAD_UNCHANGED) if d.is_file() else None
                if depth is None:
                    self.unpaired += 1
            t = i / self.fps
            yield BagFrame(i, t, (int(t), int(round((t - int(t)) * 1e9))), int(t * 1e9), "camera_color_optical_frame",
                           rgb, depth, error)

    def close(self) -> None:
        pass


class VideoSource:
    def __init__(self, path: Path):
        self.path = Path(path)
        self.cap = cv2.VideoCapture(str(self.path))
        if not self.cap.isOpened():
            raise AscswError(f"cannot open video {self.path}: unreadable or an unsupported codec")
        self.fps = self.cap.get(cv2.CAP_PROP_FPS) or 30.0
        self.count = int(self.cap.get(cv2.CAP_PROP_FRAME_COUNT)) or 0
        self.unpaired, self.depth_topic = 0, None

    def camera_info(self) -> None:
        return None

    def frames(self) -> Iterator[BagFrame]:
        i = 0
        while True:
            ok, img = self.cap.read()
            if not ok:
                break
            t = i / self.fps
            yield BagFrame(i, t, (int(t), int(round((t - int(t)) * 1e9))), int(t * 1e9), "camera_color_optical_frame",
                           cv2.cvtColor(img, cv2.COLOR_BGR2RGB), None)
            i += 1
        if i == 0:
            raise AscswError(f"{self.path}: the video holds no decodable frames")

    def close(self) -> None:
        self.cap.release()


def open_source(path: str, **bag_options: Any):
    from ascsw.runtime.io.bags import BagSource

    p = Path(path)
    if not p.exists():
        raise AscswError(f"input {p} does not exist; give a ROS 1 .bag, a ROS 2 bag folder or .mcap/.db3, "
                         "an image folder or a video file")
    if p.is_file() and p.suffix.lower() in VIDEO_EXTS:
        return VideoSource(p)
    return BagSource(p, **bag_options) if looks_like_bag(p) else FolderSource(p)


def looks_like_bag(path: Path) -> bool:
    """A ROS 1 .bag or ROS 2 .mcap/.db3 file, or a ROS 2 bag folder (metadata.yaml or storage files)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file() or any(path.glob("*.mcap")) or any(path.glob("*.db3"))
    return path.suffix.lower() not in VIDEO_EXTS
