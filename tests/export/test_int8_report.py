"""The int8 sensitivity report finds a node whose quantisation was made deliberately bad."""
import dataclasses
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
    from ascsw.runtime import Segmenter

    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    m = onnx.load(str(b / "model.int8.onnx"))
    nodes = int8_report.quantised_nodes(m)
    victim = nodes[1]["name"]  # an early conv: its error reaches the whole mask
    producer = {o: n for n in m.graph.node for o in n.output}
    conv = next(n for n in m.graph.node if n.name == victim)
    init = next(i for i in m.graph.initializer if i.name == producer[conv.input[1]].input[1])
    init.CopyFrom(numpy_helper.from_array(-4.0 * numpy_helper.to_array(init), init.name))  # a broken weight scale
    onnx.save(m, str(b / "damaged.int8.onnx"))
    # the tiny random model calls nothing cable at 0.5: threshold at its 90th percentile score instead
    fs = frames()
    seg = Segmenter(tiny_bundle, precision="fp32", backend="onnxruntime")
    cut = float(np.percentile(np.concatenate([seg.score(f).ravel() for f in fs]), 90))
    meta = dataclasses.replace(Bundle(tiny_bundle).manifest.metadata, threshold=float(1 / (1 + np.exp(-cut))))
    report = int8_report.sensitivity(b / "model.onnx", b / "damaged.int8.onnx", fs, meta)
    assert report["ranked"][0]["node"] == victim and report["keep_fp32_suggestion"][0] == victim
    assert report["ranked"][0]["iou_lost_alone"] > 0.9
    clean = int8_report.sensitivity(b / "model.onnx", b / "model.int8.onnx", fs, meta)
    before = next(r for r in clean["ranked"] if r["node"] == victim)
    assert before["iou_lost_alone"] < 0.2 and clean["ranked"][0]["node"] != victim
    text = int8_report.markdown(report)
    assert victim in text.split("| 1 |")[1].splitlines()[0] and f"--keep-fp32 {victim}" in text
    assert report["nodes"] == len(nodes) == 67 and np.isfinite(report["ranked"][-1]["activation_error"])
