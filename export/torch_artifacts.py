"""TorchScript (traced, frozen) and torch.export (.pt2) artifacts, each carrying the runtime metadata.

TorchScript is deprecated by PyTorch in favour of torch.export; both are written so that users on either
side of that change have a file that loads with the same output.
"""
from __future__ import annotations

import io
import json
import warnings
from pathlib import Path
from typing import Any, Dict, Tuple

import torch

META_FILE = "ascsw.json"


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


def load(fmt: str, data: bytes) -> Tuple[Any, Dict[str, Any]]:
    """(module, metadata) of a TorchScript or torch.export artifact from its bytes (already hash-checked)."""
    extra = {META_FILE: ""}
    if fmt == "torchscript":
        module = torch.jit.load(io.BytesIO(data), map_location="cpu", _extra_files=extra)
    else:
        module = torch.export.load(io.BytesIO(data), extra_files=extra).module()
    from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json

    return module, load_json(extra[META_FILE], f"the {fmt} artifact's embedded metadata", MAX_METADATA_BYTES,
                             "re-export the bundle")


def load_torchscript(path: Path):
    return load("torchscript", Path(path).read_bytes())


def load_torch_export(path: Path):
    return load("torch_export", Path(path).read_bytes())
