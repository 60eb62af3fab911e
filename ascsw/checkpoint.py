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
from pathlib import Path
from typing import Any, Dict, List, Optional

from ascsw.errors import AscswError
from ascsw.weights import LoadReport, apply_state_dict, read_state_dict  # noqa: F401  (the public names)

FORMAT = "ascsw-checkpoint"
FORMAT_VERSION = 1
BUNDLED_DIR = Path(__file__).resolve().parent / "checkpoints"


def save(model, path: Path | str, force: bool = True, half: bool = False, **metadata: Any) -> Path:
    """Write ``model`` (which carries ``.config``) and ``metadata`` (provenance, metrics, config overrides)."""
    from safetensors.torch import save as serialize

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
    # serialized in memory, written by Python: a full disk is an OSError (safetensors' own writer raises its own
    # error type, which the CLIs could not tell from a bug)
    data = serialize(tensors, metadata={"format": FORMAT, "ascsw": json.dumps(info, default=str)})
    with atomic_file(path, force=force) as tmp:
        tmp.write_bytes(data)
    return path


def load(path: Path | str, architecture: Optional[str] = None, strict: bool = True, **options: Any):
    """Model in eval mode carrying ``config`` (ModelConfig), ``metadata`` and ``load_report``.

    ``path`` is a file or the name of a bundled checkpoint. ``architecture`` (and ``options``) are needed
    only for bare state_dicts, which carry no description of themselves.
    """
    from ascsw.models import ModelConfig, create_model
    from ascsw.runtime.contract import BundleFormatError, with_fix

    if not Path(path).exists() and str(path) in list_bundled():
        path = bundled(str(path))
    tensors, info = read_state_dict(path, tuple(list_bundled()))
    if info:
        if not isinstance(info.get("config"), dict):
            raise AscswError(f"{path}: its ascsw metadata has no `config` object (architecture, input size, ...); "
                             "the file is damaged or was not written by ascsw.checkpoint.save")
        version = info.get("format_version", 0)
        if isinstance(version, bool) or not isinstance(version, int):
            raise AscswError(f"{path}: its ascsw metadata's `format_version` is {version!r}, not an integer; the "
                             "file is damaged or was not written by ascsw.checkpoint.save")
        if info.get("format") != FORMAT or version > FORMAT_VERSION:
            raise AscswError(f"{path}: checkpoint format {info.get('format')} v{info.get('format_version')} "
                             f"is newer than this ascsw reads (v{FORMAT_VERSION}); upgrade ascsw")
        try:
            config = ModelConfig.from_dict(info["config"], f"{path}: its config")
        except BundleFormatError as exc:
            raise with_fix(exc, "the file was edited or damaged: use the checkpoint as ascsw-train or "
                                "ascsw.checkpoint.save wrote it") from None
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


def operating_points_path(checkpoint_path: Path | str) -> Path:
    """Where ascsw-frontier records a checkpoint's chosen operating points: beside it, same stem."""
    p = Path(checkpoint_path)
    return p.with_name(p.name[: -len(p.suffix)] + ".operating_points.json" if p.suffix else p.name + ".operating_points.json")


def operating_points(checkpoint_path: Path | str) -> Dict[str, Dict[str, Any]]:
    """Per device profile, the operating point ascsw-frontier chose for a checkpoint (input size, resize, SW and
    how it was chosen), which ``ascsw-export --profile P`` uses unless ``--input-size`` is given."""
    from ascsw.runtime.contract import RESIZE_POLICIES, BundleFormatError, SWSettings, check_preprocessing, with_fix

    path = operating_points_path(checkpoint_path)
    if not path.is_file():
        return {}
    from ascsw.runtime.documents import read_json

    data = read_json(path, fix="re-run ascsw-frontier --record or remove it")
    points = data.get("profiles") if isinstance(data, dict) else None
    if not isinstance(points, dict):
        raise AscswError(f"{path}: needs a `profiles` object (profile -> operating point)")
    out = {}
    for profile, p in points.items():
        where = f"{path}: profiles.{profile}"
        if not isinstance(p, dict) or not isinstance(p.get("provenance"), dict):
            raise AscswError(f"{where} needs `input_size`, `sw` and a `provenance` object")
        try:
            size = check_preprocessing({"input_size": p.get("input_size"), "classes": ["background", "cable"],
                                        "mean": [0, 0, 0], "std": [1, 1, 1]}, where)["input_size"]
            sw = None if p.get("sw") is None else SWSettings.from_dict(p["sw"], f"{where}.sw").to_dict()
        except BundleFormatError as exc:
            raise with_fix(exc, "re-run ascsw-frontier --record or remove it") from None
        resize = p.get("resize", "stretch")
        if resize not in RESIZE_POLICIES:
            raise AscswError(f"{where}: resize {resize!r} is not one of {', '.join(RESIZE_POLICIES)}")
        out[profile] = {"input_size": list(size), "resize": resize, "sw": sw, "provenance": p["provenance"],
                        **{k: p[k] for k in ("precision", "backend") if isinstance(p.get(k), str)}}
    return out


def record_operating_point(checkpoint_path: Path | str, profile: str, point: Dict[str, Any]) -> Path:
    """Write (atomically) the chosen point for one profile, keeping the others."""
    from ascsw.fsutil import atomic_file

    path = operating_points_path(checkpoint_path)
    current = {"profiles": operating_points(checkpoint_path)}
    current["profiles"][profile] = point
    with atomic_file(path, force=True) as tmp:
        tmp.write_text(json.dumps(current, indent=2) + "\n")
    return path
