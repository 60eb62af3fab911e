"""The overhead benchmark's peer is the same network with the same settings, and its report holds together."""
import numpy as np
import pytest

from ascsw.data.oblique import render_sequence
from ascsw.runtime import DepthProjector, Pipeline


@pytest.mark.parametrize("backend", ["onnxruntime", "openvino"])
def test_the_bare_call_computes_what_the_runtime_computes(tiny_bundle, backend):
    if backend == "openvino":
        pytest.importorskip("openvino")
    from benchmarks import bench_overhead

    seq = render_sequence(3, 0, frames=4, width=320, height=240, supersample=1)
    frames, k = list(seq), seq.info["intrinsics"]
    pipe = Pipeline.from_bundle(tiny_bundle, precision="fp32", backend=backend, threads=1,
                                projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"]))
    seg = pipe.segmenter
    x = seg.preprocess(frames[0].rgb)
    bare = (bench_overhead.BareOpenVino if backend == "openvino" else bench_overhead.BareOnnxruntime)(seg, x)
    bare()
    np.testing.assert_array_equal(bare.output(), seg.infer(x))  # a like-for-like peer: the same network, settings
    r = bench_overhead.measure(pipe, frames, iterations=6, warmup=1)
    assert set(r["variants"]) == {"bare", "score", "process"} and all(v["n"] == 6 for v in r["variants"].values())
    assert r["ratio_process_to_bare"] == pytest.approx(r["variants"]["process"]["p50"] / r["variants"]["bare"]["p50"])
    assert {"preprocess", "inference", "sw", "projection", "total"} <= set(r["stages_ms"])
    b = bench_overhead.in_blocks(pipe, frames, rounds=3, length=4)  # 2 timed calls per block, 1 block per step a round
    assert all(v["n"] == 6 for v in b["variants"].values())
    assert b["ratio_stream_to_bare"] == pytest.approx(b["variants"]["stream"]["p50"] / b["variants"]["bare"]["p50"])
    assert b["ratio_inference_to_bare"] == pytest.approx(b["variants"]["inference"]["p50"] / b["variants"]["bare"]["p50"])


def test_rounds_against_benchmark_app_rotate_and_divide_their_own_medians(monkeypatch):
    """Each round's ratios are that round's medians over that round's benchmark_app median, and the order of the
    three steps rotates round by round (a stand-in benchmark_app, bare call and pipeline record the calls)."""
    from benchmarks import bench_overhead

    calls, medians = [], iter([10.0, 20.0, 40.0])

    def fake_app(path, threads, seconds):
        calls.append("app")
        return {"median_ms": next(medians), "command": "benchmark_app"}

    class Bare:
        def __init__(self, seg, x):
            pass

        def __call__(self):
            calls.append("bare")

    class Seg:
        backend = "openvino"

        def preprocess(self, rgb):
            return rgb

    class Pipe:
        segmenter = Seg()

        def reset(self):
            pass

        def process(self, rgb, depth):
            calls.append("process")

        def stream(self, frames, overlap=None):
            for _ in frames:
                calls.append("stream")
                yield None

    class Frame:
        rgb = depth = None

    monkeypatch.setattr(bench_overhead, "benchmark_app", fake_app)
    monkeypatch.setattr(bench_overhead, "BareOpenVino", Bare)
    out = bench_overhead.against_benchmark_app(Pipe(), [Frame()], "model.onnx", 1, rounds=3, seconds=0.05)
    steps = [c for i, c in enumerate(calls) if i == 0 or calls[i - 1] != c or c == "app"]
    assert steps == ["app", "bare", "process", "stream", "bare", "process", "stream", "app",
                     "process", "stream", "app", "bare"]
    assert [r["benchmark_app_ms"] for r in out["rounds"]] == [10.0, 20.0, 40.0]
    for r in out["rounds"]:
        assert r["ratio"] == pytest.approx(r["process_ms"] / r["benchmark_app_ms"])
        assert r["stream_ratio"] == pytest.approx(r["stream_ms"] / r["benchmark_app_ms"])
        assert r["bare_ratio"] == pytest.approx(r["bare_ms"] / r["benchmark_app_ms"])
    assert out["ratio_median"] == pytest.approx(sorted(r["ratio"] for r in out["rounds"])[1])
