"""A labelled recording as an evaluation sequence: colour frames from a bag, ground truth on a mask topic.

Label masks are images (mono8, mono16, rgb8 or compressed PNG; nonzero = cable, the rule of every label source:
ascsw.runtime.io.images.label_mask) paired with the colour frames by header
stamp, as depth is for `ascsw-run`. Recordings are often labelled sparsely: a colour frame with no mask
still goes through SW, so the filter sees the real frame rate, but is not scored. A colour frame that cannot
be decoded cannot be scored or filtered: it is counted in ``skipped`` and reported. What the labels lost is said
in ``notes`` once the frames are read (and on stderr, once per bag): label masks that paired with no colour
frame (a stamp glitch: one colour frame stamped a second early cost its label silently), label masks that could
not be read, colour stamps that jumped, colour frames skipped. Where the bag has aligned depth (found by RealSense
naming, as `ascsw-run` finds it) and a camera_info, each frame carries its paired depth and :meth:`LabelledBag.intrinsics` the camera's, so the obstacle metrics can be computed (in the camera's optical
frame: a bag holds no camera height or pitch here).
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Iterator, List, Optional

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
        self.notes: List[str] = []
        self._said = False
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
        self.skipped, frames, labelled, unreadable = 0, 0, 0, []
        for frame in self.source.frames():
            if frame.error:
                self.skipped += 1
                continue
            frames += 1
            labelled += frame.label is not None
            if frame.label_error:
                unreadable.append(frame.label_error)
            yield LabelledFrame(frame.rgb, frame.label, frame.depth)  # bool already: the one label rule, in the source
        self.notes = self._label_notes(frames, labelled, unreadable)
        if self.notes and not self._said:  # the evaluation reads a bag once per model: said once
            self._said = True
            for note in self.notes:
                print(f"note: {self.root}: {note}", file=sys.stderr, flush=True)

    def _label_notes(self, frames: int, labelled: int, unreadable: List[str]) -> List[str]:
        """What cost frames their labels, from the pairing's counts; nothing when every label found its frame."""
        stats, notes = self.source.stats, []
        lost = stats.get("label_secondary_unmatched", 0)
        if lost:
            notes.append(f"{lost} label mask(s) on {self.mask_topic} paired with no colour frame (their stamps match "
                         f"none within {self.source.label_tolerance * 1e3:g} ms: a colour stamp glitch, or another "
                         "clock); the frames they label are not scored")
        if unreadable:
            notes.append(f"{len(unreadable)} label mask(s) could not be read and their frames are not scored; first: "
                         f"{unreadable[0]}")
        if stats.get("label_undecodable"):
            notes.append(f"{stats['label_undecodable']} label message(s) could not be read for their stamp")
        if stats.get("label_stamp_jumps"):
            notes.append(f"the colour stamps jumped by more than a second {stats['label_stamp_jumps']} time(s); "
                         "pairing went on after each jump")
        if self.skipped:
            notes.append(f"{self.skipped} colour frame(s) could not be decoded and were skipped")
        if notes:
            notes.append(f"{labelled} of {frames} decoded frames carry a label and are scored")
        return notes

    def close(self) -> None:
        self.source.close()
