"""fp16 ONNX for GPU targets, with onnxruntime's converter; inputs and outputs stay fp32 unless asked."""
from __future__ import annotations

import io
import warnings
from contextlib import redirect_stdout


def topological_sort(model) -> None:
    """The converter appends its input Casts at the end of the node list; ONNX wants producers first."""
    graph = model.graph
    ready = {i.name for i in graph.input} | {i.name for i in graph.initializer} | {""}
    pending, ordered = list(graph.node), []
    while pending:
        rest = []
        for node in pending:
            if all(i in ready for i in node.input):
                ordered.append(node)
                ready.update(node.output)
            else:
                rest.append(node)
        if len(rest) == len(pending):
            raise RuntimeError("fp16 graph has a cycle or a dangling input")
        pending = rest
    del graph.node[:]
    graph.node.extend(ordered)


def to_fp16(model, keep_io_types: bool = True):
    from onnxruntime.transformers.float16 import convert_float_to_float16

    with warnings.catch_warnings(), redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        # Resize's scales/roi inputs must stay fp32 for many backends
        half = convert_float_to_float16(model, keep_io_types=keep_io_types, op_block_list=["Resize"])
    topological_sort(half)
    return half
