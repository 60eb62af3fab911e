"""int8 quantisation with the calibrated ranges kept between tries: a fallback's retry gets the graph a fresh
calibration gives, without calibrating again."""
import numpy as np
import pytest

pytest.importorskip("onnx")

from ascsw.export import quantize  # noqa: E402

pytestmark = pytest.mark.skipif(not quantize.ranges_can_be_kept(), reason="this onnxruntime keeps no ranges file")


def frames(seed, n=3, size=(224, 224)):  # the tiny bundle's input
    rng = np.random.default_rng(seed)
    return [rng.normal(0, 1, (1, 3, *size)).astype(np.float32) for _ in range(n)]


def quantized_bytes(fp32, tmp_path, name, calibration, keep=(), ranges=None, ticks=None):
    out = tmp_path / f"{name}.onnx"
    tick = (lambda k: ticks.append(k)) if ticks is not None else None
    quantize.quantize_int8(fp32, out, calibration, "input", keep_fp32=list(keep), tick=tick, ranges=ranges)
    return out.read_bytes()


def test_a_retry_with_the_kept_ranges_is_the_graph_a_fresh_calibration_gives(tiny_bundle, tmp_path):
    import onnx

    fp32 = tiny_bundle / "model.onnx"
    keep = [n.name for n in onnx.load(str(fp32)).graph.node if n.op_type == "Conv"][-2:]
    ranges = tmp_path / "ranges.json"
    first = quantized_bytes(fp32, tmp_path, "first", frames(1), ranges=ranges)
    assert ranges.is_file() and first == quantized_bytes(fp32, tmp_path, "fresh_first", frames(1))
    ticks = []
    retry = quantized_bytes(fp32, tmp_path, "retry", frames(1), keep=keep, ranges=ranges, ticks=ticks)
    assert not ticks  # no frame was run again
    assert retry == quantized_bytes(fp32, tmp_path, "fresh_retry", frames(1), keep=keep)
    assert retry != first  # the kept nodes changed the graph
    # the comparison can fail: ranges from other frames give another graph
    other = tmp_path / "other.json"
    quantized_bytes(fp32, tmp_path, "other_first", frames(2), ranges=other)
    assert quantized_bytes(fp32, tmp_path, "other_retry", frames(1), keep=keep, ranges=other) != retry


def test_onnxruntime_runs_an_inner_conv_kept_in_fp32_in_int8_yet_not_the_first(tiny_bundle, tmp_path):
    """What the fallback's note ("still runs in int8 on onnxruntime's CPU") rests on: the CPU optimiser quantises
    again the fp32 weights of a conv between quantised tensors, while the first conv (fed by the fp32 input)
    stays fp32. Found on the default bundle, whose first two fallback tries changed no conv's precision."""
    import onnx

    fp32 = tiny_bundle / "model.onnx"
    convs = [n.name for n in onnx.load(str(fp32)).graph.node if n.op_type == "Conv"]
    ranges = tmp_path / "ranges.json"
    counts = {}
    for keep in ([], [convs[1]], [convs[0]]):
        out = tmp_path / f"q{len(counts)}.onnx"
        quantize.quantize_int8(fp32, out, frames(1), "input", keep_fp32=keep, ranges=ranges)
        counts[tuple(keep)] = quantize.int8_structure(out)["int8_convs"]
    assert counts[(convs[1],)] == counts[()] == len(convs)
    assert counts[(convs[0],)] < len(convs)
