"""The int8 sensitivity report finds a node whose quantisation was made deliberately bad."""
import shutil

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import numpy_helper  # noqa: E402

from ascsw.export import int8_report  # noqa: E402
from ascsw.runtime.bundle import Bundle  # noqa: E402


def frames(n=4):
    from ascsw.data.oblique import render_sequence

    return [f.rgb for f in render_sequence(12, 0, frames=n, width=320, height=240, supersample=1)]


def test_the_damaged_node_ranks_first(tiny_bundle, tmp_path):
    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    m = onnx.load(str(b / "model.int8.onnx"))
    nodes = int8_report.quantised_nodes(m)
    victim = nodes[len(nodes) // 2]["name"]  # a conv in the middle of the encoder
    producer = {o: n for n in m.graph.node for o in n.output}
    conv = next(n for n in m.graph.node if n.name == victim)
    wdq = producer[conv.input[1]]
    init = next(i for i in m.graph.initializer if i.name == wdq.input[1])
    init.CopyFrom(numpy_helper.from_array(numpy_helper.to_array(init) * 25.0, init.name))  # weights 25x too large
    onnx.save(m, str(b / "damaged.int8.onnx"))
    meta = Bundle(tiny_bundle).manifest.metadata
    report = int8_report.sensitivity(b / "model.onnx", b / "damaged.int8.onnx", frames(), meta)
    assert report["ranked"][0]["node"] == victim
    assert report["ranked"][0]["iou_lost_alone"] > 0.05
    assert report["keep_fp32_suggestion"][0] == victim
    # the undamaged graph: nothing stands out like that
    clean = int8_report.sensitivity(b / "model.onnx", b / "model.int8.onnx", frames(), meta)
    assert clean["ranked"][0]["iou_lost_alone"] < report["ranked"][0]["iou_lost_alone"] / 3
    assert victim in int8_report.markdown(report) and "--keep-fp32" in int8_report.markdown(report)
    assert report["nodes"] == len(nodes) == 67 and np.isfinite(report["ranked"][-1]["activation_error"])
