"""ascsw-run on bags whose stamps do not only rise (issue 21.2): a jump costs only the frames it touches,
depth that pairs with nothing is reported, and such a run is never called complete."""
import json

import pytest

pytest.importorskip("rosbags")

from ascsw.cli import run as run_cli  # noqa: E402
from ascsw.data.oblique import render_sequence  # noqa: E402
from ascsw.data.rosbag import write_realsense_bag  # noqa: E402

N = 8


@pytest.fixture(scope="module")
def frames():
    seq = render_sequence(23, 0, frames=N, width=160, height=120, supersample=1)
    return list(seq), seq.info["intrinsics"]


def run(tmp_path, tiny_bundle, capsys, **bag):
    fs, k = bag.pop("frames")
    path = tmp_path / "in_bag"
    write_realsense_bag(path, fs, k, ros=2, **bag)
    out = tmp_path / "out"
    rc = run_cli.main([str(path), "--bundle", str(tiny_bundle), "-o", str(out), "-q"])
    text = capsys.readouterr()
    return rc, json.loads((out / "summary.json").read_text()), text


def test_one_colour_frame_stamped_a_second_in_the_past(tmp_path, tiny_bundle, frames, capsys):
    rc, s, text = run(tmp_path, tiny_bundle, capsys, frames=frames, depth_log_offset_s=-0.001,
                      colour_stamp_shift={3: -1.0})
    assert rc == 3, text.err
    assert s["processed"] == N and s["frames_with_points"] == N - 1 and s["unpaired"] == 1
    assert s["complete"] is False
    assert any("paired with no colour frame" in n for n in s["notes"])  # frame 3's own depth


def test_depth_stamped_far_in_the_future_is_reported(tmp_path, tiny_bundle, frames, capsys):
    rc, s, text = run(tmp_path, tiny_bundle, capsys, frames=frames, depth_stamp_shift={i: 3600.0 for i in range(N)})
    assert rc == 3
    assert s["unpaired"] == N and s["depth_unmatched"] == N and s["frames_with_points"] == 0
    assert any(f"{N} depth messages paired with no colour frame" in n for n in s["notes"])
    assert f"{N} without paired depth" in text.out


def test_a_clock_reset_mid_recording_pairs_on_both_sides(tmp_path, tiny_bundle, frames, capsys):
    shift = {i: -50.0 for i in range(4, N)}
    rc, s, text = run(tmp_path, tiny_bundle, capsys, frames=frames, colour_stamp_shift=shift, depth_stamp_shift=shift)
    assert rc == 0, (s["notes"], text.err)
    assert s["frames_with_points"] == N and s["unpaired"] == 0 and s["complete"] is True
    assert any("jumped by more than a second 1 times" in n for n in s["notes"])


def test_depth_of_another_size_than_colour_is_refused_per_frame(tmp_path, tiny_bundle, frames, capsys):
    """Issue 21.3: depth 80x60 with colour 160x120 was projected with the colour intrinsics."""
    import cv2

    fs, k = frames

    class Small:
        def __init__(self, f):
            self.rgb, self.mask = f.rgb, f.mask
            self.depth = cv2.resize(f.depth, (80, 60), interpolation=cv2.INTER_NEAREST)

    rc, s, text = run(tmp_path, tiny_bundle, capsys, frames=([Small(f) for f in fs], k))
    assert rc == 3
    assert s["processed"] == N and s["frames_with_points"] == 0 and s["depth_failed"] == N
    assert "depth is 80x60 but the intrinsics are for 160x120" in s["depth_failures"][0]["error"]
    # the re-check: stdout had counted these as "8 with undecodable depth"; the depth decoded, its geometry is wrong
    assert s["depth_mismatched"] == N and s["depth_undecodable"] == 0
    assert {f["kind"] for f in s["depth_failures"]} == {"geometry"}
    assert "0 with undecodable depth" in text.out
    assert f"{N} with depth not matching the colour image or the intrinsics" in text.out
