"""Per-node work of an ONNX graph: MACs, FLOPs and bytes moved, from the graph itself.

This is the input of the benchmark's roofline estimate and an independent check of `ascsw-info`: it reads
weights' shapes and inferred activation shapes, not torch modules. It is computed at export time (where
`onnx` is installed) and stored in the bundle's manifest, so the torch- and onnx-free benchmark side can use
it on a robot.
"""
from __future__ import annotations

from typing import Dict, List

DTYPE_BYTES = {1: 4, 2: 1, 3: 1, 6: 4, 7: 8, 9: 1, 10: 2, 11: 8, 16: 2}  # onnx TensorProto element types
CONV_OPS = ("Conv", "QLinearConv", "ConvInteger")


def _shapes(model) -> Dict[str, tuple]:
    import onnx

    inferred = onnx.shape_inference.infer_shapes(model)
    shapes: Dict[str, tuple] = {}
    for vi in list(inferred.graph.value_info) + list(inferred.graph.input) + list(inferred.graph.output):
        t = vi.type.tensor_type
        dims = tuple(d.dim_value if d.HasField("dim_value") else 1 for d in t.shape.dim)
        shapes[vi.name] = (dims, t.elem_type)
    for init in inferred.graph.initializer:
        shapes[init.name] = (tuple(init.dims), init.data_type)
    return shapes


def _numel(dims: tuple) -> int:
    n = 1
    for d in dims:
        n *= max(1, int(d))
    return n


def node_costs(model) -> List[Dict[str, object]]:
    """One record per node: op type, MACs (convs and matmuls), FLOPs, bytes read + written."""
    shapes = _shapes(model)
    out: List[Dict[str, object]] = []
    for node in model.graph.node:
        ins = [shapes.get(n) for n in node.input if n]
        outs = [shapes.get(n) for n in node.output if n]
        nbytes = sum(_numel(s[0]) * DTYPE_BYTES.get(s[1], 4) for s in ins + outs if s is not None)
        macs, kind = 0, node.op_type
        if node.op_type in CONV_OPS and outs and outs[0] is not None:
            w = ins[3] if node.op_type == "QLinearConv" else ins[1]
            if w is not None:
                _, cin_per_group, *kernel = w[0]
                macs = _numel(outs[0][0]) * cin_per_group * _numel(tuple(kernel))
                kind = "DepthwiseConv" if cin_per_group == 1 and outs[0][0][1] > 1 else "Conv"
        elif node.op_type in ("MatMul", "Gemm") and len(ins) > 1 and ins[1] is not None and outs[0] is not None:
            macs = _numel(outs[0][0]) * ins[1][0][0]
        elems = _numel(outs[0][0]) if outs and outs[0] is not None else 0
        out.append({"name": node.name, "op": node.op_type, "kind": kind, "macs": int(macs),
                    "flops": int(2 * macs if macs else elems), "bytes": int(nbytes)})
    return out


def graph_macs(model) -> int:
    return sum(int(c["macs"]) for c in node_costs(model))
