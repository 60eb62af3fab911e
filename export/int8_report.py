"""int8 you can debug: which quantised node costs the mask, ranked, with the nodes to keep in fp32.

For every node the QDQ graph runs on quantised inputs (the convolutions), two measures on the parity frames:

* activation error: the relative error of that node's output in the int8 graph against the fp32 graph
  (||int8 - fp32|| / ||fp32||), where error from upstream nodes has accumulated: it shows where error grows;
* mask IoU lost when only that node is quantised: the fp32 graph with just this node's input activation
  fake-quantised (the int8 graph's own scale and zero point) and its weights replaced by the int8 graph's
  dequantised weights, its cable masks compared with the fp32 graph's. This isolates the node.

Nodes are ranked by the IoU they lose alone, then by activation error. The first few are what to pass to
``ascsw-export --keep-fp32``. Export-side only (needs onnx).
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Sequence

import numpy as np

QUANTISED_OPS = ("Conv", "MatMul", "Gemm")


def _init_arrays(graph) -> Dict[str, np.ndarray]:
    from onnx import numpy_helper

    return {i.name: numpy_helper.to_array(i) for i in graph.initializer}


def quantised_nodes(int8_model) -> List[Dict[str, Any]]:
    """For each node fed by DequantizeLinear: its name, output, activation (scale, zero point) and weights."""
    g = int8_model.graph
    inits = _init_arrays(g)
    producer = {o: n for n in g.node for o in n.output}
    out = []
    for n in g.node:
        if n.op_type not in QUANTISED_OPS or len(n.input) < 2:
            continue
        act, wdq = producer.get(n.input[0]), producer.get(n.input[1])
        if act is None or wdq is None or act.op_type != "DequantizeLinear" or wdq.op_type != "DequantizeLinear":
            continue
        if wdq.input[0] not in inits:
            continue
        axis = next((a.i for a in wdq.attribute if a.name == "axis"), 1)
        scale = inits[wdq.input[1]].astype(np.float32)
        zp = inits[wdq.input[2]].astype(np.float32) if len(wdq.input) > 2 and wdq.input[2] in inits else 0.0
        q = inits[wdq.input[0]].astype(np.float32)
        shape = [1] * q.ndim
        if np.ndim(scale) == 1:
            shape[axis] = -1
        weights = ((q - np.reshape(zp, shape) if np.ndim(zp) else q - zp) * np.reshape(scale, shape)).astype(np.float32)
        q_node = producer.get(act.input[0])
        src = q_node.input[0] if q_node is not None and q_node.op_type == "QuantizeLinear" else None
        out.append({"name": n.name, "op": n.op_type, "output": n.output[0], "activation_source": src,
                    "dequantized_output": _dequantized(g, n.output[0]),
                    "activation_scale": act.input[1], "activation_zero_point": act.input[2] if len(act.input) > 2 else None,
                    "weights": weights, "inits": inits})
    return out


def _dequantized(graph, tensor: str) -> str:
    """The int8 graph's view of a node's output: DQ(Q(output)), which carries the quantiser's clamp (it drops a
    Relu/Clip after a conv and names the conv's output after it); the tensor itself when it is not quantised."""
    q = next((n for n in graph.node if n.op_type == "QuantizeLinear" and n.input[0] == tensor), None)
    dq = next((n for n in graph.node if q is not None and n.op_type == "DequantizeLinear" and n.input[0] == q.output[0]), None)
    return dq.output[0] if dq is not None else tensor


def _with_outputs(model, names: Sequence[str]) -> bytes:
    import copy

    from onnx import TensorProto, helper

    m = copy.deepcopy(model)
    have = {o.name for o in m.graph.output}
    for name in names:
        if name not in have:
            m.graph.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, None))
    return m.SerializeToString()


def _run(model_bytes: bytes, xs: Sequence[np.ndarray], outputs: Sequence[str], name: str) -> List[List[np.ndarray]]:
    from ascsw.runtime.sessions import create_session

    session, _ = create_session(model_bytes, name, ["CPUExecutionProvider"], threads=2)
    inp = session.get_inputs()[0].name
    return [session.run(list(outputs), {inp: x}) for x in xs]


def _masks(logits: Sequence[np.ndarray], meta, hw) -> np.ndarray:
    from ascsw.export.parity import masks_from_logits

    return np.stack(masks_from_logits(np.concatenate(list(logits)), meta, hw))


def sensitivity(fp32_path: Path, int8_path: Path, frames: Sequence[np.ndarray], meta, limit: int = 0) -> Dict[str, Any]:
    """The ranked report over ``frames`` (RGB camera frames); ``limit`` > 0 isolates only the nodes with the
    largest activation errors (each isolation is one session and a pass over the frames)."""
    import onnx
    from onnx import helper, numpy_helper

    from ascsw.runtime.agreement import iou
    from ascsw.runtime.preprocess import Preprocessor

    fp32, int8 = onnx.load(str(fp32_path)), onnx.load(str(int8_path))
    pre = Preprocessor.from_metadata(meta)
    xs = [pre(f) for f in frames]
    hw = frames[0].shape[:2]
    nodes = quantised_nodes(int8)
    out_name = fp32.graph.output[0].name
    tensors = [n["output"] for n in nodes]
    seen = [n["dequantized_output"] for n in nodes]
    ref = _run(_with_outputs(fp32, tensors), xs, [out_name] + tensors, "fp32 graph")
    got = _run(_with_outputs(int8, seen), xs, [out_name] + seen, "int8 graph")
    ref_masks = _masks([r[0] for r in ref], meta, hw)
    int8_masks = _masks([g[0] for g in got], meta, hw)
    for k, n in enumerate(nodes, start=1):
        num = sum(float(np.sum((g[k] - r[k]) ** 2)) for g, r in zip(got, ref))
        den = sum(float(np.sum(r[k] ** 2)) for r in ref)
        n["activation_error"] = float(np.sqrt(num / den)) if den > 0 else 0.0
    isolate = sorted(nodes, key=lambda n: -n["activation_error"])[:limit] if limit else nodes
    by_name = {n.name: n for n in fp32.graph.node}
    for n in isolate:
        target = by_name.get(n["name"])
        if target is None or n["activation_source"] is None:
            n["iou_lost_alone"] = None
            continue
        m = onnx.ModelProto()
        m.CopyFrom(fp32)
        t = next(x for x in m.graph.node if x.name == n["name"])
        scale = numpy_helper.from_array(n["inits"][n["activation_scale"]], f"{n['name']}__s")
        extra = [scale, numpy_helper.from_array(n["weights"], f"{n['name']}__w")]
        qdq_inputs = [t.input[0], scale.name]
        if n["activation_zero_point"]:
            extra.append(numpy_helper.from_array(n["inits"][n["activation_zero_point"]], f"{n['name']}__z"))
            qdq_inputs.append(extra[-1].name)
        m.graph.initializer.extend(extra)
        q = helper.make_node("QuantizeLinear", qdq_inputs, [f"{n['name']}__q"], name=f"{n['name']}__Q")
        dq = helper.make_node("DequantizeLinear", [f"{n['name']}__q"] + qdq_inputs[1:], [f"{n['name']}__x"],
                              name=f"{n['name']}__DQ")
        position = list(m.graph.node).index(t)
        m.graph.node.insert(position, dq)
        m.graph.node.insert(position, q)
        t.input[0], t.input[1] = f"{n['name']}__x", f"{n['name']}__w"
        alone = _masks([r[0] for r in _run(m.SerializeToString(), xs, [out_name], f"{n['name']} alone")], meta, hw)
        n["iou_lost_alone"] = 1.0 - iou(alone, ref_masks)
    ranked = sorted(nodes, key=lambda n: (-(n.get("iou_lost_alone") or 0.0), -n["activation_error"]))
    rows = [{"node": n["name"], "op": n["op"], "activation_error": n["activation_error"],
             "iou_lost_alone": n.get("iou_lost_alone")} for n in ranked]
    return {"frames": len(frames), "nodes": len(nodes), "isolated": len(isolate),
            "int8_mask_iou_vs_fp32": iou(int8_masks, ref_masks), "ranked": rows,
            "keep_fp32_suggestion": [r["node"] for r in rows[:3] if (r["iou_lost_alone"] or 0) > 0] or
                                    [r["node"] for r in rows[:3]]}


def markdown(report: Dict[str, Any], top: int = 15) -> str:
    lines = ["# int8 sensitivity\n",
             f"{report['nodes']} quantised nodes, {report['isolated']} isolated, {report['frames']} frames. Whole int8 "
             f"graph: mask IoU {report['int8_mask_iou_vs_fp32']:.4f} against the fp32 graph.\n",
             "| rank | node | op | mask IoU lost alone | activation error (relative, accumulated) |", "|---|---|---|---|---|"]
    for i, r in enumerate(report["ranked"][:top], start=1):
        lost = "-" if r["iou_lost_alone"] is None else f"{r['iou_lost_alone']:.4f}"
        lines.append(f"| {i} | {r['node']} | {r['op']} | {lost} | {r['activation_error']:.4f} |")
    lines.append(f"\nTry: `ascsw-export --keep-fp32 {' '.join(report['keep_fp32_suggestion'])}`")
    return "\n".join(lines) + "\n"
