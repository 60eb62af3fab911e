"""TorchScript (traced, frozen) and torch.export (.pt2) artifacts, each carrying the runtime metadata.

TorchScript is deprecated by PyTorch in favour of torch.export; both are written so that users on either
side of that change have a file that loads with the same output.
"""
from __future__ import annotations

import contextlib
import io
import json
import pickle
import warnings
from pathlib import Path
from typing import Any, Dict, Iterator, Tuple

import torch

from ascsw.errors import AscswError
from ascsw.export.archive_audit import TS_DEBUG, check_pt2_archive, check_torchscript_archive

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
    """(module, metadata) of a TorchScript or torch.export artifact from its bytes (already hash-checked), once the
    archive holds nothing but what an ascsw export writes (export/archive_audit.py). torch opens a copy written
    from exactly the records that were checked, so that no reading of the file but the checked one is loaded."""
    extra = {META_FILE: ""}
    try:
        if fmt == "torchscript":
            records = check_torchscript_archive(data, name)
            checked = _written({k: v for k, v in records.items() if not TS_DEBUG.fullmatch(k)})
            module = torch.jit.load(io.BytesIO(checked), map_location="cpu", _extra_files=extra)
        else:
            checked = _written(check_pt2_archive(data, name))
            try:
                with _weights_only_unpickling():
                    module = torch.export.load(io.BytesIO(checked), extra_files=extra).module()
            except pickle.UnpicklingError as exc:  # the weights-only read of the example inputs
                first = str(exc).splitlines()[0]
                raise AscswError(f"{name}: refused: its example inputs hold Python objects that would run code "
                                 f"when unpickled ({first}); re-export the bundle with ascsw-export") from None
    except AscswError:
        raise
    except Exception as exc:  # noqa: BLE001 - torch's loaders raise many types on a damaged file; each is one message
        first = (str(exc).strip().splitlines() or [""])[0][:200]
        raise AscswError(f"{name}: torch cannot load it ({type(exc).__name__}: {first}); re-export the bundle with "
                         "ascsw-export") from None
    from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json

    return module, load_json(extra[META_FILE], f"the {fmt} artifact's embedded metadata", MAX_METADATA_BYTES,
                             "re-export the bundle")


def _written(records: Dict[str, bytes]) -> bytes:
    """An archive of these records by torch's own writer (its readers need that writer's alignment)."""
    out = io.BytesIO()
    writer = torch._C.PyTorchFileWriter(out)
    for entry, data in records.items():
        writer.write_record(entry, data, len(data))
    writer.write_end_of_file()
    del writer  # the writer finishes the archive when it is destroyed
    return out.getvalue()


def load_torchscript(path: Path):
    return load("torchscript", Path(path).read_bytes(), str(path))


def load_torch_export(path: Path):
    return load("torch_export", Path(path).read_bytes(), str(path))
