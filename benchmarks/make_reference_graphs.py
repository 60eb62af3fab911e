"""Regenerate ascsw/bench/reference_graphs.json: per-node cost of the paper's two models at 224x224.

The estimator is calibrated on the paper's published latencies of these models, so it needs their graphs;
the graph's costs depend only on the architecture (not the weights), and are shipped so that ascsw-bench
needs neither torch nor onnx on a robot. Run: python -m benchmarks.make_reference_graphs
"""
import json
import tempfile
from pathlib import Path

import onnx

from ascsw.export.fuse import fold_batchnorm
from ascsw.export.graph_cost import node_costs
from ascsw.export.onnx_export import export_onnx, reduce_mean_to_global_pool, simplify
from ascsw.models import create_model

OUT = Path(__file__).resolve().parents[1] / "ascsw" / "bench" / "reference_graphs.json"


def main():
    graphs = {}
    for name in ("deeplabv3plus_mobilenetv2", "ascnet"):
        proto = export_onnx(fold_batchnorm(create_model(name)), (224, 224), 18, "dynamo")
        reduce_mean_to_global_pool(proto)
        proto = simplify(proto)
        with tempfile.TemporaryDirectory() as tmp:
            onnx.save(proto, f"{tmp}/m.onnx")
            costs = node_costs(onnx.load(f"{tmp}/m.onnx"))
        graphs[name] = {"resolution": "224x224", "nodes": costs}
        print(name, len(costs), "nodes", sum(c["macs"] for c in costs) / 1e9, "GMACs")
    OUT.write_text(json.dumps(graphs, separators=(",", ":")))
    print("wrote", OUT)


if __name__ == "__main__":
    main()
