"""Regenerate ascsw/bench/reference_graphs.json: per-node cost of every model the estimator is calibrated on.

The paper's two models at 224x224 (its PyTorch latencies), and the public models with published Jetson TensorRT
latencies (ascsw/bench/published_points.json) at their published resolution, built from their architectures
with random weights (benchmarks/reference_models.py): the graph's costs depend only on the architecture, and
are shipped so that ascsw-bench needs neither torch nor onnx on a robot. Each model's FLOPs are checked against
the published figure. Run: python -m benchmarks.make_reference_graphs
"""
import json
import tempfile
from pathlib import Path

import onnx

from ascsw.export.fuse import fold_batchnorm
from ascsw.export.graph_cost import node_costs
from ascsw.export.onnx_export import export_onnx, reduce_mean_to_global_pool, simplify
from ascsw.models import create_model
from benchmarks.reference_models import MODELS, PUBLISHED_GFLOPS

OUT = Path(__file__).resolve().parents[1] / "ascsw" / "bench" / "reference_graphs.json"


def graph_of(model, size):
    proto = export_onnx(model, size, 18, "dynamo")
    reduce_mean_to_global_pool(proto)
    return costs_of(simplify(proto))


def costs_of(proto):
    """(per-node costs, fp32 input + output bytes) of a simplified ONNX graph with static shapes."""
    with tempfile.TemporaryDirectory() as tmp:
        onnx.save(proto, f"{tmp}/m.onnx")
        m = onnx.load(f"{tmp}/m.onnx")
        io_bytes = sum(4 * _numel(v) for v in list(m.graph.input) + list(m.graph.output))
        return node_costs(m), io_bytes


def _numel(vi) -> int:
    n = 1
    for d in vi.type.tensor_type.shape.dim:
        n *= max(1, d.dim_value)
    return n


def main():
    graphs = {}
    for name in ("deeplabv3plus_mobilenetv2", "ascnet"):
        costs, io = graph_of(fold_batchnorm(create_model(name)), (224, 224))
        graphs[name] = {"resolution": "224x224", "io_bytes": io, "nodes": costs}
        print(name, len(costs), "nodes", sum(c["macs"] for c in costs) / 1e9, "GMACs")
    for name, make in MODELS.items():
        costs, io = graph_of(fold_batchnorm(make().eval()), (640, 640))
        gflops = 2 * sum(c["macs"] for c in costs) / 1e9
        assert abs(gflops - PUBLISHED_GFLOPS[name]) / PUBLISHED_GFLOPS[name] < 0.01, (name, gflops)
        graphs[name] = {"resolution": "640x640", "io_bytes": io, "published_gflops": PUBLISHED_GFLOPS[name],
                        "nodes": costs}
        print(name, len(costs), "nodes", round(gflops, 2), "GFLOPs (published", PUBLISHED_GFLOPS[name], ")")
    OUT.write_text(json.dumps(graphs, separators=(",", ":")))
    print("wrote", OUT)


if __name__ == "__main__":
    main()
