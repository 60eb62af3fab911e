"""What the runtime must know of an ONNX model before loading it, read from its bytes without the onnx package:
the external-data files it refers to, and its metadata_props (where ascsw keeps the model's metadata).

The robot side has onnxruntime (or OpenVINO) but not onnx, and neither offers a way to ask for the first. It
matters: a model loaded
from bytes resolves its external data against the *working directory* (onnxruntime reads ``w.bin`` from
wherever the process runs), so the runtime must know every file a model pulls in, check each against the
manifest, and give onnxruntime only those. This walks the protobuf wire format over the few messages that can
hold tensors (ModelProto.graph / functions / training_info, GraphProto.initializer / sparse_initializer / node,
FunctionProto.node / attribute_proto, NodeProto.attribute, AttributeProto.t / tensors / g / graphs,
TensorProto.external_data) and skips everything else by length, so a 10 MB model is scanned in milliseconds. (A
Constant inside a model-local function had named a file outside the bundle that onnxruntime then read.)
"""
from __future__ import annotations

import dataclasses
from typing import Dict, Iterator, List, Optional, Tuple

from ascsw.errors import AscswError

# field numbers from onnx.proto3
MODEL_GRAPH, MODEL_METADATA_PROPS, MODEL_TRAINING_INFO, MODEL_FUNCTIONS = 7, 14, 20, 25
TRAINING_INITIALIZATION, TRAINING_ALGORITHM = 1, 2
FUNCTION_NODE, FUNCTION_ATTRIBUTE_PROTO = 7, 11
GRAPH_NODE, GRAPH_INITIALIZER, GRAPH_SPARSE_INITIALIZER = 1, 5, 15
NODE_ATTRIBUTE = 5
ATTR_T, ATTR_G, ATTR_TENSORS, ATTR_GRAPHS, ATTR_SPARSE_TENSOR, ATTR_SPARSE_TENSORS = 5, 6, 10, 11, 22, 23
SPARSE_VALUES, SPARSE_INDICES = 1, 2
TENSOR_EXTERNAL_DATA, TENSOR_DATA_LOCATION = 13, 14
ENTRY_KEY, ENTRY_VALUE = 1, 2


def _varint(buf: memoryview, i: int, end: int) -> Tuple[int, int]:
    shift = value = 0
    while True:
        if i >= end or shift > 63:
            raise ValueError("truncated varint")
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if not b & 0x80:
            return value, i
        shift += 7


def _fields(buf: memoryview, start: int, end: int) -> Iterator[Tuple[int, int, int, int]]:
    """(field number, wire type, start, end or value) for each field of one message."""
    i = start
    while i < end:
        key, i = _varint(buf, i, end)
        field, wire = key >> 3, key & 7
        if wire == 0:
            value, i = _varint(buf, i, end)
            yield field, wire, value, value
        elif wire == 1:
            i += 8
        elif wire == 2:
            n, i = _varint(buf, i, end)
            if i + n > end:
                raise ValueError("field runs past its message")
            yield field, wire, i, i + n
            i += n
        elif wire == 5:
            i += 4
        else:
            raise ValueError(f"unsupported wire type {wire}")
    if i != end:
        raise ValueError("message runs past its end")


def _text(buf, s, e) -> str:
    return bytes(buf[s:e]).decode("utf-8", "replace")


def _tensor(buf, s, e, out: List[str]) -> None:
    external, location = False, None
    for f, w, a, b in _fields(buf, s, e):
        if f == TENSOR_DATA_LOCATION and w == 0:
            external = a == 1
        elif f == TENSOR_EXTERNAL_DATA and w == 2:
            key = value = None
            for f2, w2, a2, b2 in _fields(buf, a, b):
                if w2 == 2 and f2 == ENTRY_KEY:
                    key = _text(buf, a2, b2)
                elif w2 == 2 and f2 == ENTRY_VALUE:
                    value = _text(buf, a2, b2)
            if key == "location":
                location = value
    if external or location is not None:
        out.append(location if location is not None else "")


def _sparse(buf, s, e, out) -> None:
    for f, w, a, b in _fields(buf, s, e):
        if w == 2 and f in (SPARSE_VALUES, SPARSE_INDICES):
            _tensor(buf, a, b, out)


def _graph(buf, s, e, out, depth: int) -> None:
    if depth > 32:
        raise ValueError("subgraphs nested too deeply")
    for f, w, a, b in _fields(buf, s, e):
        if w != 2:
            continue
        if f == GRAPH_INITIALIZER:
            _tensor(buf, a, b, out)
        elif f == GRAPH_SPARSE_INITIALIZER:
            _sparse(buf, a, b, out)
        elif f == GRAPH_NODE:
            _node(buf, a, b, out, depth)


def _node(buf, s, e, out, depth: int) -> None:
    for f, w, a, b in _fields(buf, s, e):
        if f == NODE_ATTRIBUTE and w == 2:
            _attribute(buf, a, b, out, depth)


def _function(buf, s, e, out) -> None:
    """A model-local FunctionProto: its nodes, and the default values of its attributes."""
    for f, w, a, b in _fields(buf, s, e):
        if w == 2 and f == FUNCTION_NODE:
            _node(buf, a, b, out, 0)
        elif w == 2 and f == FUNCTION_ATTRIBUTE_PROTO:
            _attribute(buf, a, b, out, 0)


def _attribute(buf, s, e, out, depth: int) -> None:
    for f, w, a, b in _fields(buf, s, e):
        if w != 2:
            continue
        if f in (ATTR_T, ATTR_TENSORS):
            _tensor(buf, a, b, out)
        elif f in (ATTR_SPARSE_TENSOR, ATTR_SPARSE_TENSORS):
            _sparse(buf, a, b, out)
        elif f in (ATTR_G, ATTR_GRAPHS):
            _graph(buf, a, b, out, depth + 1)


def external_data_locations(model: bytes, name: str = "model") -> List[str]:
    """The distinct external-data locations the model's tensors name (empty for a self-contained model)."""
    buf = memoryview(model)
    out: List[str] = []
    try:
        for f, w, a, b in _fields(buf, 0, len(buf)):
            if w != 2:
                continue
            if f == MODEL_GRAPH:
                _graph(buf, a, b, out, 0)
            elif f == MODEL_FUNCTIONS:
                _function(buf, a, b, out)
            elif f == MODEL_TRAINING_INFO:
                for f2, w2, a2, b2 in _fields(buf, a, b):
                    if w2 == 2 and f2 in (TRAINING_INITIALIZATION, TRAINING_ALGORITHM):
                        _graph(buf, a2, b2, out, 0)
    except (ValueError, IndexError) as exc:
        raise AscswError(f"{name} is not a readable ONNX model ({exc}); the file is damaged") from None
    return sorted(set(out))


def metadata_props(model: bytes, name: str = "model") -> Dict[str, str]:
    """ModelProto.metadata_props as a dict (the top level only: no graph walk)."""
    buf = memoryview(model)
    out: Dict[str, str] = {}
    try:
        for f, w, a, b in _fields(buf, 0, len(buf)):
            if f == MODEL_METADATA_PROPS and w == 2:
                key = value = ""
                for f2, w2, a2, b2 in _fields(buf, a, b):
                    if w2 == 2 and f2 == ENTRY_KEY:
                        key = _text(buf, a2, b2)
                    elif w2 == 2 and f2 == ENTRY_VALUE:
                        value = _text(buf, a2, b2)
                out[key] = value
    except (ValueError, IndexError) as exc:
        raise AscswError(f"{name} is not a readable ONNX model ({exc}); the file is damaged") from None
    return out


# the graph's interface: GraphProto.input / output (ValueInfoProto: name, type -> tensor_type -> elem_type, shape)
GRAPH_INPUT, GRAPH_OUTPUT, TENSOR_NAME = 11, 12, 8
VALUE_NAME, VALUE_TYPE, TYPE_TENSOR, TENSOR_ELEM_TYPE, TENSOR_SHAPE = 1, 2, 1, 1, 2
SHAPE_DIM, DIM_VALUE, DIM_PARAM = 1, 1, 2
TYPE_OTHERS = (4, 5, 7, 8, 9)  # TypeProto's sequence, map, opaque, sparse tensor and optional types
ONNX_FLOAT = 1


@dataclasses.dataclass
class GraphInterface:
    """What the runtime's contract needs of a graph before an engine sees it: its tensors in and out (each as
    (name, element type, dims with None where a dim is symbolic or absent, or None for no shape)), and whether it
    holds anything beyond a straight line of nodes (subgraphs of If / Loop / Scan, model-local functions)."""
    inputs: List[Tuple[str, int, Optional[List[Optional[int]]]]]
    outputs: List[Tuple[str, int, Optional[List[Optional[int]]]]]
    control_flow: bool


def graph_interface(model: bytes, name: str = "model") -> GraphInterface:
    buf = memoryview(model)
    inputs, outputs, initializers, control = [], [], set(), False
    try:
        for f, w, a, b in _fields(buf, 0, len(buf)):
            if w == 2 and f == MODEL_FUNCTIONS:
                control = True
            elif w == 2 and f == MODEL_GRAPH:
                for f2, w2, a2, b2 in _fields(buf, a, b):
                    if w2 != 2:
                        continue
                    if f2 in (GRAPH_INPUT, GRAPH_OUTPUT):
                        (inputs if f2 == GRAPH_INPUT else outputs).append(_value_info(buf, a2, b2))
                    elif f2 == GRAPH_INITIALIZER:
                        initializers.update(_text(buf, a3, b3) for f3, w3, a3, b3 in _fields(buf, a2, b2)
                                            if f3 == TENSOR_NAME and w3 == 2)
                    elif f2 == GRAPH_NODE:
                        control = control or _has_subgraph(buf, a2, b2)
    except (ValueError, IndexError) as exc:
        raise AscswError(f"{name} is not a readable ONNX model ({exc}); the file is damaged") from None
    return GraphInterface([i for i in inputs if i[0] not in initializers], outputs, control)


def _value_info(buf, s, e) -> Tuple[str, int, Optional[List[Optional[int]]]]:
    """As protobuf reads it: a message given twice is merged (a shape's dims added up), and of a oneof the last
    given wins (a TypeProto that is then a sequence, map, optional or sparse tensor is no tensor)."""
    value_name, elem_type, dims = "", 0, None
    for f, w, a, b in _fields(buf, s, e):
        if f == VALUE_NAME and w == 2:
            value_name = _text(buf, a, b)
        elif f == VALUE_TYPE and w == 2:
            for f2, w2, a2, b2 in _fields(buf, a, b):
                if f2 in TYPE_OTHERS:
                    elem_type, dims = 0, None
                elif f2 == TYPE_TENSOR and w2 == 2:
                    for f3, w3, a3, b3 in _fields(buf, a2, b2):
                        if f3 == TENSOR_ELEM_TYPE and w3 == 0:
                            elem_type = a3
                        elif f3 == TENSOR_SHAPE and w3 == 2:
                            dims = (dims or []) + [_dim(buf, a4, b4) for f4, w4, a4, b4 in _fields(buf, a3, b3)
                                                   if f4 == SHAPE_DIM and w4 == 2]
    return value_name, elem_type, dims


def _dim(buf, s, e) -> Optional[int]:
    """dim_value, or None where the last of the oneof is a dim_param (or neither is given)."""
    value = None
    for f, w, a, _ in _fields(buf, s, e):
        if f == DIM_VALUE and w == 0:
            value = a
        elif f == DIM_PARAM and w == 2:
            value = None
    return value


def _has_subgraph(buf, s, e) -> bool:
    return any(f2 in (ATTR_G, ATTR_GRAPHS) and w2 == 2
               for f, w, a, b in _fields(buf, s, e) if f == NODE_ATTRIBUTE and w == 2
               for f2, w2, _, _ in _fields(buf, a, b))
