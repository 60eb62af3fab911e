"""ascsw-node live on a real ROS 1 graph: roscore on 127.0.0.1, a RealSense-style bag played with `rosbag play`,
the node's outputs recorded with `rosbag record`, compared with what `ascsw-run` writes for the same bag.

Needs Debian's ROS 1 packages and .venv-ros (scripts/ros_env.sh); run by `bash scripts/ros_live.sh` (CI). Without
them the tests skip, unless ASCSW_REQUIRE_ROS=1 (CI sets it), where a missing part fails instead.
"""
import json
import signal
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.ros

rosbags = pytest.importorskip("rosbags")

from ascsw.data.oblique import render_sequence  # noqa: E402
from ascsw.data.rosbag import write_realsense_bag  # noqa: E402
from ascsw.testbeds.ros1 import Ros1Graph, read_log  # noqa: E402
from tests.conftest import ros_python  # noqa: E402

N = 24
MALFORMED_COLOUR = {5: {"height": 0}, 11: {"encoding": "yuv422"}, 17: {"data": np.zeros(10, np.uint8)}}
MALFORMED_DEPTH = {8: {"step": 3}}
TOPICS = ("/ascsw/cable_mask", "/ascsw/cable_points", "/diagnostics")


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    seq = render_sequence(41, 0, frames=N, width=640, height=480, supersample=1)
    path = tmp_path_factory.mktemp("bag") / "realsense.bag"
    write_realsense_bag(path, list(seq), seq.info["intrinsics"], ros=1, info_every_frame=True,
                        colour_fields=MALFORMED_COLOUR, depth_fields=MALFORMED_DEPTH)
    return path


def read_bag(path):
    """{topic: [(stamp_ns, frame_id, message)]} read with rosbags (neither the node nor rosbag wrote with it)."""
    from rosbags.highlevel import AnyReader

    out = {}
    with AnyReader([Path(path)]) as reader:
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            h = getattr(msg, "header", None)
            stamp = (h.stamp.sec * 10**9 + h.stamp.nanosec) if h is not None else None
            out.setdefault(conn.topic, []).append((stamp, h.frame_id if h is not None else None, msg))
    return out


def masks_and_clouds(messages):
    masks = {s: (fid, np.frombuffer(bytes(m.data), np.uint8).reshape(m.height, m.width))
             for s, fid, m in messages.get("/ascsw/cable_mask", [])}
    clouds = {s: (fid, np.frombuffer(bytes(m.data), "<f4").reshape(-1, 3))
              for s, fid, m in messages.get("/ascsw/cable_points", [])}
    return masks, clouds


def node_command(py, bundle, summary, *extra):
    return [py, "-m", "ascsw.cli.node", "--ros", "1", "--bundle", str(bundle), "--backend", "onnxruntime",
            "--threads", "1", "--summary-json", str(summary), *extra]


def test_the_node_live_on_a_roscore_equals_ascsw_run(tmp_path, lively_bundle, bag):
    from ascsw.cli import run as run_cli

    py = ros_python()
    offline = tmp_path / "offline"
    assert run_cli.main([str(bag), "--bundle", str(lively_bundle), "-o", str(offline), "-q", "--backend", "onnxruntime",
                         "--threads", "1"]) == 3  # the malformed frames make it incomplete
    want_masks, want_clouds = masks_and_clouds(read_bag(offline))
    # a comparison of empty masks would prove nothing: these have cable and floor in every frame
    fractions = [(m > 0).mean() for _, m in want_masks.values()]
    assert sum(f > 0.01 for f in fractions) >= len(fractions) // 2 and max(fractions) < 0.99, fractions
    assert sum(len(c) for _, c in want_clouds.values()) > 1000
    summary = tmp_path / "summary.json"
    with Ros1Graph(tmp_path / "graph") as graph:
        node = graph.start("node", node_command(py, lively_bundle, summary))
        graph.wait_for("subscribers", ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw",
                                       "/camera/aligned_depth_to_color/camera_info"], proc=node)
        record = graph.start("record", ["rosbag", "record", "-O", str(tmp_path / "live.bag"), *TOPICS])
        graph.wait_for("subscribers", TOPICS, proc=record)
        play = graph.start("play", ["rosbag", "play", "-r", "0.1", "--quiet", str(bag)])  # 3 Hz: slow enough on a loaded machine
        assert play.wait(300) == 0, read_log(play)
        time.sleep(3.0)  # the last frames through the node, two diagnostics periods
        assert node.poll() is None, read_log(node)  # still running after the malformed frames
        assert graph.stop(node, signal.SIGTERM) == 0, read_log(node)
        graph.stop(record, signal.SIGINT)
    log = read_log(node)
    assert f"ascsw-node stopped: received {N} colour frames" in log, log

    report = json.loads(summary.read_text())
    assert report["received"] == N and report["dropped"] == 0, json.dumps(report, indent=1) + "\n" + log
    assert report["failed"] == len(MALFORMED_COLOUR) and report["failed_by_reason"] == {"colour undecodable": 3}
    assert report["received"] == report["processed"] + report["dropped"] + report["failed"]
    assert report["depth_failed_by_reason"] == {"undecodable": 1}

    live = read_bag(tmp_path / "live.bag")
    masks, clouds = masks_and_clouds(live)
    stamps = sorted(want_masks)
    assert sorted(masks) == stamps and len(stamps) == N - len(MALFORMED_COLOUR)
    for s in stamps:  # each output carries its input's stamp and frame id; masks and points equal ascsw-run's
        assert masks[s][0] == want_masks[s][0] == "camera_color_optical_frame"
        np.testing.assert_array_equal(masks[s][1], want_masks[s][1])
    assert sorted(clouds) == sorted(want_clouds) and len(clouds) == len(stamps) - 1  # frame 8's depth was malformed
    for s in clouds:
        np.testing.assert_array_equal(clouds[s][1], want_clouds[s][1])
    # the masks of frames 18-23, after the last malformed frame (17), are among those: the node went on

    diags = [m for _, _, m in live["/diagnostics"]]
    values = {kv.key: kv.value for kv in diags[-1].status[0].values}
    assert values["received"] == str(N) and values["failed"] == "3" and values["dropped"] == "0"
    assert values["failed: colour undecodable"] == "3" and "image" in values["last error (colour undecodable)"]
    assert diags[-1].status[0].level in (0, 1) and len(diags) >= 3


def test_a_bundle_that_cannot_be_trusted_ends_the_node_before_it_subscribes(tmp_path, tiny_bundle):
    import shutil

    py = ros_python()
    bad = tmp_path / "bad"
    shutil.copytree(tiny_bundle, bad)
    (bad / "model.int8.onnx").write_bytes(b"tampered")
    with Ros1Graph(tmp_path / "graph") as graph:
        for name, cmd, words in (
                ("tampered", node_command(py, bad, tmp_path / "s.json"), "does not match its sha256"),
                ("pinned", node_command(py, tiny_bundle, tmp_path / "s.json", "--expect-sha256", "0" * 64),
                 "not the expected"),
                ("precision", node_command(py, tiny_bundle, tmp_path / "s.json", "_precision:=int4"),
                 "'int4' is not one of")):
            proc = graph.start(name, cmd)
            assert proc.wait(120) == 1, read_log(proc)
            log = read_log(proc)
            assert words in log and "Traceback" not in log, log
            assert not any("ascsw_node" in n for nodes in graph.state()["subscribers"].values() for n in nodes)
