"""ascsw-run on bags whose camera geometry is not one fixed mode (adv3 F1-F3, F11): a camera that changes mode
mid-recording, camera_info per frame, a recalibration, unaligned depth, colour that fails to decode."""
import json

import numpy as np
import pytest

pytest.importorskip("rosbags")
mcap_reader = pytest.importorskip("mcap_ros2.reader")

from ascsw.cli import run as run_cli  # noqa: E402
from ascsw.data.oblique import render_sequence  # noqa: E402
from ascsw.data.rosbag import write_realsense_bag  # noqa: E402
from ascsw.runtime.projector import DepthProjector  # noqa: E402

N, SWITCH = 6, 3  # frames; the camera changes mode at frame SWITCH


@pytest.fixture(scope="module")
def modes():
    small = render_sequence(23, 0, frames=N, width=160, height=120, supersample=1)
    large = render_sequence(23, 0, frames=N, width=320, height=240, supersample=1)
    frames = list(small)[:SWITCH] + list(large)[SWITCH:]
    return frames, small.info["intrinsics"], large.info["intrinsics"]


def run(bag, out, *extra):
    rc = run_cli.main([str(bag), "--bundle", str(run.bundle), "-o", str(out), "-q", "--voxel", "0", *extra])
    return rc, json.loads((out / "summary.json").read_text()) if out.exists() else None


@pytest.fixture(autouse=True)
def _bundle(lively_bundle):
    run.bundle = lively_bundle  # its masks are not empty: the points are checked, not vacuous


def output(out):
    masks, clouds = {}, {}
    with open(next(out.glob("*.mcap")), "rb") as f:
        for msg in mcap_reader.read_ros2_messages(f):
            m = msg.ros_msg
            stamp = (m.header.stamp.sec, m.header.stamp.nanosec)
            if msg.channel.topic == "/ascsw/cable_mask":
                masks[stamp] = np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.width)
            else:
                clouds[stamp] = np.frombuffer(bytes(m.data), "<f4").reshape(-1, 3)
    return [masks[s] for s in sorted(masks)], [clouds.get(s) for s in sorted(masks)]


def expected_points(k, mask, depth):
    return DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"], voxel_size=0).project(mask, depth)


@pytest.mark.parametrize("how", ["camera_info without a size", "--intrinsics"])
def test_a_mode_change_under_intrinsics_without_a_size_refuses_the_later_depth(tmp_path, modes, how):
    """F1: the 160x120 K was used for the 320x240 frames (points 3x too wide), exit 0 and complete."""
    frames, k_small, _ = modes
    bag = write_realsense_bag(tmp_path / "bag", frames, k_small, info_fields={0: {"width": 0, "height": 0}})
    extra = ["--intrinsics", *(str(k_small[n]) for n in ("fx", "fy", "cx", "cy"))] if how == "--intrinsics" else []
    rc, s = run(bag, tmp_path / "out", *extra)
    assert rc == 3 and not s["complete"] and s["processed"] == N
    assert s["depth_mismatched"] == N - SWITCH and s["frames_with_points"] == SWITCH
    assert all(d["index"] >= SWITCH and "carry no image size" in d["error"] and "--intrinsics" in d["error"]
               for d in s["depth_failures"])
    masks, clouds = output(tmp_path / "out")
    assert len(masks) == N and all(c is None for c in clouds[SWITCH:])  # masks kept, no wrong points


def test_camera_info_with_every_frame_follows_a_mode_change(tmp_path, modes):
    """F2: only the first camera_info was read; the 320x240 frames were refused with advice naming the topic in use."""
    frames, k_small, k_large = modes
    bag = write_realsense_bag(tmp_path / "bag", frames, k_small, info_every_frame=True,
                              frame_intrinsics={SWITCH: k_large})
    rc, s = run(bag, tmp_path / "out")
    assert rc == 0 and s["complete"] and s["frames_with_points"] == N, s
    assert any("changed 1 times" in n for n in s["notes"])
    masks, clouds = output(tmp_path / "out")
    assert sum(len(c) for c in clouds[SWITCH:]) > 0
    for i in range(N):
        k = k_small if i < SWITCH else k_large
        np.testing.assert_allclose(clouds[i], expected_points(k, masks[i], frames[i].depth), rtol=1e-5, atol=1e-5)


def test_a_recalibration_at_the_same_size_is_used(tmp_path, modes):
    """F2: a K that changes with the size unchanged was silently ignored."""
    frames, k_small, _ = modes
    small = render_sequence(23, 0, frames=N, width=160, height=120, supersample=1)
    k_new = {**k_small, "fx": k_small["fx"] * 1.5, "cx": k_small["cx"] + 4}
    bag = write_realsense_bag(tmp_path / "bag", list(small), k_small, info_every_frame=True,
                              frame_intrinsics={SWITCH: k_new})
    rc, s = run(bag, tmp_path / "out")
    assert rc == 0 and any("changed 1 times" in n for n in s["notes"])
    masks, clouds = output(tmp_path / "out")
    assert sum(len(c) for c in clouds[SWITCH:]) > 0
    for i, f in enumerate(small):
        k = k_small if i < SWITCH else k_new
        np.testing.assert_allclose(clouds[i], expected_points(k, masks[i], f.depth), rtol=1e-5, atol=1e-5)


def test_a_size_without_its_camera_info_names_what_is_missing(tmp_path, modes):
    """F2: the refusal said "use the camera_info of the depth image (aligned_depth_to_color)" while it was in use."""
    frames, k_small, _ = modes
    bag = write_realsense_bag(tmp_path / "bag", frames, k_small, info_every_frame=True,  # every info says 160x120
                              info_fields={i: {"width": 160, "height": 120} for i in range(N)})
    rc, s = run(bag, tmp_path / "out")
    assert rc == 3 and s["depth_mismatched"] == N - SWITCH
    err = s["depth_failures"][0]["error"]
    assert "no camera_info on /camera/camera/aligned_depth_to_color/camera_info seen for a 320x240 image" in err
    assert "use the camera_info of the depth image" not in err


@pytest.mark.parametrize("ros, topic", [(2, "/camera/camera/depth/image_rect_raw"), (1, "/camera/depth/image_rect_raw")])
@pytest.mark.parametrize("named", [False, True])
def test_unaligned_depth_is_not_paired_with_colour(tmp_path, modes, capsys, ros, topic, named):
    """F3: depth/image_rect_raw (the depth camera's own frame) was picked by default and projected with the colour
    camera_info: wrong points, complete, no note."""
    frames, k_small, _ = modes
    info = topic.replace("depth/image_rect_raw", "color/camera_info")
    bag = write_realsense_bag(tmp_path / ("bag.bag" if ros == 1 else "bag"), frames[:SWITCH], k_small, ros=ros,
                              depth_topic=topic, info_topic=info)
    rc, s = run(bag, tmp_path / "out", *(["--depth-topic", topic] if named else []))
    assert rc == 3 and not s["complete"] and s["processed"] == SWITCH and s["frames_with_points"] == 0
    assert s["depth_topic"] is None
    assert [n for n in s["notes"] if topic in n and "align_depth.enable:=true" in n and "not aligned" in n]
    assert not any("no depth in the input" in n for n in s["notes"])
    rc = run_cli.main([str(bag), "--bundle", str(run.bundle), "-o", str(tmp_path / "o2"), "-q", "--require-depth"])
    err = capsys.readouterr().err
    assert rc == 1 and "align_depth.enable:=true" in err and len(err.strip().splitlines()) == 1


def test_colour_that_fails_to_decode_keeps_its_depth_out_of_the_unmatched_count(tmp_path, modes, capsys):
    """F11: 16-bit colour was refused per frame, and its depth was counted as "paired with no colour frame
    (... another clock ...)". No frame is processed, so nothing is written: the run's one message says it all,
    the notes included."""
    frames, k_small, _ = modes
    mono = [type("F", (), {"rgb": (f.rgb[..., 0].astype(np.uint16) * 256), "depth": f.depth})() for f in frames[:SWITCH]]
    bag = write_realsense_bag(tmp_path / "bag", mono, k_small, colour_encoding="mono16")
    capsys.readouterr()
    rc, s = run(bag, tmp_path / "out")
    err = capsys.readouterr().err
    assert rc == 1 and s is None and f"({SWITCH} read, {SWITCH} failed: frame 0:" in err and "not colour" in err, err
    assert "another clock" not in err and "paired with no" not in err, err
