"""Reading weights files (safetensors, PyTorch state_dicts) and fitting them to a module, never unpickling code.

Shared by checkpoints (ascsw.checkpoint) and backbone weights (ascsw.models.pretrained), which is why it lives
apart from both: neither imports the other through it.
"""
from __future__ import annotations

import dataclasses
import struct
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from ascsw.errors import AscswError
from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json

MAX_HEADER_BYTES = 100 << 20  # what safetensors itself allows

_PREFIXES = ("module.", "model.", "_orig_mod.", "net.")
_STATE_KEYS = ("state_dict", "model_state", "model", "net", "weights")


@dataclasses.dataclass
class LoadReport:
    """Which keys of a state_dict were used, and which were missing, unexpected or of another shape."""

    used: List[str] = dataclasses.field(default_factory=list)
    missing: List[str] = dataclasses.field(default_factory=list)
    unexpected: List[str] = dataclasses.field(default_factory=list)
    mismatched: List[Tuple[str, Tuple[int, ...], Tuple[int, ...]]] = dataclasses.field(default_factory=list)
    skipped: List[str] = dataclasses.field(default_factory=list)  # dropped on purpose (e.g. classifier.*)
    stripped_prefix: str = ""

    @property
    def exact(self) -> bool:
        return not (self.missing or self.unexpected or self.mismatched)

    def summary(self, limit: int = 5) -> str:
        def few(items: List[Any]) -> str:
            shown = ", ".join(str(i) for i in items[:limit])
            return shown + (f" (+{len(items) - limit} more)" if len(items) > limit else "")

        parts = [f"{len(self.used)} used"]
        if self.stripped_prefix:
            parts.append(f"prefix {self.stripped_prefix!r} stripped")
        if self.skipped:
            parts.append(f"{len(self.skipped)} skipped on purpose ({few(self.skipped)})")
        if self.missing:
            parts.append(f"{len(self.missing)} missing ({few(self.missing)})")
        if self.unexpected:
            parts.append(f"{len(self.unexpected)} unexpected ({few(self.unexpected)})")
        if self.mismatched:
            parts.append(f"{len(self.mismatched)} of another shape ("
                         + few([f"{k}: file {tuple(a)} vs model {tuple(b)}" for k, a, b in self.mismatched]) + ")")
        return "; ".join(parts)


def _strip_prefix(state: Dict[str, Any]) -> Tuple[Dict[str, Any], str]:
    for prefix in _PREFIXES:
        if state and all(k.startswith(prefix) for k in state):
            return {k[len(prefix):]: v for k, v in state.items()}, prefix
    return state, ""


def apply_state_dict(module, state: Dict[str, Any], strict: bool, what: str,
                     skip_prefixes: Tuple[str, ...] = ()) -> LoadReport:
    """Load matching tensors into ``module``; report the rest. Strict: anything off is an AscswError."""
    import torch

    state, prefix = _strip_prefix(dict(state))
    report = LoadReport(stripped_prefix=prefix)
    own = module.state_dict()
    to_load = {}
    for key, value in state.items():
        if any(key.startswith(p) for p in skip_prefixes):
            report.skipped.append(key)
        elif key not in own:
            report.unexpected.append(key)
        elif not isinstance(value, torch.Tensor):
            report.mismatched.append((key, (), tuple(own[key].shape)))
        elif tuple(value.shape) != tuple(own[key].shape):
            report.mismatched.append((key, tuple(value.shape), tuple(own[key].shape)))
        else:
            to_load[key] = value.to(own[key].dtype)
            report.used.append(key)
    report.missing = [k for k in own if k not in state and not k.endswith("num_batches_tracked")]
    if strict and not report.exact:
        raise AscswError(f"{what} does not fit the model: {report.summary()}; "
                         "check the architecture (--arch) or load with strict=False to keep what matches")
    module.load_state_dict(to_load, strict=False)
    return report


def _read_safetensors(path: Path) -> Tuple[Dict[str, Any], Dict[str, str]]:
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(8)
        (n,) = struct.unpack("<Q", head)
        if 8 + n > size:
            raise AscswError(f"{path}: truncated safetensors file (header says {8 + n} bytes, file has {size}); "
                             "copy it again")
        if n > MAX_HEADER_BYTES:
            raise AscswError(f"{path}: the safetensors header claims {n} bytes, more than the {MAX_HEADER_BYTES} "
                             "safetensors allows; the file is damaged")
        header = load_json(f.read(n), f"{path}: its safetensors header", MAX_HEADER_BYTES, "the file is damaged")
        if not isinstance(header, dict):
            raise AscswError(f"{path}: corrupt safetensors header (not an object); the file is damaged")
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise AscswError(f"{path}: corrupt or truncated safetensors file ({exc}); copy it again") from None
    return tensors, header.get("__metadata__", {}) or {}


def _read_torch(path: Path) -> Any:
    import pickle
    import warnings
    import zipfile

    import torch

    try:
        # an open file, not the path: torch.load hands a path named *.safetensors to safetensors, which fails on a
        # pickle renamed so with a traceback. Its warning about a raw pickle's protocol precedes our own message.
        with open(path, "rb") as f, warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            return torch.load(f, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()
        detail = next((line for line in first if "GLOBAL" in line or "Unsupported" in line), first[0] if first else "")
        raise AscswError(f"{path}: refused: the file holds Python objects that would run code when unpickled "
                         f"({detail.strip()}); re-save only the state_dict (torch.save(model.state_dict(), ...)) "
                         "or convert it to safetensors") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError, struct.error, OSError) as exc:
        raise AscswError(f"{path}: not a readable PyTorch checkpoint ({str(exc).splitlines()[0]}); "
                         "the file is truncated or corrupt") from None


def _exported_model_format(path: Path) -> Optional[str]:
    """The format ("TorchScript" or "torch.export") of such an archive: torch.load's own refusals of them read as
    corruption."""
    import zipfile

    from ascsw.export.archive_audit import ZIP_ERRORS

    try:
        with zipfile.ZipFile(path) as archive:
            entries = archive.namelist()
    except ZIP_ERRORS:
        return None  # torch.load says what is wrong with it
    if any(e.split("/")[1:2] == ["code"] for e in entries):
        return "TorchScript"
    if any(e.split("/", 1)[1:] == ["models/model.json"] for e in entries):
        return "torch.export"
    return None


def read_state_dict(path: Path | str, bundled_names: Tuple[str, ...] = ()) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    """(tensors, ascsw metadata or {}) from a safetensors or PyTorch file, never unpickling code."""
    from ascsw.runtime.documents import check_input_file

    path = check_input_file(path, "checkpoint", "give the path to a .safetensors or .pt file"
                            + (f", or a bundled name ({', '.join(bundled_names)})" if bundled_names else ""))
    size = path.stat().st_size
    if size == 0:
        raise AscswError(f"{path}: empty file (0 bytes); the download or copy did not finish")
    with open(path, "rb") as f:
        magic = f.read(9)
    if len(magic) > 8 and magic[8:9] == b"{":
        tensors, meta = _read_safetensors(path)
        info = load_json(meta["ascsw"], f"{path}: its ascsw metadata", MAX_METADATA_BYTES,
                         "the file is damaged") if "ascsw" in meta else {}
        if not isinstance(info, dict):
            raise AscswError(f"{path}: its ascsw metadata is a {type(info).__name__}, not an object; the file is "
                             "damaged or not an ascsw checkpoint")
        return tensors, info
    if magic[:2] == b"PK" or magic[:1] == b"\x80":
        exported = _exported_model_format(path) if magic[:2] == b"PK" else None
        if exported:
            raise AscswError(f"{path}: a {exported} model (like a bundle's model.ts or model.pt2), not a checkpoint; "
                             "give the .safetensors or .pt checkpoint it was exported from (a bundle's manifest.json "
                             "names it under source_checkpoint)")
        obj = _read_torch(path)
    else:
        raise AscswError(f"{path}: neither a safetensors nor a PyTorch checkpoint (starts with {magic[:4]!r})")
    import torch

    if isinstance(obj, dict) and isinstance(obj.get("ascsw"), dict):
        return obj.get("state_dict", {}), obj["ascsw"]
    if isinstance(obj, dict):
        for key in _STATE_KEYS:
            if isinstance(obj.get(key), dict):
                return obj[key], {}
        if obj and all(isinstance(v, torch.Tensor) for v in obj.values()):
            return obj, {}
    raise AscswError(f"{path}: holds no state_dict (found {type(obj).__name__}"
                     + (f" with keys {sorted(obj)[:6]}" if isinstance(obj, dict) else "") + ")")
