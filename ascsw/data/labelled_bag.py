"""A labelled recording as an evaluation sequence: colour frames from a bag, ground truth on a mask topic.

Label masks are images (mono8, rgb8 or compressed; nonzero = cable) paired with the colour frames by header
stamp, as depth is for `ascsw-run`. Recordings are often labelled sparsely: a colour frame with no mask
still goes through SW, so the filter sees the real frame rate, but is not scored.
"""
from __future__ import annotations

from pathlib import Path
from typing import Iterator, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError


class LabelledBag:
    def __init__(self, path: Path | str, mask_topic: Optional[str], colour_topic: Optional[str] = None,
                 pair_tolerance: float = 0.005):
        from ascsw.runtime.io.bags import BagSource

        self.root = Path(path)
        self.source = BagSource(self.root, colour_topic=colour_topic)
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(self.source.topics.items()))
        if not mask_topic:
            self.source.close()
            raise AscswError(f"{self.root} is a bag: name its label topic with --mask-topic. Topics: {listing}")
        if mask_topic not in self.source.topics:
            self.source.close()
            raise AscswError(f"{self.root}: --mask-topic {mask_topic} is not in the bag; topics: {listing}")
        # the source pairs a second image topic with the colour frames by stamp; here that topic is the labels
        self.source.depth_topic = mask_topic
        self.source.tolerance = float(pair_tolerance)
        self.mask_topic = mask_topic
        self.info = {"kind": "bag", "colour_topic": self.source.colour_topic, "mask_topic": mask_topic}
        self.skipped = 0  # colour frames that could not be decoded

    def __len__(self) -> int:
        return self.source.count

    def frames(self) -> Iterator[Tuple[np.ndarray, Optional[np.ndarray], None]]:
        """(rgb, ground truth bool mask or None when unlabelled, no depth), in recording order."""
        for frame in self.source.frames():
            if frame.error:
                self.skipped += 1
                continue
            label = frame.depth
            gt = None if label is None else (label.max(axis=-1) if label.ndim == 3 else label) > 0
            yield frame.rgb, gt, None

    def close(self) -> None:
        self.source.close()
