"""A labelled recording as an evaluation sequence: colour frames from a bag, ground truth on a mask topic.

Label masks are images (mono8, mono16, rgb8 or compressed PNG; nonzero = cable, the rule of every label source:
ascsw.runtime.io.images.label_mask) paired with the colour frames by header
stamp, as depth is for `ascsw-run`. Recordings are often labelled sparsely: a colour frame with no mask
still goes through SW, so the filter sees the real frame rate, but is not scored. A colour frame that cannot
be decoded cannot be scored or filtered: it is counted in ``skipped`` and reported. What the labels lost is said
in ``notes`` once the frames are read (and on stderr, once per bag): label masks that paired with no colour
frame (a stamp glitch: one colour frame stamped a second early cost its label silently), label masks that could
not be read, colour stamps that jumped, colour frames skipped.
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
                                label_tolerance=pair_tolerance, find_depth=False)
        self.mask_topic = mask_topic
        self.info = {"kind": "bag", "colour_topic": self.source.colour_topic, "mask_topic": mask_topic}
        self.skipped = 0
        self.notes: List[str] = []
        self._said = False

    def __len__(self) -> int:
        return self.source.count or 0

    def frames(self) -> Iterator[LabelledFrame]:
        """(rgb, ground truth bool mask or None when unlabelled, no depth), in recording order."""
        self.skipped, frames, labelled, unreadable = 0, 0, 0, []
        for frame in self.source.frames():
            if frame.error:
                self.skipped += 1
                continue
            frames += 1
            labelled += frame.label is not None
            if frame.label_error:
                unreadable.append(frame.label_error)
            yield LabelledFrame(frame.rgb, frame.label, None)  # bool already: the one label rule, in the source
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
