"""Static int8 QDQ quantisation with onnxruntime's quantiser, and the checks that it really runs in int8.

Weights are signed int8, per output channel. Activations follow the profile: uint8 on x86 CPUs (onnxruntime
fuses U8S8 QDQ into QLinearConv; S8S8 leaves a third of the convs in fp32, MODEL.md) or symmetric int8 for
TensorRT. Two rewrites the quantiser does not make are done here: the final upsample of the logits stays fp32
(quantising it only adds a Q/DQ pair in front of the output), and bilinear Resizes between quantised tensors
run directly on the int8 tensor instead of inside a DQ -> Resize -> Q island.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Callable, Dict, Iterable, List, Optional

import numpy as np

from ascsw.errors import AscswError

METHODS = {"minmax": "MinMax", "entropy": "Entropy", "percentile": "Percentile"}


class FrameReader:
    """onnxruntime's CalibrationDataReader over preprocessed frames; ticks a progress callback."""

    def __init__(self, tensors: List[np.ndarray], input_name: str, tick: Optional[Callable[[int], None]] = None):
        self._it = iter(tensors)
        self.input_name, self.tick = input_name, tick

    def get_next(self) -> Optional[Dict[str, np.ndarray]]:
        x = next(self._it, None)
        if x is None:
            return None
        if self.tick:
            self.tick(1)
        return {self.input_name: x}

    def rewind(self) -> None:  # pragma: no cover - part of the interface, unused by static calibration
        raise NotImplementedError


def output_resize_nodes(model) -> List[str]:
    """Resize nodes that produce a graph output (the final logits upsample)."""
    outputs = {o.name for o in model.graph.output}
    return [n.name for n in model.graph.node if n.op_type == "Resize" and n.output[0] in outputs]


def fold_resize_into_int8(model) -> int:
    """DQ(q, s, z) -> Resize -> Q(s, z)  ==>  Resize on q directly (same scale and zero point)."""
    from onnx import numpy_helper

    inits = {i.name: numpy_helper.to_array(i) for i in model.graph.initializer}
    producer = {o: n for n in model.graph.node for o in n.output}
    consumers: Dict[str, list] = {}
    for n in model.graph.node:
        for i in n.input:
            consumers.setdefault(i, []).append(n)
    removed, count = set(), 0
    for node in model.graph.node:
        if node.op_type != "Resize":
            continue
        dq = producer.get(node.input[0])
        outs = consumers.get(node.output[0], [])
        if dq is None or dq.op_type != "DequantizeLinear" or len(outs) != 1 or outs[0].op_type != "QuantizeLinear":
            continue
        q = outs[0]
        same = all(a in inits and b in inits and np.array_equal(inits[a], inits[b])
                   for a, b in zip(dq.input[1:3], q.input[1:3]))
        if not same or len(dq.input) < 3 or len(q.input) < 3:
            continue
        node.input[0] = dq.input[0]
        for c in consumers.get(q.output[0], []):
            for k, name in enumerate(c.input):
                if name == q.output[0]:
                    c.input[k] = node.output[0]
        removed.add(id(q))
        if len(consumers.get(dq.output[0], [])) == 1:
            removed.add(id(dq))
        count += 1
    retyped = {n.output[0] for n in model.graph.node if n.op_type == "Resize" and producer.get(n.input[0]) is not None
               and producer[n.input[0]].op_type != "DequantizeLinear"}
    stale = [vi for vi in model.graph.value_info if vi.name in retyped]  # they were float, now int8
    for vi in stale:
        model.graph.value_info.remove(vi)
    keep = [n for n in model.graph.node if id(n) not in removed]
    del model.graph.node[:]
    model.graph.node.extend(keep)
    return count


def ranges_can_be_kept() -> bool:
    """Whether this onnxruntime's quantize_static can keep its calibrated tensor ranges in a file (recent releases:
    1.32 can)."""
    import inspect

    from onnxruntime.quantization import quantize_static

    return "calibration_cache_path" in inspect.signature(quantize_static).parameters


def quantize_int8(fp32_path: Path, out_path: Path, calibration: Iterable[np.ndarray], input_name: str,
                  method: str = "minmax", activations: str = "uint8", keep_fp32: Iterable[str] = (),
                  tick: Optional[Callable[[int], None]] = None,
                  ranges: Optional[Path] = None) -> Dict[str, object]:
    """``ranges``: a file for the calibrated tensor ranges, written by the first call and read by the next ones,
    which then run no calibration. The ranges are those of the fp32 graph's tensors, the same whichever nodes are
    kept in fp32, so a retry with another ``keep_fp32`` gets the graph a fresh calibration would give. Only for
    calls on one fp32 model, calibration set, method and activation type; ignored where onnxruntime has no such
    file (:func:`ranges_can_be_kept`)."""
    import onnx
    from onnxruntime.quantization import CalibrationMethod, QuantFormat, QuantType, quantize_static
    from onnxruntime.quantization.shape_inference import quant_pre_process

    model = onnx.load(str(fp32_path))
    names = {n.name for n in model.graph.node}
    unknown = [k for k in keep_fp32 if k not in names]
    if unknown:
        convs = [n.name for n in model.graph.node if n.op_type == "Conv"][-4:]
        raise AscswError(f"--keep-fp32 {', '.join(unknown)}: no such node in the graph; e.g. {', '.join(convs)}")
    exclude = list(keep_fp32) + output_resize_nodes(model)
    symmetric = activations == "int8_symmetric"
    with tempfile.TemporaryDirectory() as tmp:
        pre = Path(tmp) / "pre.onnx"
        quant_pre_process(str(fp32_path), str(pre), skip_symbolic_shape=True)
        raw = Path(tmp) / "q.onnx"
        kept = {"calibration_cache_path": str(ranges)} if ranges is not None and ranges_can_be_kept() else {}
        quantize_static(
            str(pre), str(raw), FrameReader(list(calibration), input_name, tick),
            quant_format=QuantFormat.QDQ, per_channel=True,
            activation_type=QuantType.QInt8 if symmetric else QuantType.QUInt8, weight_type=QuantType.QInt8,
            calibrate_method=getattr(CalibrationMethod, METHODS[method]), nodes_to_exclude=exclude,
            extra_options={"ActivationSymmetric": symmetric, "WeightSymmetric": True}, **kept,
        )
        q = onnx.load(str(raw))
    folded = fold_resize_into_int8(q) if not symmetric else 0
    onnx.save(q, str(out_path))
    return {"excluded_fp32": exclude, "resize_folded": folded, "activations": activations,
            "weights": "int8 per-channel symmetric", "method": method}


def int8_structure(path: Path, threads: int = 1) -> Dict[str, object]:
    """What onnxruntime's CPU provider actually runs after its own graph optimisation."""
    import onnx

    from ascsw.runtime.sessions import create_session

    with tempfile.TemporaryDirectory() as tmp:
        opt = Path(tmp) / "opt.onnx"
        create_session(Path(path).read_bytes(), str(path), threads=threads, optimized_model_path=str(opt))
        g = onnx.load(str(opt)).graph
    ops: Dict[str, int] = {}
    for n in g.node:
        ops[n.op_type] = ops.get(n.op_type, 0) + 1
    inputs, outputs = {i.name for i in g.input}, {o.name for o in g.output}
    producer = {o: n for n in g.node for o in n.output}
    # Q/DQ at the graph boundary (quantise the input, dequantise before the fp32 output upsample) are needed
    boundary_q = sum(1 for n in g.node if n.op_type == "QuantizeLinear" and n.input[0] in inputs)
    boundary_dq = 0
    for n in g.node:
        if n.op_type == "DequantizeLinear":
            src = producer.get(n.input[0])
            if src is not None and src.op_type != "DequantizeLinear":
                consumers = [c for c in g.node if n.output[0] in c.input]
                if n.output[0] in outputs or any(c.op_type == "Resize" and c.output[0] in outputs for c in consumers):
                    boundary_dq += 1
    fp32_convs = ops.get("Conv", 0) + ops.get("FusedConv", 0)
    int8_convs = ops.get("QLinearConv", 0)
    return {"ops": ops, "int8_convs": int8_convs, "fp32_convs": fp32_convs,
            "inner_quantize": ops.get("QuantizeLinear", 0) - boundary_q,
            "inner_dequantize": ops.get("DequantizeLinear", 0) - boundary_dq}
