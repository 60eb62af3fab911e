"""A labelled recording as an evaluation sequence: colour frames from a bag, ground truth on a mask topic.

Label masks are images (mono8, rgb8 or compressed; nonzero = cable) paired with the colour frames by header
stamp, as depth is for `ascsw-run`. Recordings are often labelled sparsely: a colour frame with no mask
still goes through SW, so the filter sees the real frame rate, but is not scored. A colour frame that cannot
be decoded cannot be scored or filtered: it is counted in ``skipped`` and reported. Where the bag has aligned
depth (found by RealSense naming, as `ascsw-run` finds it) and a camera_info, each frame carries its paired depth
and :meth:`LabelledBag.intrinsics` the camera's, so the obstacle metrics can be computed (in the camera's optical
frame: a bag holds no camera height or pitch here).
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator, Optional

from ascsw.errors import AscswError
from ascsw.runtime.io.frames import LabelledFrame


class LabelledBag:
    def __init__(self, path: Path | str, mask_topic: Optional[str], colour_topic: Optional[str] = None,
                 pair_tolerance: float = 0.005):
        from ascsw.runtime.io.bags import BagSource

        self.root = Path(path)
        if not mask_topic:
            with BagSource(self.root, colour_topic=colour_topic, find_depth=False) as probe:
                listing = ", ".join(f"{t} ({m})" for t, m in sorted(probe.topics.items()))
            raise AscswError(f"{self.root} is a bag: name its label topic with --label-topic. Topics: {listing}")
        self.source = BagSource(self.root, colour_topic=colour_topic, label_topic=mask_topic,
                                label_tolerance=pair_tolerance, find_depth=True)
        self.mask_topic = mask_topic
        self.info = {"kind": "bag", "colour_topic": self.source.colour_topic, "mask_topic": mask_topic,
                     "depth_topic": self.source.depth_topic, "info_topic": self.source.info_topic}
        self.skipped = 0
        self._intrinsics: Optional[dict] = None

    def __len__(self) -> int:
        return self.source.count or 0

    def intrinsics(self) -> Optional[dict]:
        """The camera_info's fx, fy, cx, cy (and width, height where it gives them), or None without one."""
        if self._intrinsics is None:
            from ascsw.runtime.io.ros_messages import camera_info_k

            info = self.source.camera_info()
            k = None if info is None else camera_info_k(info)
            if k is None or len(k) != 9:
                return None
            out = {"fx": float(k[0]), "fy": float(k[4]), "cx": float(k[2]), "cy": float(k[5])}
            for name in ("width", "height"):
                v = info.get(name) if isinstance(info, dict) else getattr(info, name, None)
                if isinstance(v, int) and v > 0:
                    out[name] = int(v)
            self._intrinsics = out
        return self._intrinsics

    def frames(self) -> Iterator[LabelledFrame]:
        """(rgb, ground truth bool mask or None when unlabelled, paired depth or None), in recording order."""
        for frame in self.source.frames():
            if frame.error:
                self.skipped += 1
                continue
            label = frame.label
            gt = None if label is None else (label.max(axis=-1) if label.ndim == 3 else label) > 0
            yield LabelledFrame(frame.rgb, gt, frame.depth)

    def close(self) -> None:
        self.source.close()
