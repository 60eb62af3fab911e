"""The node core without ROS: what it publishes equals the offline pipeline; it drops instead of queueing,
survives bad messages, waits for a valid camera_info, and accounts for every frame."""
import time

import numpy as np
import pytest

from ascsw.data.oblique import render_sequence
from ascsw.runtime.node.core import OK, WARN, NodeCore
from ascsw.runtime.node.params import validate
from ascsw.runtime.node.run import build_pipeline
from ascsw.runtime.pipeline import Pipeline
from tests.runtime.node.fakes import Recorder, camera_info, image, wait_for

T0 = float(int(time.time()))  # stamps on the clock the latency is measured against
N = 10


@pytest.fixture(scope="module")
def sequence():
    seq = render_sequence(31, 0, frames=N, width=160, height=120, supersample=1)
    return list(seq), seq.info["intrinsics"]


def settings(bundle, **kw):
    return validate({"bundle": str(bundle), "colour_topic": "/c", "depth_topic": "/d", "info_topic": "/i",
                     "backend": "onnxruntime", "threads": 1, **kw})


def core_for(bundle, clock_offset=0.0, pipeline=None, **kw):
    s = settings(bundle, **kw)
    rec = Recorder()
    core = NodeCore(pipeline or build_pipeline(s), s, rec, stamp_clock=lambda: time.time() + clock_offset,
                    diagnostics_every=0.2)
    core.start()
    return core, rec


def feed(core, frames, k, times, wait=True, depth=True):
    core.on_camera_info(camera_info(k))
    for f, t in zip(frames, times):
        core.on_colour(image(f.rgb, t))
        if depth:
            core.on_depth(image(f.depth, t + 0.003))
        if wait:
            wait_for(core.idle)


def accounted(snap):
    return snap["received"] == snap["processed"] + snap["dropped"] + snap["failed"]


def test_played_slowly_the_node_publishes_what_the_offline_pipeline_gives(tiny_bundle, sequence):
    frames, k = sequence
    core, rec = core_for(tiny_bundle)
    feed(core, frames, k, [T0 + i / 30 for i in range(N)])
    wait_for(lambda: len(rec.masks) == N)
    snap = core.stop()
    assert snap["processed"] == N and snap["dropped"] == 0 and snap["failed"] == 0 and accounted(snap)
    offline = Pipeline.from_bundle(tiny_bundle, backend="onnxruntime", threads=1, camera_info=camera_info(k).__dict__)
    for f, (hdr, mask), (_, frame_id, pts) in zip(frames, rec.masks, rec.clouds):
        r = offline.process(f.rgb, f.depth)
        np.testing.assert_array_equal(mask, r.filtered_mask)
        np.testing.assert_array_equal(pts, r.points)
        assert frame_id == "camera_color_optical_frame"
    assert [round(h.stamp.sec + h.stamp.nanosec * 1e-9, 6) for h, _ in rec.masks] == \
        [round(T0 + i / 30, 6) for i in range(N)]
    assert snap["latency_stamp_ms"]["p50"] > 0 and snap["latency_arrival_ms"]["p99"] > 0


class HeldPipeline:
    """Wraps a pipeline; each frame waits in process() until the test lets it go (or ``delay`` passes)."""

    def __init__(self, pipe, delay=None):
        import threading

        self.pipe, self.delay = pipe, delay
        self.segmenter, self.sw = pipe.segmenter, pipe.sw
        self.calls = 0
        self.entered = threading.Event()
        self.go = threading.Event()

    @property
    def projector(self):
        return self.pipe.projector

    @projector.setter
    def projector(self, p):
        self.pipe.projector = p

    def reset(self):
        self.pipe.reset()

    def overlap_pays(self):
        return False  # frame by frame: process() is what it holds

    def process(self, rgb, depth=None, stamp=None):
        self.calls += 1
        self.entered.set()
        self.go.wait(self.delay)
        return self.pipe.process(rgb, depth, stamp)


def test_faster_input_drops_frames_instead_of_queueing_them(tiny_bundle, sequence):
    frames, k = sequence
    held = HeldPipeline(build_pipeline(settings(tiny_bundle)))
    core, rec = core_for(tiny_bundle, pipeline=held)
    core.on_camera_info(camera_info(k))
    for i in range(60):  # the first frame is in flight and held there; 59 more arrive meanwhile
        f = frames[i % N]
        core.on_colour(image(f.rgb, T0 + i / 200))
        core.on_depth(image(f.depth, T0 + i / 200 + 0.001))
        if i == 0:
            assert held.entered.wait(30)
        assert (core._slot is not None) + core._pairer.waiting <= 1  # never a backlog
    held.go.set()
    wait_for(core.idle)
    snap = core.stop()
    assert accounted(snap) and snap["received"] == 60
    assert snap["processed"] == held.calls == 2  # the held one, then the newest one
    assert snap["dropped_by_reason"] == {"replaced by a newer frame": 58}
    last = rec.masks[-1][0].stamp
    assert abs(last.sec + last.nanosec * 1e-9 - (T0 + 59 / 200)) < 1e-6  # the newest frame, not the oldest


@pytest.mark.parametrize("override, reason", [({"height": 0}, "width and height must be positive"),
                                              ({"data": b"\0" * 10}, "image data holds 10 bytes"),
                                              ({"encoding": "yuv422_yuy2"}, "unsupported image encoding")])
def test_a_malformed_colour_image_is_counted_and_the_node_goes_on(tiny_bundle, sequence, override, reason):
    frames, k = sequence
    core, rec = core_for(tiny_bundle, depth_topic="")
    core.on_camera_info(camera_info(k))
    for i, f in enumerate(frames[:4]):
        core.on_colour(image(f.rgb, T0 + i / 30, **(override if i == 1 else {})))
        wait_for(core.idle)
    snap = core.stop()
    assert snap["failed_by_reason"] == {"colour undecodable": 1} and snap["processed"] == 3 and accounted(snap)
    assert reason in snap["last_error"]["colour undecodable"]
    assert len(rec.masks) == 3


def test_a_malformed_depth_costs_only_that_frames_points(tiny_bundle, sequence):
    frames, k = sequence
    core, rec = core_for(tiny_bundle)
    core.on_camera_info(camera_info(k))
    for i, f in enumerate(frames[:4]):
        core.on_colour(image(f.rgb, T0 + i / 30))
        core.on_depth(image(f.depth, T0 + i / 30 + 0.003, **({"step": 3} if i == 2 else {})))
        wait_for(lambda: core.stats.processed == i + 1)
    snap = core.stop()
    assert snap["processed"] == 4 and len(rec.clouds) == 3 and snap["depth_failed_by_reason"] == {"undecodable": 1}


@pytest.mark.parametrize("bad", [{"k": [0.0] * 9}, {"k": [float("nan")] + [1.0] * 8}, {"k": [1.0] * 4},
                                 {"width": 10, "height": 10},
                                 # adv3 F5, by the replay's one rule: not a camera matrix, skew, D of the wrong length
                                 {"k": [100.0, 0, 80, 0, 100, 60, 0, 0, 0]}, {"k": [100.0, 9, 80, 0, 100, 60, 0, 0, 1]},
                                 {"distortion_model": "plumb_bob", "d": [0.1, 0.0, 0.0]}])
def test_an_unusable_camera_info_is_refused_until_a_valid_one_comes(tiny_bundle, sequence, bad):
    frames, k = sequence
    core, rec = core_for(tiny_bundle)
    core.on_camera_info(camera_info(k, **bad))
    core.on_camera_info(camera_info(k, **bad))
    for i, f in enumerate(frames[:3]):
        core.on_colour(image(f.rgb, T0 + i / 30))
        core.on_depth(image(f.depth, T0 + i / 30 + 0.003))
        wait_for(lambda: core.stats.processed == i + 1)
    assert rec.clouds == [] and len(rec.masks) == 3  # masks only meanwhile
    refused = [lvl for lvl, t in rec.logs if "camera_info on /i refused" in t]
    assert refused == [WARN]  # one warning, not one per message
    core.on_camera_info(camera_info(k))
    core.on_colour(image(frames[3].rgb, T0 + 0.1))
    core.on_depth(image(frames[3].depth, T0 + 0.103))
    wait_for(lambda: core.stats.processed == 4)
    snap = core.stop()
    assert len(rec.clouds) == 1 and snap["depth_failed_by_reason"] == {"no camera_info yet": 3}


def test_without_camera_info_it_warns_every_few_seconds_naming_the_topic(tiny_bundle, sequence):
    frames, k = sequence
    s = settings(tiny_bundle)
    rec = Recorder()
    now = [100.0]
    core = NodeCore(build_pipeline(s), s, rec, clock=lambda: now[0], warn_every=5.0)
    core.on_depth(image(frames[0].depth, T0))
    for step in range(12):
        now[0] += 1.0
        core.tick()
    warnings = [t for _, t in rec.logs if "no valid camera_info on /i yet" in t]
    assert len(warnings) == 3  # at 1 s, 6 s and 11 s


def test_a_resolution_or_intrinsics_change_rebuilds_the_projector_and_resets_sw(tiny_bundle):
    big = render_sequence(32, 0, frames=3, width=320, height=240, supersample=1)
    small = render_sequence(32, 1, frames=3, width=160, height=120, supersample=1)
    core, rec = core_for(tiny_bundle)
    t = T0
    for seq in (big, small):
        core.on_camera_info(camera_info(seq.info["intrinsics"]))
        for f in seq:
            t += 1 / 30
            core.on_colour(image(f.rgb, t))
            core.on_depth(image(f.depth, t + 0.003))
            wait_for(core.idle)
    snap = core.stop()
    assert snap["processed"] == 6 and len(rec.clouds) == 6 and not snap["depth_failed_by_reason"]
    assert [m.shape for _, m in rec.masks] == [(240, 320)] * 3 + [(120, 160)] * 3
    assert any("camera_info on /i changed" in t for _, t in rec.logs)


def test_colour_without_depth_publishes_masks_only_and_says_so_once(tiny_bundle, sequence):
    frames, k = sequence
    s = settings(tiny_bundle)
    rec = Recorder()
    now = [0.0]
    core = NodeCore(build_pipeline(s), s, rec, clock=lambda: now[0], depth_timeout=1.0)
    core.start()
    core.on_camera_info(camera_info(k))
    for i, f in enumerate(frames):
        now[0] += 0.5
        core.on_colour(image(f.rgb, T0 + i / 2))
        now[0] += 0.2  # past max_wait: a frame that waited for depth goes on without it
        core.tick()
        wait_for(core.idle)
    snap = core.stop()
    assert snap["processed"] == N and snap["masks_only"] == N and rec.clouds == []
    assert len([t for _, t in rec.logs if "colour frames arrive without depth on /d" in t]) == 1


def test_frames_out_of_stamp_order_are_all_accounted_for(tiny_bundle, sequence):
    frames, k = sequence
    core, rec = core_for(tiny_bundle)
    times = [T0 + i / 30 for i in range(N)]
    times[4], times[5] = times[5] - 2.0, times[4] + 3.0  # a glitch back, one forward
    feed(core, frames, k, times)
    snap = core.stop()
    assert accounted(snap) and snap["processed"] == N and snap["failed"] == 0
    assert len(rec.clouds) >= N - 2  # the glitched frames still pair with their own depth (same offset)


def test_a_bundle_changed_after_start_is_not_read_again(tiny_bundle, sequence, tmp_path):
    import shutil

    frames, k = sequence
    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    core, rec = core_for(b)
    feed(core, frames[:2], k, [T0, T0 + 0.033])
    for f in b.glob("*.onnx"):
        f.write_bytes(b"tampered")
    feed(core, frames[2:4], k, [T0 + 0.066, T0 + 0.1])
    snap = core.stop()
    assert snap["processed"] == 4 and snap["failed"] == 0


def test_diagnostics_carry_the_statistics_and_the_health(tiny_bundle, sequence):
    frames, k = sequence
    core, rec = core_for(tiny_bundle)
    feed(core, frames[:3], k, [T0 + i / 30 for i in range(3)])
    core.publish_diagnostics()
    level, message, values = rec.diag[-1]
    assert level == OK and values["received"] == "3" and values["processed"] == "3" and values["dropped"] == "0"
    assert float(values["latency arrival->publish p50 (ms)"]) > 0 and "Hz out" in message
    core.stop()


def test_stamps_on_another_clock_are_not_reported_as_latency(tiny_bundle, sequence):
    frames, k = sequence
    core, rec = core_for(tiny_bundle, clock_offset=-1e8)  # the bag's 2027 stamps on a 1970 clock
    feed(core, frames[:2], k, [T0, T0 + 0.033])
    snap = core.stop()
    assert snap["latency_stamp_ms"] == {} and snap["stamp_off_clock"] == 2 and snap["latency_arrival_ms"]


def test_stop_counts_what_was_still_waiting(tiny_bundle, sequence):
    frames, k = sequence
    held = HeldPipeline(build_pipeline(settings(tiny_bundle)), delay=30)
    core, rec = core_for(tiny_bundle, pipeline=held)
    core.on_camera_info(camera_info(k))
    core.on_colour(image(frames[0].rgb, T0))
    core.on_depth(image(frames[0].depth, T0 + 0.003))
    assert held.entered.wait(30)
    core.on_colour(image(frames[1].rgb, T0 + 1 / 30))
    core.on_depth(image(frames[1].depth, T0 + 1 / 30 + 0.003))  # waits for the worker
    core.on_colour(image(frames[2].rgb, T0 + 2 / 30))  # waits for a depth that never comes (or for the worker)
    held.go.set()
    snap = core.stop()
    assert accounted(snap) and snap["received"] == 3 and snap["processed"] >= 1
    assert snap["dropped_by_reason"].get("shutdown", 0) + snap["dropped_by_reason"].get("replaced by a newer frame", 0) \
        == 3 - snap["processed"]
    assert "received 3 colour frames" in core.summary()


def test_frames_over_the_sw_component_bound_are_counted_and_reported(tiny_bundle, sequence):
    """A noise burst bounded by SW (runtime/filter.py max_matched) is visible to the operator, not silent."""
    from ascsw.runtime import SlidingWindowFilter

    class EveryFrameOverTheBound(SlidingWindowFilter):  # the filter's own bound is tested in test_filter.py
        def update(self, mask):
            self.frames_over_bound += 1
            return super().update(mask)

    frames, k = sequence
    pipe = build_pipeline(settings(tiny_bundle))
    pipe.sw = EveryFrameOverTheBound()
    core, rec = core_for(tiny_bundle, pipeline=pipe)
    feed(core, frames[:3], k, [T0 + i / 30 for i in range(3)])
    core.publish_diagnostics()
    values = rec.diag[-1][2]
    snap = core.stop()
    assert snap["sw_over_bound"] == 3 and values["SW frames over the component bound"] == "3"
    assert "3 noisy masks over SW's component bound" in core.summary()


def test_a_binned_camera_info_gives_the_binned_image_its_intrinsics(tiny_bundle, sequence):
    """adv3 F4: a camera_info for a 2x2 binned image (width/height and K at the calibrated resolution) refused
    every depth as "intrinsics for another size"; the node now applies binning as image_geometry does."""
    frames, k = sequence
    full = {**k, "fx": 2 * k["fx"], "fy": 2 * k["fy"], "cx": 2 * k["cx"], "cy": 2 * k["cy"],
            "width": 2 * k["width"], "height": 2 * k["height"]}
    core, rec = core_for(tiny_bundle)
    core.on_camera_info(camera_info(full, binning_x=2, binning_y=2))
    for i, f in enumerate(frames[:2]):
        core.on_colour(image(f.rgb, T0 + i / 30))
        core.on_depth(image(f.depth, T0 + i / 30 + 0.003))
        wait_for(lambda: core.stats.processed == i + 1)
    snap = core.stop()
    assert len(rec.clouds) == 2 and not snap["depth_failed_by_reason"]
    p = core.pipeline.projector
    assert (p.fx, p.cx, p.image_size) == (k["fx"], k["cx"], (k["height"], k["width"]))


def test_with_frames_waiting_the_next_network_runs_beside_this_frames_sw_and_the_output_is_unchanged(
        tiny_bundle, sequence):
    """Frames faster than a (slowed) network, on a pipeline where the overlap pays: a frame already waiting when
    the network ends has its network started before the frame before it is finished, and what is published is
    what the offline pipeline gives on the frames that were processed, in their order (SW's state included)."""
    frames, k = sequence
    pipe = build_pipeline(settings(tiny_bundle))
    if not pipe.overlap_pays():  # threads=1: it pays with a second core; the rule itself: tests/runtime/test_pipeline.py
        pytest.skip("one core: the network's one thread leaves nothing for the overlap")
    segment = pipe.segmenter.segment_timed

    def slow_network(rgb):
        time.sleep(0.05)
        return segment(rgb)

    pipe.segmenter.segment_timed = slow_network
    beside = []
    finish = pipe.finish

    def recording_finish(pending, depth=None, stamp=None):
        beside.append(len(pipe._in_flight) > 1)  # another frame's network already submitted
        return finish(pending, depth, stamp)

    pipe.finish = recording_finish
    core, rec = core_for(tiny_bundle, pipeline=pipe)
    core.on_camera_info(camera_info(k))
    stamps = [T0 + i / 100 for i in range(N)]
    for f, t in zip(frames, stamps):
        core.on_colour(image(f.rgb, t))
        core.on_depth(image(f.depth, t + 0.001))
        time.sleep(0.02)
    wait_for(core.idle)
    snap = core.stop()
    assert accounted(snap) and snap["failed"] == 0 and any(beside)
    published = [m[0].stamp.sec + m[0].stamp.nanosec * 1e-9 for m in rec.masks]
    order = [min(range(N), key=lambda i: abs(stamps[i] - p)) for p in published]
    assert order == sorted(order) and len(order) == snap["processed"] >= 2
    offline = Pipeline.from_bundle(tiny_bundle, backend="onnxruntime", threads=1, camera_info=camera_info(k).__dict__)
    clouds = {(h.stamp.sec, h.stamp.nanosec): pts for h, _, pts in rec.clouds}
    assert len(clouds) >= 2
    for i, (hdr, mask) in zip(order, rec.masks):
        r = offline.process(frames[i].rgb, frames[i].depth)
        np.testing.assert_array_equal(mask, r.filtered_mask)
        if (hdr.stamp.sec, hdr.stamp.nanosec) in clouds:  # a frame released before its depth has no cloud
            np.testing.assert_array_equal(clouds[(hdr.stamp.sec, hdr.stamp.nanosec)], r.points)


def test_a_camera_info_change_while_a_frame_is_ahead_applies_from_the_next_frame_taken(lively_bundle, sequence):
    """Overlapped, a new camera_info is taken with the next frame the worker takes: the frame whose network was
    already running is projected with the old intrinsics, every later one with the new, and SW starts over there
    (the lively model: masks with cables in them on every CPU, so that the two intrinsics give different clouds)."""
    from ascsw.runtime import DepthProjector

    frames, k = sequence
    pipe = build_pipeline(settings(lively_bundle))
    if not pipe.overlap_pays():
        pytest.skip("one core: the network's one thread leaves nothing for the overlap")
    segment = pipe.segmenter.segment_timed
    pipe.segmenter.segment_timed = lambda rgb: (time.sleep(0.05), segment(rgb))[1]
    taken_before, changed = [], [False]  # frames whose network started before the new camera_info was given
    submit = pipe.submit
    pipe.submit = lambda rgb: (changed[0] or taken_before.append(rgb.copy()), submit(rgb))[1]
    core, rec = core_for(lively_bundle, pipeline=pipe)
    wider = {**k, "fx": k["fx"] * 1.25, "fy": k["fy"] * 1.25}
    core.on_camera_info(camera_info(k))
    stamps = [T0 + i / 100 for i in range(N)]
    for i, (f, t) in enumerate(zip(frames, stamps)):
        if i == N // 2:
            changed[0] = True
            core.on_camera_info(camera_info(wider))
        core.on_colour(image(f.rgb, t))
        core.on_depth(image(f.depth, t + 0.001))
        time.sleep(0.02)
    wait_for(core.idle)
    core.stop()
    by_stamp = {(h.stamp.sec, h.stamp.nanosec): pts for h, _, pts in rec.clouds}
    offline = Pipeline.from_bundle(lively_bundle, backend="onnxruntime", threads=1)
    projectors = {name: DepthProjector(q["fx"], q["fy"], q["cx"], q["cy"], image_size=(q["height"], q["width"]))
                  for name, q in (("old", k), ("new", wider))}
    seen = []
    for hdr, mask in rec.masks:
        i = min(range(N), key=lambda j: abs(stamps[j] - (hdr.stamp.sec + hdr.stamp.nanosec * 1e-9)))
        if seen and seen[-1][1] == "old" and (hdr.stamp.sec, hdr.stamp.nanosec) in by_stamp:
            pts = by_stamp[(hdr.stamp.sec, hdr.stamp.nanosec)]
            r = offline.process(frames[i].rgb)  # SW state as the node's, until the switch is found
            now = next((n for n, p in projectors.items()
                        if np.array_equal(p.project(r.filtered_mask, frames[i].depth), pts)), None)
            if now == "new":  # the switch: SW reset there, so this frame is the first of a new sequence
                offline.reset()
                r = offline.process(frames[i].rgb)
        else:
            r = offline.process(frames[i].rgb)
        np.testing.assert_array_equal(mask, r.filtered_mask)
        pts = by_stamp.get((hdr.stamp.sec, hdr.stamp.nanosec))
        label = next((n for n, p in projectors.items()
                      if pts is not None and np.array_equal(p.project(r.filtered_mask, frames[i].depth), pts)), None)
        assert pts is None or label is not None, f"frame {i}'s cloud matches neither intrinsics"
        seen.append((i, label or (seen[-1][1] if seen else "old")))
    labels = [name for _, name in seen]
    assert all(len(p) for p in by_stamp.values())  # clouds the two intrinsics tell apart
    assert labels[0] == "old" and labels[-1] == "new" and labels == sorted(labels, key=("old", "new").index)
    ahead = [i for i, _ in seen if any(np.array_equal(frames[i].rgb, b) for b in taken_before)]
    assert ahead and all(dict(seen)[i] == "old" for i in ahead)  # started before the change: the old intrinsics


def test_the_projectors_compiled_paths_load_before_the_node_subscribes(tiny_bundle):
    """The projector comes at the first camera_info; what it compiles is loaded with the pipeline, or the first
    frames would go by without points while numba loads (~0.7 s) in the camera_info callback."""
    from ascsw.runtime import compiled, projector

    if not compiled.allowed():
        pytest.skip("needs numba (the fast-sw extra)")
    projector._load_projection.cache_clear()
    build_pipeline(settings(tiny_bundle))
    assert projector._load_projection.cache_info().currsize == 1
