"""TorchScript (traced, frozen) and torch.export (.pt2) artifacts, each carrying the runtime metadata.

TorchScript is deprecated by PyTorch in favour of torch.export; both are written so that users on either
side of that change have a file that loads with the same output.
"""
from __future__ import annotations

import contextlib
import io
import json
import pickle
import re
import warnings
import zipfile
from pathlib import Path
from typing import Any, Dict, Iterator, Tuple

import torch

from ascsw.errors import AscswError

META_FILE = "ascsw.json"
# What torch.export.save writes for a plain nn.Module like ours: raw tensor bytes with their configs, the graph as
# JSON, the example inputs, the extra files and the archive's version marks. torch.export.load would also unpickle
# with plain pickle (weights and constants marked use_pickle, opaque objects, a legacy whole state dict) and load
# AOTInductor's shared libraries (torch/export/pt2_archive/_package.py, torch 2.13): code that runs on loading. An
# archive with any other entry is refused before torch opens it.
PT2_ENTRIES = re.compile(r"[^/]+/(data/weights/(weight_\d+|model_weights_config\.json)"
                         r"|data/constants/(tensor_\d+|model_constants_config\.json)|models/model\.json"
                         r"|data/sample_inputs/model\.pt|extra/[^/]+|archive_format|archive_version|byteorder"
                         r"|\.data/version|\.data/serialization_id)")
PT2_CONFIGS = re.compile(r"[^/]+/data/(weights|constants)/model_(weights|constants)_config\.json")
PT2_GRAPH = re.compile(r"[^/]+/models/model\.json")
# The graph JSON is code too: torch.export.load hands every symbolic size's expr_str to sympy.sympify (an eval;
# torch/_export/serde/serialize.py), resolves a node's target by attribute from the torch module (any function
# reachable from it, os.system through torch.serialization.os, runs on the forward pass) and execs guards_code
# (torch/export/_unlift.py). Our exports have static shapes, no guards and only ATen operators: nothing else passes.
ATEN_TARGET = re.compile(r"torch\.ops\.aten\.[A-Za-z0-9_]+\.[A-Za-z0-9_]+")
SYMBOLIC_KEYS = ("as_expr", "expr_str", "as_custom_obj")
MAX_GRAPH_BYTES = 64 << 20  # the default model's graph is 0.35 MB


def save_torchscript(model, path: Path, input_size: Tuple[int, int], meta: Dict[str, Any]) -> Dict[str, Any]:
    x = torch.zeros(1, 3, *input_size)
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        traced = torch.jit.trace(model.eval(), (x,), check_trace=False)
        frozen = torch.jit.freeze(traced)
        # optimize_for_inference rewrites for the local CPU (MKLDNN layouts): not for a file that travels
        torch.jit.save(frozen, str(path), _extra_files={META_FILE: json.dumps(meta)})
    return {"exporter": "torch.jit.trace + freeze", "optimize_for_inference": False}


def save_torch_export(model, path: Path, input_size: Tuple[int, int], meta: Dict[str, Any]) -> Dict[str, Any]:
    x = torch.zeros(1, 3, *input_size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        program = torch.export.export(model.eval(), (x,))
        torch.export.save(program, str(path), extra_files={META_FILE: json.dumps(meta)})
    return {"exporter": "torch.export.export"}


def check_pt2_archive(data: bytes, name: str) -> None:
    """Refuse a .pt2 whose loading would run code (see PT2_ENTRIES): a bundle whose manifest was rewritten with the
    file passes the hash check, and ``ascsw-export --verify`` must not be what runs it."""
    from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json

    fix = "re-export the bundle with ascsw-export"
    try:
        archive = zipfile.ZipFile(io.BytesIO(data))
        entries = archive.namelist()
        roots = {e.split("/")[0] for e in entries}
        if len(entries) != len(set(entries)) or len(roots) != 1:  # which copy torch's own reader takes is not ours
            raise AscswError(f"{name}: refused: its entries are duplicated or under {len(roots)} roots, which an "
                             f"ascsw export never writes; {fix}")
        for entry in entries:
            if not PT2_ENTRIES.fullmatch(entry):
                raise AscswError(f"{name}: refused: it holds {entry!r}, which an ascsw export never writes and "
                                 f"torch.export.load could unpickle or load as code; {fix}")
            if PT2_GRAPH.fullmatch(entry):
                _check_graph(load_json(archive.read(entry), f"{name}: {entry}", MAX_GRAPH_BYTES, fix), name, fix)
            if PT2_CONFIGS.fullmatch(entry):
                config = load_json(archive.read(entry), f"{name}: {entry}", MAX_METADATA_BYTES, fix)
                payloads = config.get("config") if isinstance(config, dict) else None
                if not isinstance(payloads, dict) or not all(isinstance(p, dict) for p in payloads.values()):
                    raise AscswError(f"{name}: {entry} is not a torch.export payload config; {fix}")
                pickled = sorted(k for k, p in payloads.items() if p.get("use_pickle") is not False)
                if pickled:
                    raise AscswError(f"{name}: refused: {entry} has {pickled[0]} stored as a pickle, which would run "
                                     f"code when loaded (an ascsw export stores raw tensors); {fix}")
    except (zipfile.BadZipFile, OSError, EOFError, RuntimeError, NotImplementedError) as exc:  # damaged, encrypted
        raise AscswError(f"{name}: not a readable torch.export archive ({exc}); {fix}") from None


def _check_graph(program: Any, name: str, fix: str) -> None:
    """The exported program's JSON holds nothing torch would evaluate (see ATEN_TARGET's comment)."""
    if not isinstance(program, dict) or not isinstance(program.get("graph_module"), dict):
        raise AscswError(f"{name}: models/model.json is not an exported program; {fix}")
    if program.get("range_constraints") or program.get("guards_code"):
        raise AscswError(f"{name}: refused: its graph has symbolic shapes or guards, which torch evaluates as code "
                         f"when loading (an ascsw export has static shapes); {fix}")
    stack = [program]
    while stack:
        item = stack.pop()
        if isinstance(item, list):
            stack.extend(item)
        elif isinstance(item, dict):
            symbolic = next((k for k in SYMBOLIC_KEYS if k in item), None)
            if symbolic:
                raise AscswError(f"{name}: refused: its graph has symbolic values ({symbolic}), which torch evaluates "
                                 "as code when loading (an ascsw export has static shapes and no custom objects); "
                                 f"{fix}")
            target = item.get("target") if "inputs" in item and "outputs" in item else None  # a graph node
            if target is not None and not (isinstance(target, str) and ATEN_TARGET.fullmatch(target)):
                raise AscswError(f"{name}: refused: its graph calls {str(target)[:80]!r}, not an ATen operator; "
                                 f"torch would resolve and run it (an ascsw export calls only torch.ops.aten); {fix}")
            stack.extend(item.values())


@contextlib.contextmanager
def _weights_only_unpickling() -> Iterator[None]:
    """torch.load made weights-only while torch.export.load runs: it reads the example inputs with
    ``weights_only=True`` and, should that fail, again with ``weights_only=False``
    (torch/_export/serde/serialize.py, deserialize_torch_artifact), which a crafted file would use to run code."""
    real = torch.load

    def weights_only_load(*args: Any, **kwargs: Any) -> Any:
        kwargs["weights_only"] = True
        return real(*args, **kwargs)

    torch.load = weights_only_load  # process-wide while it runs: the export and verify CLIs load one at a time
    try:
        yield
    finally:
        torch.load = real


def load(fmt: str, data: bytes, name: str = "the artifact") -> Tuple[Any, Dict[str, Any]]:
    """(module, metadata) of a TorchScript or torch.export artifact from its bytes (already hash-checked).
    TorchScript's loader has its own unpickler, which builds only TorchScript types and tensors."""
    extra = {META_FILE: ""}
    if fmt == "torchscript":
        module = torch.jit.load(io.BytesIO(data), map_location="cpu", _extra_files=extra)
    else:
        check_pt2_archive(data, name)
        try:
            with _weights_only_unpickling():
                module = torch.export.load(io.BytesIO(data), extra_files=extra).module()
        except pickle.UnpicklingError as exc:
            first = str(exc).splitlines()[0]
            raise AscswError(f"{name}: refused: its example inputs hold Python objects that would run code when "
                             f"unpickled ({first}); re-export the bundle with ascsw-export") from None
    from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json

    return module, load_json(extra[META_FILE], f"the {fmt} artifact's embedded metadata", MAX_METADATA_BYTES,
                             "re-export the bundle")


def load_torchscript(path: Path):
    return load("torchscript", Path(path).read_bytes(), str(path))


def load_torch_export(path: Path):
    return load("torch_export", Path(path).read_bytes(), str(path))
