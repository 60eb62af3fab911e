"""Regenerate ascsw/bench/reference_graphs.json: per-node cost of every model the estimator is calibrated on.

The paper's two models at 224x224 (its PyTorch latencies), and the public models with published Jetson TensorRT
latencies (ascsw/bench/published_points.json) at the input and number of classes their source timed, built
from their architectures with random weights (benchmarks/reference_models.py): the graph's costs depend only
on the architecture, and are shipped so that ascsw-bench needs neither torch nor onnx on a robot. Each model's
parameters and FLOPs (2 x MACs of convolutions, linear layers and matmuls) are checked against its published
figures first. Run: python -m benchmarks.make_reference_graphs [NAME ...]
"""
import json
import tempfile
from pathlib import Path

import onnx

from ascsw.export.fuse import fold_batchnorm
from ascsw.export.graph_cost import node_costs
from ascsw.export.onnx_export import export_onnx, reduce_mean_to_global_pool, simplify
from ascsw.models import create_model
from benchmarks.common import arguments, command, shipped, sized
from benchmarks.reference_models import REFERENCES

OUT = Path(__file__).resolve().parents[1] / "ascsw" / "bench" / "reference_graphs.json"
KEEP = ("op", "kind", "macs", "flops", "bytes")  # what the estimator reads; names would only grow the file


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
        costs = node_costs(m)
        _batched_matmul_macs(m, costs)
        return costs, io_bytes


def _batched_matmul_macs(model, costs) -> None:
    """MACs of N-D MatMul nodes from their inputs' shapes: the reduced dimension is the first input's last one
    (ascsw.export.graph_cost takes the second input's first dimension, right only for a 2-D weight)."""
    inferred = onnx.shape_inference.infer_shapes(model)
    shapes = {vi.name: [max(1, d.dim_value) for d in vi.type.tensor_type.shape.dim]
              for vi in list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output)}
    shapes.update({i.name: list(i.dims) for i in inferred.graph.initializer})
    for node, cost in zip(model.graph.node, costs):
        if node.op_type == "MatMul" and node.input[0] in shapes and node.output[0] in shapes:
            macs = _numel_dims(shapes[node.output[0]]) * shapes[node.input[0]][-1]
            cost["macs"], cost["flops"] = int(macs), int(2 * macs)


def _numel_dims(dims) -> int:
    n = 1
    for d in dims:
        n *= max(1, int(d))
    return n


def _numel(vi) -> int:
    return _numel_dims([d.dim_value for d in vi.type.tensor_type.shape.dim])


def check_published(name: str, ref, costs=None) -> dict:
    """Parameters and FLOPs of the architecture at its published number of classes against the published figures;
    raises when either is off by more than the reference's tolerance. ``costs``: the graph's, when it was built
    with the published number of classes already."""
    model = ref.build(ref.published_classes).eval()
    found = {"params_m": sum(p.numel() for p in model.parameters()) / 1e6}
    if ref.gflops is not None:
        if costs is None:
            costs, _ = graph_of(fold_batchnorm(model), ref.size)
        found["gflops"] = 2 * sum(c["macs"] for c in costs) / 1e9
    for key, published, tolerance in (("params_m", ref.params_m, ref.params_tolerance),
                                      ("gflops", ref.gflops, ref.tolerance)):
        if published is not None and abs(found[key] - published) / published > tolerance:
            raise SystemExit(f"{name}: {key} {found[key]:.3f} against the published {published} "
                             f"(tolerance {tolerance:.0%}): the architecture is not the one that was timed")
    return found


def main(argv=None):
    ap = arguments(__doc__)
    ap.add_argument("names", nargs="*", metavar="NAME", help="remake only these models' graphs, keeping the others "
                                                             "(default: all)")
    only = set(ap.parse_args(argv).names)
    known = ("deeplabv3plus_mobilenetv2", "ascnet", *REFERENCES)
    if only - set(known):  # not argparse's choices: with nargs="*" it refuses the empty default (CPython gh-53834)
        ap.error(f"no model {', '.join(sorted(only - set(known)))}; one of {', '.join(known)}")
    only = only or sized(set(), {"ascnet", "mobilenetv3_small"})
    graphs = json.loads(OUT.read_text()) if only and OUT.is_file() else {}
    for name in ("deeplabv3plus_mobilenetv2", "ascnet"):
        if only and name not in only:
            continue
        costs, io = graph_of(fold_batchnorm(create_model(name)), (224, 224))
        graphs[name] = {"resolution": "224x224", "io_bytes": io, "nodes": [{k: c[k] for k in KEEP} for c in costs]}
        print(name, len(costs), "nodes", sum(c["macs"] for c in costs) / 1e9, "GMACs", flush=True)
    for name, ref in REFERENCES.items():
        if only and name not in only:
            continue
        costs, io = graph_of(fold_batchnorm(ref.build(ref.classes).eval()), ref.size)
        found = check_published(name, ref, costs if ref.classes == ref.published_classes else None)
        graphs[name] = {"resolution": f"{ref.size[0]}x{ref.size[1]}", "io_bytes": io, "classes": ref.classes,
                        "published": {"gflops": ref.gflops, "params_m": ref.params_m,
                                      "at_classes": ref.published_classes, "where": ref.where},
                        "built": {k: round(v, 4) for k, v in found.items()},
                        "nodes": [{k: c[k] for k in KEEP} for c in costs]}
        print(f"{name}: {len(costs)} nodes, {found.get('gflops', float('nan')):.3f} GFLOPs (published {ref.gflops}), "
              f"{found['params_m']:.3f}M parameters (published {ref.params_m})", flush=True)
    out = shipped(OUT)
    out.write_text(json.dumps(graphs, separators=(",", ":"), sort_keys=True))
    print("wrote", out)


if __name__ == "__main__":
    command(main)
