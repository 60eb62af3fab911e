"""What the runtime must know of an ONNX model before loading it, read from its bytes without the onnx package:
the external-data files it refers to, and its metadata_props (where ascsw keeps the model's metadata).

The robot side has onnxruntime (or OpenVINO) but not onnx, and neither offers a way to ask for the first. It
matters: a model loaded
from bytes resolves its external data against the *working directory* (onnxruntime reads ``w.bin`` from
wherever the process runs), so the runtime must know every file a model pulls in, check each against the
manifest, and give onnxruntime only those. This walks the protobuf wire format over the few messages that can
hold tensors (ModelProto.graph, GraphProto.initializer / sparse_initializer / node, NodeProto.attribute,
AttributeProto.t / tensors / g / graphs, TensorProto.external_data) and skips everything else by length, so a
10 MB model is scanned in milliseconds.
"""
from __future__ import annotations

from typing import Dict, Iterator, List, Tuple

from ascsw.errors import AscswError

# field numbers from onnx.proto3
MODEL_GRAPH, MODEL_METADATA_PROPS = 7, 14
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


def _tensor(buf, s, e, out: List[str]) -> None:
    external, location = False, None
    for f, w, a, b in _fields(buf, s, e):
        if f == TENSOR_DATA_LOCATION and w == 0:
            external = a == 1
        elif f == TENSOR_EXTERNAL_DATA and w == 2:
            key = value = None
            for f2, w2, a2, b2 in _fields(buf, a, b):
                if w2 == 2 and f2 == ENTRY_KEY:
                    key = bytes(buf[a2:b2]).decode("utf-8", "replace")
                elif w2 == 2 and f2 == ENTRY_VALUE:
                    value = bytes(buf[a2:b2]).decode("utf-8", "replace")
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
            for f2, w2, a2, b2 in _fields(buf, a, b):
                if f2 == NODE_ATTRIBUTE and w2 == 2:
                    _attribute(buf, a2, b2, out, depth)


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
            if f == MODEL_GRAPH and w == 2:
                _graph(buf, a, b, out, 0)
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
                        key = bytes(buf[a2:b2]).decode("utf-8", "replace")
                    elif w2 == 2 and f2 == ENTRY_VALUE:
                        value = bytes(buf[a2:b2]).decode("utf-8", "replace")
                out[key] = value
    except (ValueError, IndexError) as exc:
        raise AscswError(f"{name} is not a readable ONNX model ({exc}); the file is damaged") from None
    return out
