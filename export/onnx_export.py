"""PyTorch -> ONNX: torch's new exporter at opset >= 18, the TorchScript-based one below (TX1: opset 13).

After export the graph is simplified with onnxslim (portable rewrites only: constant folding, dead-node and
identity removal; no hardware layouts), global average pools written as ReduceMean are turned back into
GlobalAveragePool (which onnxruntime runs in int8; ReduceMean would leave a Q/DQ island around it), and the
runtime's metadata is embedded in `metadata_props`.
"""
from __future__ import annotations

import io
import json
import warnings
from collections import Counter
from contextlib import redirect_stdout
from typing import Any, Dict, Optional

import numpy as np

INPUT_NAME, OUTPUT_NAME = "input", "logits"


def export_onnx(model, input_size, opset: int, exporter: str, dynamic_batch: bool = False):
    """Export ``model`` (already BN-folded, eval) to an onnx.ModelProto."""
    import logging

    import onnx
    import torch

    logging.getLogger("torch.onnx").setLevel(logging.ERROR)  # e.g. "torchvision is not installed" notices
    x = torch.zeros(1, 3, *input_size)
    with warnings.catch_warnings(), redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        if exporter == "dynamo":
            shapes = None
            if dynamic_batch:
                shapes = {"x": {0: torch.export.Dim("batch", min=1, max=64)}}
            program = torch.onnx.export(model, (x,), dynamo=True, opset_version=opset, input_names=[INPUT_NAME],
                                        output_names=[OUTPUT_NAME], dynamic_shapes=shapes, verbose=False)
            proto = program.model_proto
        else:
            buf = io.BytesIO()
            axes = {INPUT_NAME: {0: "batch"}, OUTPUT_NAME: {0: "batch"}} if dynamic_batch else None
            torch.onnx.export(model, (x,), buf, dynamo=False, opset_version=opset, input_names=[INPUT_NAME],
                              output_names=[OUTPUT_NAME], dynamic_axes=axes, do_constant_folding=True)
            proto = onnx.load_from_string(buf.getvalue())
    return proto


def reduce_mean_to_global_pool(model) -> int:
    """Rewrite ReduceMean over H, W (keepdims) on 4-D tensors as GlobalAveragePool; returns how many."""
    import onnx
    from onnx import numpy_helper

    inits = {i.name: i for i in model.graph.initializer}
    consts = {n.output[0]: n for n in model.graph.node if n.op_type == "Constant"}
    count = 0
    for node in model.graph.node:
        if node.op_type != "ReduceMean":
            continue
        attrs = {a.name: onnx.helper.get_attribute_value(a) for a in node.attribute}
        axes = attrs.get("axes")
        if axes is None and len(node.input) > 1:
            src = inits.get(node.input[1])
            if src is not None:
                axes = numpy_helper.to_array(src).tolist()
            elif node.input[1] in consts:
                axes = numpy_helper.to_array(consts[node.input[1]].attribute[0].t).tolist()
        if attrs.get("keepdims", 1) != 1 or axes is None or sorted(int(a) % 4 for a in axes) != [2, 3]:
            continue
        node.op_type = "GlobalAveragePool"
        del node.input[1:]
        del node.attribute[:]
        count += 1
    return count


def simplify(model):
    import onnxslim

    with warnings.catch_warnings(), redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        return onnxslim.slim(model)


def op_counts(model) -> Dict[str, int]:
    return dict(Counter(n.op_type for n in model.graph.node))


def embed_metadata(model, meta: Dict[str, Any]) -> None:
    """Store the runtime's contract as JSON under the `ascsw` key (plus readable flat copies)."""
    del model.metadata_props[:]
    entries = {"ascsw": json.dumps(meta, sort_keys=True)}
    for key in ("input_size", "colour_order", "mean", "std", "output", "cable_channel", "threshold", "classes"):
        entries[f"ascsw.{key}"] = json.dumps(meta.get(key))
    for k, v in entries.items():
        prop = model.metadata_props.add()
        prop.key, prop.value = k, v
    model.producer_name = "ascsw"


def check_model(path: str) -> None:
    import onnx

    onnx.checker.check_model(path, full_check=True)


def input_output_spec(model) -> Dict[str, Any]:
    def spec(vi) -> Dict[str, Any]:
        t = vi.type.tensor_type
        dims = [d.dim_param if d.dim_param else d.dim_value for d in t.shape.dim]
        from onnx import helper

        return {"name": vi.name, "shape": dims, "dtype": str(np.dtype(helper.tensor_dtype_to_np_dtype(t.elem_type)))}

    return {"inputs": [spec(v) for v in model.graph.input], "outputs": [spec(v) for v in model.graph.output]}


# Lowest IR version that carries each opset: older onnxruntime builds (JetPack's) refuse newer IR versions
# even when they know the opset (onnxruntime 1.16: IR <= 9; 1.11: IR <= 8).
IR_FOR_OPSET = {11: 6, 12: 7, 13: 7, 14: 7, 15: 8, 16: 8, 17: 8, 18: 8, 19: 9, 20: 9}


def portable_ir(model) -> int:
    """Drop unused opset imports and lower the IR version to the oldest one the opset allows."""
    used = {n.domain for n in model.graph.node} | {"", "ai.onnx"}
    keep = [o for o in model.opset_import if o.domain in used]  # e.g. an unused ai.onnx.ml v5 old runtimes refuse
    del model.opset_import[:]
    model.opset_import.extend(keep)
    want = IR_FOR_OPSET.get(opset_of(model) or 0)
    if want and model.ir_version > want:
        model.ir_version = want
    return model.ir_version


def opset_of(model) -> Optional[int]:
    return next((o.version for o in model.opset_import if o.domain in ("", "ai.onnx")), None)
