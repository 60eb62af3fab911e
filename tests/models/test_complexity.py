"""The paper's Table I figures, and an independent MAC count from the exported ONNX graph."""
import pytest

torch = pytest.importorskip("torch")

from ascsw.models import create_model  # noqa: E402
from ascsw.models.complexity import summarize  # noqa: E402


@pytest.mark.parametrize("name, gflops, params_paper", [
    ("deeplabv3plus_mobilenetv2", 6.34, 6.8e6),
    ("ascnet", 6.36, 6.9e6),
])
def test_paper_figures(name, gflops, params_paper):
    s = summarize(create_model(name), (224, 224))
    assert s["flops"] / 1e9 == pytest.approx(gflops, rel=0.005)
    # the paper rounds 6.91M to "6.8M" and 7.01M to "6.9M": within 2%
    assert s["params_paper"] == pytest.approx(params_paper, rel=0.02)
    assert s["params_paper"] - s["params_used"] == 1_693_160  # torchvision's features.18 + classifier


def test_exact_mac_totals_from_model_md():
    assert summarize(create_model("deeplabv3plus_mobilenetv2"), (224, 224))["macs"] == 3_171_205_120
    assert summarize(create_model("ascnet"), (224, 224))["macs"] == 3_177_592_832


def test_independent_count_from_onnx_graph(tmp_path):
    """Count Conv MACs from the ONNX graph's weights and inferred shapes, not from torch modules."""
    onnx = pytest.importorskip("onnx")
    from ascsw.export.graph_cost import graph_macs

    model = create_model("ascnet")
    path = tmp_path / "m.onnx"
    torch.onnx.export(model, (torch.zeros(1, 3, 224, 224),), str(path), dynamo=False, opset_version=17)
    macs = graph_macs(onnx.load(str(path)))
    assert macs == pytest.approx(summarize(model, (224, 224))["macs"], rel=1e-4)


def test_breakdown_sums_to_total():
    s = summarize(create_model("ascnet"), (224, 224))
    assert sum(g["macs"] for g in s["breakdown"].values()) == s["macs"]
    assert s["breakdown"]["decoder.fuse"]["macs"] / s["macs"] == pytest.approx(0.69, abs=0.02)
