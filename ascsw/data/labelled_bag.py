"""A labelled recording as an evaluation sequence: colour frames from a bag, ground truth on a mask topic.

Label masks are images (mono8, mono16, rgb8 or compressed PNG; nonzero = cable, the rule of every label source:
ascsw.runtime.io.images.label_mask) paired with the colour frames by header
stamp, as depth is for `ascsw-run`. Recordings are often labelled sparsely: a colour frame with no mask
still goes through SW, so the filter sees the real frame rate, but is not scored. A colour frame that cannot
be decoded cannot be scored or filtered: it is counted in ``skipped`` and reported.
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
                                label_tolerance=pair_tolerance, find_depth=False)
        self.mask_topic = mask_topic
        self.info = {"kind": "bag", "colour_topic": self.source.colour_topic, "mask_topic": mask_topic}
        self.skipped = 0

    def __len__(self) -> int:
        return self.source.count or 0

    def frames(self) -> Iterator[LabelledFrame]:
        """(rgb, ground truth bool mask or None when unlabelled, no depth), in recording order."""
        for frame in self.source.frames():
            if frame.error:
                self.skipped += 1
                continue
            yield LabelledFrame(frame.rgb, frame.label, None)  # bool already: the one label rule, in the source

    def close(self) -> None:
        self.source.close()
