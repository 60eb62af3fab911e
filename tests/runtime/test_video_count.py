"""A video's frame count as the container states it (runtime/io/sources.py container_count, adv3 F10): a count
OpenCV reports for a container that does not know (a raw MJPEG stream: about -2**63) is no count; and raw MJPEG
streams themselves refused (adv3 F9)."""

import cv2
import numpy as np
import pytest

from ascsw.cli import run as run_cli
from ascsw.runtime.io.sources import VideoSource, container_count


@pytest.mark.parametrize("value, count", [(240.0, 240), (0.0, None), (-1.0, None), (-9.223372036854776e18, None),
                                          (float("nan"), None), (float("inf"), None), (1e15, None)])
def test_only_a_plausible_count_is_a_count(value, count):
    assert container_count(value) == count


def raw_mjpeg(path, sizes):
    """JPEGs back to back (a camera's MJPEG dump): FFmpeg probes it by content, it has no frame count."""
    path.write_bytes(b"".join(cv2.imencode(".jpg", np.full((h, w, 3), 40, np.uint8))[1].tobytes() for w, h in sizes))
    return path


def test_a_raw_mjpeg_stream_is_refused_before_any_frame_is_decoded(tmp_path, tiny_bundle, capsys):
    """adv3 F9: OpenCV scales every frame of such a stream to the first one's size, so a frame far over the pixel
    cap (here 3000x3000 among 160x120 ones, under a lowered cap) was decoded whole and never seen by the cap."""
    from ascsw.errors import AscswError

    video = raw_mjpeg(tmp_path / "raw.avi", [(160, 120), (3000, 3000), (160, 120)])
    with pytest.raises(AscswError, match="raw MJPEG stream .*image folder.*remux"):
        VideoSource(video)
    out = tmp_path / "out"
    assert run_cli.main([str(video), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "raw MJPEG stream" in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_a_video_in_a_container_still_reads(tmp_path):
    video = str(tmp_path / "ok.avi")
    writer = cv2.VideoWriter(video, cv2.VideoWriter_fourcc(*"MJPG"), 10, (160, 120))
    for i in range(3):
        writer.write(np.full((120, 160, 3), 40 * i, np.uint8))
    writer.release()
    source = VideoSource(video)
    assert source.count == 3 and len(list(source.frames())) == 3


@pytest.mark.parametrize("content", [b"", b"not a video" * 500])
def test_a_video_that_does_not_open_is_one_line_without_ffmpegs_own(tmp_path, tiny_bundle, content):
    """FFmpeg writes its error (moov atom not found) to fd 2 from native code, and reads its log level once per
    process: so a process of its own."""
    import subprocess
    import sys

    video = tmp_path / "empty.mp4"
    video.write_bytes(content)
    done = subprocess.run([sys.executable, "-m", "ascsw.cli.run", str(video), "--bundle", str(tiny_bundle), "-o",
                           str(tmp_path / "out"), "-q"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 1
    assert done.stderr.strip().splitlines() == [f"ascsw-run: error: cannot open video {video}: unreadable or an "
                                                "unsupported codec"], done.stderr
