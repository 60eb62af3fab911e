"""Pipeline.stream / submit / finish: the same results as process, the network one frame ahead on a worker."""
import threading

import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.runtime import DepthProjector, Pipeline, SlidingWindowFilter


def frames(count=6):
    from ascsw.data.oblique import render_sequence

    return [(f.rgb, f.depth, float(i)) for i, f in
            enumerate(render_sequence(45, 0, frames=count, width=320, height=240, supersample=1))]


def backends():
    from ascsw.runtime.sessions import openvino_available

    return ["onnxruntime"] + (["openvino"] if openvino_available() else [])


def pipeline(bundle, backend):
    return Pipeline.from_bundle(bundle, backend=backend, threads=1, sw={"kernel": (2, 1), "window": 3},
                                projector=DepthProjector(200, 200, 160, 120))


@pytest.mark.parametrize("overlap", [True, False])
@pytest.mark.parametrize("backend", backends())
def test_stream_gives_what_process_gives_frame_by_frame(lively_bundle, backend, overlap):
    seq = frames()
    one_by_one = pipeline(lively_bundle, backend)
    expected = [one_by_one.process(*f) for f in seq]
    streamed = pipeline(lively_bundle, backend)
    got = list(streamed.stream(iter(seq), overlap=overlap))
    assert [r.stamp for r in got] == [f[2] for f in seq]
    assert any(not np.array_equal(r.mask, r.filtered_mask) for r in expected)  # SW does something here
    for e, g in zip(expected, got):
        np.testing.assert_array_equal(g.mask, e.mask)
        np.testing.assert_array_equal(g.filtered_mask, e.filtered_mask)
        np.testing.assert_array_equal(g.points, e.points)
        assert set(g.timings) == set(e.timings)
        # total is the frame's own work: its stages, not the other frames' work between them
        parts = sum(v for k, v in g.timings.items() if k != "total")
        assert parts <= g.timings["total"] * 1.001 + 0.05 and g.timings["total"] < parts + 5
    # the worker is idle again: the pipeline can be used frame by frame, and closed
    np.testing.assert_array_equal(streamed.process(*seq[0]).mask, expected[0].mask)
    streamed.close()


class _Recorder:
    """A segmenter whose network on frame 1 and SW on frame 0 each wait for the other to have started: both get past
    the wait only when they run at the same time, as an overlapping pipeline runs them."""

    def __init__(self):
        self.sw_started, self.network_1_started = threading.Event(), threading.Event()
        self.threads = []
        self.network_saw_sw = self.sw_saw_network = False

    def segment_timed(self, rgb):
        self.threads.append(threading.current_thread().name)
        if int(rgb[0, 0, 0]) == 1:
            self.network_1_started.set()
            self.network_saw_sw = self.sw_started.wait(timeout=10)
        return (rgb[..., 0] > 0).astype(np.uint8) * 255, {"preprocess": 0.0, "inference": 0.0, "resize_back": 0.0}


class _SignallingFilter(SlidingWindowFilter):
    def __init__(self, seg):
        super().__init__(kernel=(1, 1), window=1, tolerance=0)
        self.seg, self.frames = seg, 0

    def update(self, mask):
        if self.frames == 0:
            self.seg.sw_started.set()
            self.seg.sw_saw_network = self.seg.network_1_started.wait(timeout=10)
        self.frames += 1
        return super().update(mask)


def test_sw_on_a_frame_runs_while_the_network_works_on_the_next():
    seg = _Recorder()
    pipe = Pipeline(seg, _SignallingFilter(seg))
    seq = [(np.full((8, 8, 3), i, np.uint8), None, None) for i in range(3)]
    results = list(pipe.stream(seq, overlap=True))
    assert seg.sw_saw_network and seg.network_saw_sw, "frame 1's network did not run while SW worked on frame 0"
    assert len(results) == 3 and all(t == "ascsw-network" for t in seg.threads)
    assert threading.current_thread().name not in seg.threads


def test_frames_are_finished_in_order_and_once(lively_bundle):
    pipe = pipeline(lively_bundle, "onnxruntime")
    seq = frames(3)
    a, b = pipe.submit(seq[0][0]), pipe.submit(seq[1][0])
    with pytest.raises(AscswError, match="in the order they were submitted"):
        pipe.finish(b)
    with pytest.raises(AscswError, match="finish\\(\\) them before process"):
        pipe.process(*seq[2])
    pipe.finish(a, seq[0][1])
    with pytest.raises(AscswError, match="already finished"):
        pipe.finish(a)
    pipe.discard(b)
    assert pipe.process(*seq[2]).points is not None


def test_a_failing_frame_raises_at_its_place_and_leaves_nothing_in_flight(lively_bundle):
    pipe = pipeline(lively_bundle, "onnxruntime")
    seq = frames(3)
    bad = [seq[0], (np.zeros((240, 320), np.uint8), None, 1.0), seq[2]]  # a 2-D "colour" frame
    got = []
    with pytest.raises(AscswError):
        for r in pipe.stream(bad, overlap=True):
            got.append(r.stamp)
    assert got == [0.0]
    assert pipe.process(*seq[2]).mask.shape == (240, 320)


def test_a_stream_stopped_early_leaves_nothing_in_flight(lively_bundle):
    pipe = pipeline(lively_bundle, "onnxruntime")
    seq = frames(4)
    for r in pipe.stream(seq, overlap=True):
        break
    pipe.reset()
    assert pipe.process(*seq[0]).stamp == 0.0


@pytest.mark.parametrize("device, threads, pays", [("GPU", None, True), ("CPU", None, False), ("CPU", 1, True),
                                                   ("CPU", 10_000, False)])
def test_the_network_runs_ahead_only_where_it_leaves_the_hardware_for_the_rest(device, threads, pays):
    class Engine:
        pass

    class Seg:
        engine = Engine()

    Seg.engine.device, Seg.engine.threads = device, threads
    assert Pipeline(Seg()).overlap_pays() is pays


def test_nothing_is_left_in_flight_when_a_caller_gives_up(lively_bundle):
    pipe = pipeline(lively_bundle, "onnxruntime")
    seq = frames(3)
    for f in seq:
        pipe.submit(f[0])
    pipe.discard_all()
    assert pipe.process(*seq[0]).stamp == 0.0
    pipe.close()
    assert pipe._worker is None and pipe.process(*seq[1]).stamp == 1.0


LEFT_IN_FLIGHT = """
import sys
import numpy as np
from ascsw.runtime import Pipeline
pipe = Pipeline.from_bundle(sys.argv[1], backend="onnxruntime", threads=1)
frames = [(np.full((240, 320, 3), i * 40, np.uint8), None, None) for i in range(3)]
assert len(list(pipe.stream(frames, overlap=True))) == 3
pipe.submit(frames[0][0])  # still in flight as the interpreter exits
print("exiting")
"""


def test_the_interpreter_exits_cleanly_with_a_frame_in_flight(lively_bundle):
    """The network's worker is a daemon: at exit it is given the frame it is on, so no engine is still running as
    the interpreter finalizes (which aborts the process: "terminate called without an active exception")."""
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-c", LEFT_IN_FLIGHT, str(lively_bundle)], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "exiting" in out.stdout, out.stderr[-500:]
    assert "terminate called" not in out.stderr
