"""A video's frame count as the container states it (runtime/io/sources.py container_count, adv3 F10): a count
OpenCV reports for a container that does not know (a raw MJPEG stream: about -2**63) is no count."""
import json

import cv2
import numpy as np
import pytest

from ascsw.cli import run as run_cli
from ascsw.runtime.io.sources import VideoSource, container_count


@pytest.mark.parametrize("value, count", [(240.0, 240), (0.0, None), (-1.0, None), (-9.223372036854776e18, None),
                                          (float("nan"), None), (float("inf"), None), (1e15, None)])
def test_only_a_plausible_count_is_a_count(value, count):
    assert container_count(value) == count


def test_a_raw_mjpeg_stream_is_a_container_that_does_not_say(tmp_path, tiny_bundle, capsys):
    video = tmp_path / "raw.avi"  # JPEGs back to back: FFmpeg probes it by content, with no frame count
    video.write_bytes(b"".join(cv2.imencode(".jpg", np.full((120, 160, 3), 40 * i, np.uint8))[1].tobytes()
                               for i in range(4)))
    assert VideoSource(video).count is None
    out = tmp_path / "out"
    assert run_cli.main([str(video), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["frames"] == s["processed"] == 4 and s["container_frames"] is None and s["complete"]
    assert not any("the container says" in n for n in s["notes"]), s["notes"]
