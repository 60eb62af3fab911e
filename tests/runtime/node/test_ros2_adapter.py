"""The ROS 2 adapter's plumbing, run against a stand-in for rclpy and the message packages (rclpy cannot be
installed here). The stand-in only records what the adapter asks of it; what is checked is the adapter's own
wiring: parameters declared and read, subscriptions made after the pipeline loaded, messages built from the
core's outputs with the colour frame's header, diagnostics, the summary on a stop signal."""
import json
import sys
import threading
import time
import types
from types import SimpleNamespace

import pytest

from ascsw.data.oblique import render_sequence
from ascsw.errors import AscswError
from tests.runtime.node.fakes import camera_info, image


class Msg:
    def __init__(self, **kw):
        self.header = SimpleNamespace(stamp=SimpleNamespace(sec=0, nanosec=0), frame_id="")
        self.__dict__.update(kw)


class FakeNode:
    def __init__(self, name, params):
        self.name, self.params = name, params
        self.declared, self.subs, self.pubs, self.logs = {}, {}, {}, []
        self.destroyed = False

    def declare_parameter(self, name, default):
        self.declared[name] = default
        return SimpleNamespace(value=self.params.get(name, default))

    def create_publisher(self, kind, topic, qos):
        pub = SimpleNamespace(kind=kind, sent=[])
        pub.publish = pub.sent.append
        self.pubs[topic] = pub
        return pub

    def create_subscription(self, kind, topic, callback, qos):
        self.subs[topic] = (kind, callback, qos)

    def get_clock(self):
        def now():
            ns = time.time_ns()
            return SimpleNamespace(nanoseconds=ns, to_msg=lambda: SimpleNamespace(sec=ns // 10**9, nanosec=ns % 10**9))
        return SimpleNamespace(now=now)

    def get_logger(self):
        log = self.logs.append
        return SimpleNamespace(info=log, warning=log, error=log)

    def get_name(self):
        return self.name

    def destroy_node(self):
        self.destroyed = True


@pytest.fixture
def fake_rclpy(monkeypatch):
    """rclpy, rclpy.qos, rclpy.signals and the message modules, as the adapter imports them."""
    state = SimpleNamespace(node=None, params={}, inbox=[], init_args=None, shut=False)
    rclpy = types.ModuleType("rclpy")

    def init(args=None, signal_handler_options=None):
        state.init_args = (args, signal_handler_options)

    def create_node(name):
        state.node = FakeNode(name, state.params)
        return state.node

    def spin_once(node, timeout_sec=None):
        """One message per spin; ("published", n) holds the rest back until n masks are out (played slowly)."""
        if state.inbox:
            topic, msg = state.inbox[0]
            if topic != "published":
                node.subs[topic][1](msg)
            elif len(node.pubs["/ascsw/cable_mask"].sent) < msg:
                time.sleep(0.01)
                return
            state.inbox.pop(0)
        time.sleep(0.001)

    rclpy.init, rclpy.create_node, rclpy.spin_once = init, create_node, spin_once
    rclpy.ok = lambda: not state.shut
    rclpy.try_shutdown = lambda: setattr(state, "shut", True)
    qos = types.ModuleType("rclpy.qos")
    qos.qos_profile_sensor_data = "sensor-data"
    signals = types.ModuleType("rclpy.signals")
    signals.SignalHandlerOptions = SimpleNamespace(NO="no")
    modules = {"rclpy": rclpy, "rclpy.qos": qos, "rclpy.signals": signals}
    for pkg, names in (("sensor_msgs", ("Image", "CameraInfo", "PointCloud2", "PointField")), ("std_msgs", ("Header",)),
                       ("diagnostic_msgs", ("DiagnosticArray", "DiagnosticStatus", "KeyValue"))):
        mod = types.ModuleType(f"{pkg}.msg")
        for n in names:
            setattr(mod, n, type(n, (Msg,), {}))
        modules[pkg], modules[f"{pkg}.msg"] = types.ModuleType(pkg), mod
    for name, mod in modules.items():
        monkeypatch.setitem(sys.modules, name, mod)
    yield state


def test_the_adapter_wires_the_core_to_ros2(fake_rclpy, tiny_bundle, tmp_path):
    from ascsw.runtime.node import ros2

    seq = render_sequence(33, 0, frames=3, width=160, height=120, supersample=1)
    k = seq.info["intrinsics"]
    fake_rclpy.params = {"bundle": str(tiny_bundle), "backend": "onnxruntime", "threads": 1, "voxel": 0.0}
    t0 = time.time()
    fake_rclpy.inbox = [("/camera/camera/aligned_depth_to_color/camera_info", camera_info(k))]
    for i, f in enumerate(seq):
        fake_rclpy.inbox += [("/camera/camera/color/image_raw", image(f.rgb, t0 + i / 30)),
                             ("/camera/camera/aligned_depth_to_color/image_raw", image(f.depth, t0 + i / 30 + 0.003)),
                             ("published", i + 1)]

    def stop_when_published():
        deadline = time.time() + 120
        while time.time() < deadline and (fake_rclpy.node is None or "/ascsw/cable_mask" not in fake_rclpy.node.pubs
                                          or len(fake_rclpy.node.pubs["/ascsw/cable_mask"].sent) < 3):
            time.sleep(0.05)
        time.sleep(1.2)  # one diagnostics period
        stop.set()

    # a stop signal raised in this process would be delivered after torch has run here, which crashes CPython on
    # this stack; the signal path itself is tested in a clean process below (and live in the ROS 1 test)
    stop = threading.Event()
    threading.Thread(target=stop_when_published, daemon=True).start()
    summary = tmp_path / "summary.json"
    assert ros2.run({"pair_tolerance": 0.01}, ["-p", "x:=1"], summary_json=str(summary), stop=stop) == 0
    node = fake_rclpy.node
    assert fake_rclpy.init_args == (["ascsw-node", "--ros-args", "-p", "x:=1"], "no")
    assert set(node.declared) >= {"bundle", "colour_topic", "pair_tolerance", "voxel", "extrinsic"}
    assert node.declared["colour_topic"] == "/camera/camera/color/image_raw"  # the ROS 2 default was offered
    assert {t: q for t, (_, _, q) in node.subs.items()} == {
        "/camera/camera/color/image_raw": "sensor-data", "/camera/camera/aligned_depth_to_color/image_raw": "sensor-data",
        "/camera/camera/aligned_depth_to_color/camera_info": "sensor-data"}
    masks = node.pubs["/ascsw/cable_mask"].sent
    clouds = node.pubs["/ascsw/cable_points"].sent
    assert [m.encoding for m in masks] == ["mono8"] * 3 and len(clouds) == 3
    assert [m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for m in masks] == \
        pytest.approx([t0 + i / 30 for i in range(3)], abs=1e-6)
    assert all(c.header.frame_id == "camera_color_optical_frame" and c.point_step == 12 for c in clouds)
    assert [f.name for f in clouds[0].fields] == ["x", "y", "z"]
    diag = node.pubs["/diagnostics"].sent
    assert diag and diag[-1].status[0].level in (b"\x00", b"\x01") and diag[-1].status[0].name == "ascsw_node: cable detector"
    assert {kv.key for kv in diag[-1].status[0].values} >= {"received", "processed", "dropped", "failed"}
    report = json.loads(summary.read_text())
    assert report["received"] == report["processed"] == 3 and report["settings"]["pair_tolerance"] == "0.01"  # the flag won
    assert any("stopped: received 3 colour frames" in line for line in node.logs) and node.destroyed


def test_an_untrusted_bundle_ends_it_before_anything_subscribes(fake_rclpy, tmp_path):
    from ascsw.runtime.node import ros2

    fake_rclpy.params = {"bundle": str(tmp_path / "missing")}
    with pytest.raises(AscswError, match="is not a folder"):
        ros2.run({}, [])
    assert fake_rclpy.node.subs == {} and fake_rclpy.shut


@pytest.mark.parametrize("sig", ["SIGINT", "SIGTERM"])
def test_sigint_and_sigterm_stop_the_node(sig):
    """In a clean process (the node's own: no torch in it), either signal sets the stop event."""
    import subprocess

    code = ("import os, signal, sys; from ascsw.runtime.node.run import stop_event; e = stop_event(); "
            f"os.kill(os.getpid(), signal.{sig}); print('stopped' if e.wait(5) else 'not stopped')")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0 and out.stdout.strip() == "stopped", out.stderr


def test_a_summary_path_in_a_bundle_given_as_a_ros_parameter_is_refused_at_start(fake_rclpy, tiny_bundle, tmp_path):
    """A review: the CLI's check of --summary-json saw only the --bundle flag; with the bundle as a ROS parameter
    (the README's examples) the manifest was overwritten when the node stopped."""
    import shutil

    from ascsw.errors import AscswError
    from ascsw.runtime.node import ros2

    bundle = tmp_path / "bundle"
    shutil.copytree(tiny_bundle, bundle)
    manifest = (bundle / "manifest.json").read_bytes()
    fake_rclpy.params = {"bundle": str(bundle), "backend": "onnxruntime", "threads": 1}
    stop = threading.Event()
    stop.set()  # were the check missing, the node would stop at once and write its summary over the manifest
    with pytest.raises(AscswError, match="lies inside the input"):
        ros2.run({}, [], summary_json=str(bundle / "manifest.json"), stop=stop)
    assert (bundle / "manifest.json").read_bytes() == manifest
    assert not fake_rclpy.node.subs  # refused before the node subscribed, not at shutdown
