"""Self-describing, versioned checkpoints that never unpickle arbitrary objects.

What we write is safetensors (tensors + a JSON header, no code) whose metadata holds the architecture and its
options, classes and output meaning, input size, mean/std and colour order, threshold and the training
provenance. Users' PyTorch files (.pt/.pth) are read with ``torch.load(weights_only=True)``, which refuses
anything but tensors and plain containers: a file that would run code on load is refused before the code
runs. Bare state_dicts (with ``module.`` prefixes and the like) import with a report of what matched.
"""
from __future__ import annotations

import dataclasses
import json
import struct
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from ascsw.errors import AscswError

FORMAT = "ascsw-checkpoint"
FORMAT_VERSION = 1
BUNDLED_DIR = Path(__file__).resolve().parent / "checkpoints"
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
        try:
            header = json.loads(f.read(n))
        except ValueError:
            raise AscswError(f"{path}: corrupt safetensors header; the file is damaged") from None
    try:
        tensors = load_file(str(path))
    except (SafetensorError, OSError, ValueError) as exc:
        raise AscswError(f"{path}: corrupt or truncated safetensors file ({exc}); copy it again") from None
    return tensors, header.get("__metadata__", {}) or {}


def _read_torch(path: Path) -> Any:
    import pickle
    import zipfile

    import torch

    try:
        return torch.load(str(path), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        first = str(exc).strip().splitlines()
        detail = next((line for line in first if "GLOBAL" in line or "Unsupported" in line), first[0] if first else "")
        raise AscswError(f"{path}: refused: the file holds Python objects that would run code when unpickled "
                         f"({detail.strip()}); re-save only the state_dict (torch.save(model.state_dict(), ...)) "
                         "or convert it to safetensors") from None
    except (RuntimeError, EOFError, zipfile.BadZipFile, ValueError, struct.error, OSError) as exc:
        raise AscswError(f"{path}: not a readable PyTorch checkpoint ({str(exc).splitlines()[0]}); "
                         "the file is truncated or corrupt") from None


def read_state_dict(path: Path | str) -> Tuple[Dict[str, Any], Dict[str, Any]]:
    """(tensors, ascsw metadata or {}) from a safetensors or PyTorch file, never unpickling code."""
    path = Path(path)
    if not path.is_file():
        raise AscswError(f"checkpoint {path} does not exist; give the path to a .safetensors or .pt file, "
                         f"or a bundled name ({', '.join(list_bundled()) or 'none installed'})")
    size = path.stat().st_size
    if size == 0:
        raise AscswError(f"{path}: empty file (0 bytes); the download or copy did not finish")
    with open(path, "rb") as f:
        magic = f.read(9)
    if len(magic) > 8 and magic[8:9] == b"{":
        tensors, meta = _read_safetensors(path)
        info = json.loads(meta["ascsw"]) if "ascsw" in meta else {}
        return tensors, info
    if magic[:2] == b"PK" or magic[:1] == b"\x80":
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


def save(model, path: Path | str, force: bool = True, half: bool = False, **metadata: Any) -> Path:
    """Write ``model`` (which carries ``.config``) and ``metadata`` (provenance, metrics, config overrides)."""
    import torch
    from safetensors.torch import save_file

    from ascsw.fsutil import atomic_file

    config = dataclasses.replace(model.config)
    for key in list(metadata):
        if hasattr(config, key):
            setattr(config, key, metadata.pop(key))
    info = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": config.to_dict(), **metadata}
    tensors = {}
    for k, v in model.state_dict().items():
        v = v.detach().cpu().contiguous()
        tensors[k] = v.half() if half and v.is_floating_point() else v
    path = Path(path)
    with atomic_file(path, force=force) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT, "ascsw": json.dumps(info, default=str)})
    return path


def load(path: Path | str, architecture: Optional[str] = None, strict: bool = True, **options: Any):
    """Model in eval mode carrying ``config`` (ModelConfig), ``metadata`` and ``load_report``.

    ``path`` is a file or the name of a bundled checkpoint. ``architecture`` (and ``options``) are needed
    only for bare state_dicts, which carry no description of themselves.
    """
    from ascsw.models import ModelConfig, create_model

    if not Path(path).exists() and str(path) in list_bundled():
        path = bundled(str(path))
    tensors, info = read_state_dict(path)
    if info:
        if info.get("format") != FORMAT or int(info.get("format_version", 0)) > FORMAT_VERSION:
            raise AscswError(f"{path}: checkpoint format {info.get('format')} v{info.get('format_version')} "
                             f"is newer than this ascsw reads (v{FORMAT_VERSION}); upgrade ascsw")
        config = ModelConfig.from_dict(info["config"])
        if architecture and architecture != config.architecture:
            raise AscswError(f"{path} is a {config.architecture!r} checkpoint, not {architecture!r}")
        model = create_model(config.architecture, **config.options)
    else:
        if architecture is None:
            raise AscswError(f"{path} is a bare state_dict with no description of its architecture; "
                             "name it (load(path, architecture='ascnet') or --arch ascnet)")
        model = create_model(architecture, **options)
        config = model.config
    model.load_report = apply_state_dict(model, tensors, strict, what=str(path))
    model.config = config
    model.metadata = {k: v for k, v in info.items() if k != "config"}
    model.source_path = str(path)
    return model.eval()


def list_bundled() -> List[str]:
    return sorted(p.stem for p in BUNDLED_DIR.glob("*.safetensors"))


def bundled(name: str) -> Path:
    """Path of a checkpoint shipped in the package (trained on the synthetic top-down set)."""
    path = BUNDLED_DIR / f"{name}.safetensors"
    if not path.is_file():
        raise AscswError(f"no bundled checkpoint {name!r}; available: {', '.join(list_bundled()) or 'none'}")
    return path
