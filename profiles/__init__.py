"""Device profiles (TOML shipped as package data): hardware, software stack, protocol, reference points.

Export reads the constraints (highest ONNX opset, exporter, precisions, int8 activation type); the benchmark
reads the hardware peaks, the measurement protocol and the published reference points. The schema check is
small and explicit so that a mistyped profile fails with the file and key named.
"""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Any, Dict, List

from ascsw.errors import AscswError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.8-3.10 on the robot
    import tomli as tomllib

PROFILE_DIR = Path(__file__).resolve().parent
PRECISIONS = ("fp32", "fp16", "int8")
FORMATS = ("onnx", "torchscript", "torch_export")
INT8_ACTIVATIONS = ("uint8", "int8_symmetric", "none")
STATUSES = ("measured", "derived", "unconfirmed")
REQUIRED = {
    "schema": int, "name": str, "description": str, "hardware": dict, "software": dict, "execution": dict,
    "protocol": dict,
}
REQUIRED_SOFTWARE = {"max_onnx_opset": int, "onnx_exporter": str, "precisions": list, "formats": list,
                     "int8_activations": str}


def list_profiles() -> List[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def _fail(path: Path, message: str) -> None:
    raise AscswError(f"profile {path}: {message}")


def validate(data: Dict[str, Any], path: Path) -> Dict[str, Any]:
    for key, kind in REQUIRED.items():
        if not isinstance(data.get(key), kind):
            _fail(path, f"needs `{key}` ({kind.__name__})")
    sw = data["software"]
    for key, kind in REQUIRED_SOFTWARE.items():
        if not isinstance(sw.get(key), kind):
            _fail(path, f"needs `software.{key}` ({kind.__name__})")
    bad = [p for p in sw["precisions"] if p not in PRECISIONS]
    if bad:
        _fail(path, f"unknown precision {bad}; valid: {', '.join(PRECISIONS)}")
    bad = [f for f in sw["formats"] if f not in FORMATS]
    if bad:
        _fail(path, f"unknown format {bad}; valid: {', '.join(FORMATS)}")
    if sw["int8_activations"] not in INT8_ACTIVATIONS:
        _fail(path, f"software.int8_activations must be one of {', '.join(INT8_ACTIVATIONS)}")
    if sw["onnx_exporter"] not in ("dynamo", "torchscript"):
        _fail(path, "software.onnx_exporter must be 'dynamo' or 'torchscript'")
    for key, value in data["hardware"].items():
        if isinstance(value, dict) and "value" in value and value.get("status") not in STATUSES:
            _fail(path, f"hardware.{key} needs status = one of {', '.join(STATUSES)}")
    for i, ref in enumerate(data.get("reference", [])):
        for key in ("model", "resolution", "latency_ms", "precision", "status", "source"):
            if key not in ref:
                _fail(path, f"reference #{i + 1} needs `{key}`")
        if ref["status"] not in STATUSES:
            _fail(path, f"reference #{i + 1} status must be one of {', '.join(STATUSES)}")
    return data


def load_profile(name_or_path: str) -> Dict[str, Any]:
    """A shipped profile by name, or a TOML file of the same schema."""
    path = Path(name_or_path)
    if not path.suffix == ".toml":
        path = PROFILE_DIR / f"{name_or_path}.toml"
        if not path.is_file():
            raise AscswError(f"unknown profile {name_or_path!r}; available: {', '.join(list_profiles())}")
    elif not path.is_file():
        raise AscswError(f"profile file {path} does not exist")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise AscswError(f"profile {path} is not valid TOML: {exc}") from None
    data = validate(data, path)
    data["path"] = str(path)
    return data


def value(entry: Any) -> Any:
    """A hardware figure's number, whether written plain or as {value, status, source}."""
    return entry.get("value") if isinstance(entry, dict) else entry
