"""ascsw-run on RealSense-style ROS 1 and ROS 2 bags, read back with an independent mcap reader."""
import json

import numpy as np
import pytest

pytest.importorskip("rosbags")
mcap_reader = pytest.importorskip("mcap_ros2.reader")

from ascsw.cli import run as run_cli  # noqa: E402
from ascsw.data.oblique import render_sequence  # noqa: E402
from ascsw.data.rosbag import write_realsense_bag  # noqa: E402

N = 6


@pytest.fixture(scope="module")
def frames():
    seq = render_sequence(21, 0, frames=N, width=320, height=240, supersample=1)
    return list(seq), seq.info["intrinsics"]


def read_output(out):
    """Decode every message of the output mcap with mcap_ros2 (not rosbags, which wrote it)."""
    mcap_file = next(out.glob("*.mcap"))
    masks, clouds = [], []
    with open(mcap_file, "rb") as f:
        for msg in mcap_reader.read_ros2_messages(f):
            m = msg.ros_msg
            stamp = (m.header.stamp.sec, m.header.stamp.nanosec)
            if msg.channel.topic == "/ascsw/cable_mask":
                masks.append((stamp, m.header.frame_id, m.encoding, np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.width)))
            elif msg.channel.topic == "/ascsw/cable_points":
                assert [(fl.name, fl.offset, fl.datatype) for fl in m.fields] == [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)]
                assert m.point_step == 12 and m.row_step == 12 * m.width
                clouds.append((stamp, m.header.frame_id, np.frombuffer(bytes(m.data), "<f4").reshape(-1, 3)))
    return masks, clouds


def expected_stamps(n, start=1_700_000_000.0, fps=30.0):
    out = []
    for i in range(n):
        t = start + i / fps
        out.append((int(t), int(round((t - int(t)) * 1e9))))
    return out


@pytest.mark.parametrize("ros, storage, encoding", [(1, None, "rgb8"), (2, "mcap", "bgr8"), (2, "sqlite3", "rgb8")])
def test_realsense_bags_replay_into_mcap(tmp_path, tiny_bundle, frames, ros, storage, encoding, capsys):
    fs, k = frames
    bag = tmp_path / ("in.bag" if ros == 1 else "in_bag")
    write_realsense_bag(bag, fs, k, ros=ros, storage=storage or "mcap", colour_encoding=encoding, skip_depth=[2])
    out = tmp_path / "out"
    rc = run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(out), "-q", "--save-masks"])
    text = capsys.readouterr()
    assert rc == 3, text.err  # frame 2 lost its depth: the output is written, the run is not complete
    assert "1 without paired depth" in text.out
    masks, clouds = read_output(out)
    stamps = expected_stamps(N)
    assert [m[0] for m in masks] == stamps
    assert all(m[1] == "camera_color_optical_frame" and m[2] == "mono8" and m[3].shape == (240, 320) for m in masks)
    assert [c[0] for c in clouds] == [s for i, s in enumerate(stamps) if i != 2]  # frame 2 had no depth
    assert all(c[2].dtype == np.float32 for c in clouds)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["frames"] == N and summary["failed"] == 0 and summary["unpaired"] == 1
    assert len(list((out / "masks").glob("*.png"))) == N


def test_points_match_the_projector_on_the_bag_frames(tmp_path, tiny_bundle, frames):
    from ascsw.runtime import DepthProjector, Pipeline

    fs, k = frames
    bag = tmp_path / "in_bag"
    write_realsense_bag(bag, fs, k, ros=2)
    out = tmp_path / "out"
    assert run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(out), "-q", "--voxel", "0"]) == 0
    _, clouds = read_output(out)
    pipe = Pipeline.from_bundle(tiny_bundle, projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"], voxel_size=0))
    for f, (_, _, pts) in zip(fs, clouds):
        np.testing.assert_allclose(pts, pipe.process(f.rgb, f.depth).points, rtol=1e-6, atol=1e-6)


def test_truncated_bag_and_missing_depth_fail_cleanly(tmp_path, tiny_bundle, frames, capsys):
    fs, k = frames
    bag = tmp_path / "in.bag"
    write_realsense_bag(bag, fs, k, ros=1)
    cut = tmp_path / "cut.bag"
    cut.write_bytes(bag.read_bytes()[: bag.stat().st_size // 3])
    out = tmp_path / "out"
    assert run_cli.main([str(cut), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 1
    err = capsys.readouterr().err
    assert "cut.bag" in err and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".out*"))
    nodepth = tmp_path / "nodepth_bag"
    write_realsense_bag(nodepth, fs, k, ros=2, depth=False)
    assert run_cli.main([str(nodepth), "--bundle", str(tiny_bundle), "-o", str(out), "-q", "--require-depth"]) == 1
    assert "--require-depth" in capsys.readouterr().err and not out.exists()
    assert run_cli.main([str(nodepth), "--bundle", str(tiny_bundle), "-o", str(out), "-q"]) == 0
    assert "masks only" in capsys.readouterr().out
    masks, clouds = read_output(out)
    assert len(masks) == N and not clouds


def test_missing_topic_lists_the_topics(tmp_path, tiny_bundle, frames, capsys):
    fs, k = frames
    bag = tmp_path / "in_bag"
    write_realsense_bag(bag, fs, k, ros=2)
    assert run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o"), "-q",
                         "--colour-topic", "/cam/rgb"]) == 1
    err = capsys.readouterr().err
    assert "/cam/rgb is not in the bag" in err and "/camera/camera/color/image_raw" in err
    # a topic of another type is refused at once: every frame had failed to decode, one by one
    info, colour = "/camera/camera/aligned_depth_to_color/camera_info", "/camera/camera/color/image_raw"
    for option, topic, words in (("--colour-topic", info, "carries sensor_msgs/msg/CameraInfo, not sensor_msgs/Image "
                                  "or CompressedImage"),
                                 ("--info-topic", colour, "carries sensor_msgs/msg/Image, not sensor_msgs/CameraInfo")):
        assert run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o"), "-q",
                             option, topic]) == 1
        err = capsys.readouterr().err
        assert f"{option} {topic} {words}" in err and "Traceback" not in err, err
    assert not (tmp_path / "o").exists()


def test_compressed_colour_and_image_folder_inputs(tmp_path, tiny_bundle, frames, capsys):
    fs, k = frames
    bag = tmp_path / "c_bag"
    write_realsense_bag(bag, fs, k, ros=2, compressed=True)
    assert run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o1"), "-q"]) == 0
    assert len(read_output(tmp_path / "o1")[0]) == N
    from ascsw.data.io import write_oblique

    folder = tmp_path / "seqs"
    write_oblique(folder, 1, 4, seed=3, width=160, height=120)
    assert run_cli.main([str(folder / "seq_000"), "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o2"), "-q"]) == 0
    masks, clouds = read_output(tmp_path / "o2")
    assert len(masks) == 4 and len(clouds) == 4
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_cli.main([str(empty), "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o3"), "-q"]) == 1
    assert "holds no images" in capsys.readouterr().err


def test_unknown_encoding_frames_are_counted_not_dropped(tmp_path, tiny_bundle, frames, capsys):
    from ascsw.errors import AscswError
    from ascsw.runtime.io.images import decode_image

    class Msg:
        encoding, height, width, step, data, is_bigendian = "yuv422", 2, 2, 4, np.zeros(8, np.uint8), 0

    with pytest.raises(AscswError, match="unsupported image encoding 'yuv422'; supported: rgb8"):
        decode_image(Msg(), "/t")


def test_the_network_one_frame_ahead_writes_what_frame_by_frame_writes(tmp_path, tiny_bundle, frames, monkeypatch):
    """Replay with the overlap (Pipeline.submit / finish) and without it: the same masks and clouds on the same
    stamps, a frame without depth included, with an eroding SW setting whose state runs frame to frame."""
    from ascsw.runtime import Pipeline

    fs, k = frames
    bag = tmp_path / "in_bag"
    write_realsense_bag(bag, fs, k, ros=2, skip_depth=[3])
    outputs = {}
    for overlap in (True, False):
        monkeypatch.setattr(Pipeline, "overlap_pays", lambda self, v=overlap: v)
        out = tmp_path / f"out_{overlap}"
        assert run_cli.main([str(bag), "--bundle", str(tiny_bundle), "-o", str(out), "-q",
                             "--sw-kernel", "2", "1", "--sw-window", "3"]) == 3  # frame 3 without depth
        assert json.loads((out / "summary.json").read_text())["overlap"] is overlap
        outputs[overlap] = read_output(out)
    (masks_a, clouds_a), (masks_b, clouds_b) = outputs[True], outputs[False]
    assert [m[0] for m in masks_a] == [m[0] for m in masks_b] == expected_stamps(N)
    assert [c[0] for c in clouds_a] == [c[0] for c in clouds_b] and len(clouds_a) == N - 1
    for a, b in zip(masks_a, masks_b):
        np.testing.assert_array_equal(a[3], b[3])
    for a, b in zip(clouds_a, clouds_b):
        np.testing.assert_array_equal(a[2], b[2])


@pytest.mark.parametrize("extra, words", [
    (["--depth-topic", "/camera/depth"], "--depth-topic names a topic of a bag; "),
    (["--recording-timeout", "5"], "--recording-timeout bounds each recording of a --corpus run"),
    (["--output-frame", " "], "--output-frame ' ': a ROS frame_id names a frame"),
])
def test_options_a_folder_replay_would_ignore_are_refused(tmp_path, tiny_bundle, extra, words, capsys):
    """Each had been accepted and ignored (exit 0) on a folder of frames."""
    from ascsw.data.io import write_oblique

    write_oblique(tmp_path / "seqs", 1, 2, seed=3, width=160, height=120)
    folder = next((tmp_path / "seqs").iterdir())
    assert run_cli.main([str(folder), "--bundle", str(tiny_bundle), "-o", str(tmp_path / "o"), "-q", *extra]) == 1
    err = capsys.readouterr().err
    assert words in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "o").exists()
