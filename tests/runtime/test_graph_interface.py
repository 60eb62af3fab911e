"""An ONNX graph is checked against the runtime's contract from its bytes, before any engine sees it
(runtime/onnx_proto.py graph_interface, runtime/segmenter.py check_graph_interface): found by an adversarial pass,
each of these had loaded and then failed every frame in a traceback, or made an engine allocate 8 TiB, or read a
file outside the bundle."""
import json
import shutil

import numpy as np
import pytest

onnx = pytest.importorskip("onnx")
from onnx import TensorProto, helper, numpy_helper  # noqa: E402

from ascsw.errors import AscswError  # noqa: E402
from ascsw.fsutil import sha256_file  # noqa: E402
from ascsw.runtime import Segmenter  # noqa: E402
from ascsw.runtime.onnx_proto import external_data_locations, graph_interface  # noqa: E402


def bundle_with(tiny_bundle, tmp_path, model: onnx.ModelProto):
    """The tiny bundle with model.onnx replaced (the tiny bundle's metadata kept) and its hash updated."""
    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    original = onnx.load(str(b / "model.onnx"))
    model.metadata_props.extend(original.metadata_props)
    onnx.save(model, str(b / "model.onnx"))
    m = json.loads((b / "manifest.json").read_text())
    m["files"]["model.onnx"] = {"sha256": sha256_file(b / "model.onnx"), "size": (b / "model.onnx").stat().st_size}
    (b / "manifest.json").write_text(json.dumps(m))
    return b


def conv_model(in_shape=(1, 3, 224, 224), out_shape=(1, 2, 224, 224), nodes=(), functions=(), opsets=()):
    """A 1x1 conv, 3 to 2 channels, with the given declared shapes (and more nodes after it, into "logits")."""
    w = numpy_helper.from_array(np.ones((2, 3, 1, 1), np.float32), "w")
    out = "y" if nodes else "logits"
    graph = helper.make_graph([helper.make_node("Conv", ["input", "w"], [out]), *nodes], "g",
                              [helper.make_tensor_value_info("input", TensorProto.FLOAT, list(in_shape))],
                              [helper.make_tensor_value_info("logits", TensorProto.FLOAT, out_shape)], [w])
    return helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18), *opsets], ir_version=8,
                             functions=list(functions))


def external_constant(location: str):
    t = helper.make_tensor("c", TensorProto.FLOAT, [1, 2, 1, 1], vals=[0.0, 0.0])
    t.ClearField("float_data")
    t.data_location = TensorProto.EXTERNAL
    t.external_data.add(key="location", value=location)
    return helper.make_node("Constant", [], ["c"], value=t)


def with_function_reading(location: str):
    """A model-local function whose Constant names external data: onnxruntime reads it from the working
    directory when the model is loaded from bytes."""
    fn = helper.make_function("local", "Secret", [], ["c"], [external_constant(location)], [helper.make_opsetid("", 18)])
    return conv_model(nodes=[helper.make_node("Secret", [], ["s"], domain="local"),
                             helper.make_node("Add", ["y", "s"], ["logits"])],
                      functions=[fn], opsets=[helper.make_opsetid("local", 1)])


def test_external_data_in_a_function_or_training_info_is_found():
    assert external_data_locations(with_function_reading("secret.bin").SerializeToString()) == ["secret.bin"]
    model = conv_model()
    init = helper.make_graph([external_constant("init.bin")], "init", [], [])
    model.training_info.add().initialization.CopyFrom(init)
    assert external_data_locations(model.SerializeToString()) == ["init.bin"]


def test_a_function_that_reads_the_working_directory_is_refused(tiny_bundle, tmp_path, monkeypatch):
    import onnxruntime as ort

    secret = np.array([1234.5, -987.25], np.float32)
    (tmp_path / "secret.bin").write_bytes(secret.tobytes())
    monkeypatch.chdir(tmp_path)
    model = with_function_reading("secret.bin")
    x = np.zeros((1, 3, 224, 224), np.float32)
    unguarded = ort.InferenceSession(model.SerializeToString(), providers=["CPUExecutionProvider"])
    np.testing.assert_array_equal(unguarded.run(None, {"input": x})[0][0, :, 0, 0], secret)  # the file was read
    b = bundle_with(tiny_bundle, tmp_path, model)
    with pytest.raises(AscswError, match="refused: it has subgraphs .* or model-local functions"):
        Segmenter(b, precision="fp32", backend="onnxruntime")


def test_the_default_export_is_a_straight_line_with_the_contracts_interface(tiny_bundle):
    for name in ("model.onnx", "model.int8.onnx"):
        graph = graph_interface((tiny_bundle / name).read_bytes())
        assert graph.inputs == [("input", 1, [1, 3, 224, 224])] and not graph.control_flow
        assert graph.outputs == [("logits", 1, [1, 2, 224, 224])]


def if_nested(depth: int):
    """If nodes nested ``depth`` deep (OpenVINO's load time had doubled with each level; 30 took hours)."""
    def branch(level):
        out = helper.make_tensor_value_info(f"o{level}", TensorProto.FLOAT, [1, 2, 224, 224])
        inner = helper.make_node("Identity", ["y"], [f"o{level}"]) if level == depth else helper.make_node(
            "If", ["cond"], [f"o{level}"], then_branch=branch(level + 1), else_branch=branch(level + 1))
        return helper.make_graph([inner], f"b{level}", [], [out])

    cond = helper.make_node("Constant", [], ["cond"], value=helper.make_tensor("t", TensorProto.BOOL, [], [True]))
    return conv_model(nodes=[cond, helper.make_node("If", ["cond"], ["logits"], then_branch=branch(1),
                                                    else_branch=branch(1))])


@pytest.mark.parametrize("model, says", [
    (lambda: conv_model(in_shape=(1, 1, 224, 224)), r"takes input \[1, 1, 224, 224\], not one RGB frame"),
    (lambda: conv_model(out_shape=(1, 2, 0, 224)), r"gives output \[1, 2, 0, 224\], not \(1, 2, h, w\)"),
    (lambda: conv_model(out_shape=(1, 2, 1 << 20, 1 << 20)), r"gives output \[1, 2, 1048576, 1048576\]"),
    (lambda: conv_model(out_shape=(1, 1, 50176)), r"gives output \[1, 1, 50176\]"),
    (lambda: if_nested(2), r"it has subgraphs \(If, Loop, Scan\)"),
])
def test_a_graph_outside_the_contract_is_refused_before_an_engine_sees_it(tiny_bundle, tmp_path, model, says):
    b = bundle_with(tiny_bundle, tmp_path, model())
    for backend in ("onnxruntime", "openvino"):
        with pytest.raises(AscswError, match=says):
            Segmenter(b, precision="fp32", backend=backend)


def test_an_output_of_another_rank_at_run_time_is_one_message(tiny_bundle, tmp_path):
    """Symbolic output dims pass the load check; what a frame gives is checked too."""
    shape = helper.make_tensor("shape", TensorProto.INT64, [1], [-1])
    model = conv_model(out_shape=["a", "b", "c", "d"], nodes=[
        helper.make_node("Constant", [], ["s"], value=shape), helper.make_node("Reshape", ["y", "s"], ["logits"])])
    seg = Segmenter(bundle_with(tiny_bundle, tmp_path, model), precision="fp32", backend="onnxruntime")
    with pytest.raises(AscswError, match=r"gave an output of shape \(100352,\), not \(1, 2, h, w\) logits"):
        seg.segment(np.zeros((224, 224, 3), np.uint8))
