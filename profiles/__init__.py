"""Device profiles (TOML shipped as package data): hardware, software stack, protocol, reference points.

Export reads the constraints (highest ONNX opset, exporter, precisions, int8 activation type); the benchmark
reads the hardware peaks, the measurement protocol and the published reference points; ascsw-frontier the
real-time budget; SW tuning (ascsw-eval --sweep) the objective it optimises (``[objective]``: by what the robot
needs, ascsw.evaluation.objective, or by pixel IoU). The schema check is small and explicit so that a mistyped profile fails with the file and
key named, before any work. Profiles are named by file stem, by an alias (``orin`` = ``orin-nano``) or by an
unambiguous prefix.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Dict, List

from ascsw.errors import AscswError
from ascsw.profiles.profile import Profile, figure
from ascsw.runtime.contract import FORMATS, PRECISIONS

PROFILE_DIR = Path(__file__).resolve().parent
SCHEMA = 1
INT8_ACTIVATIONS = ("uint8", "int8_symmetric", "none")
STATUSES = ("measured", "derived", "unconfirmed")
OPSET_RANGE = (11, 20)  # what the exporters here can write (ascsw.export.onnx_export.IR_FOR_OPSET)
REQUIRED = {
    "schema": int, "name": str, "description": str, "hardware": dict, "software": dict, "execution": dict,
    "protocol": dict,
}
REQUIRED_SOFTWARE = {"max_onnx_opset": int, "onnx_exporter": str, "precisions": list, "formats": list,
                     "int8_activations": str}
MAX_PROFILE_THREADS = 256  # more than any board has cores; a bigger number only costs memory
PROTOCOL_MAX = {"warmup_s": 600.0, "duration_s": 3600.0, "min_iterations": 10 ** 6}
NONNEGATIVE_HARDWARE = ("peak_fp32_tflops", "peak_fp16_tflops", "peak_int8_tops")
POSITIVE_HARDWARE = ("memory_bandwidth_gbs", "cpu_slowdown_vs_host")
# [objective]: what SW tuning maximises (ascsw.evaluation.objective reads it; every key optional)
OBJECTIVE_KINDS = ("robot", "iou")
PHANTOM_METRICS = ("phantom_cells_per_frame", "phantom_obstacles_per_frame", "phantom_frame_rate",
                   "phantom_frame_rate_near")
OBJECTIVE_PREFER = ("fewer_phantoms", "recall")
OBJECTIVE_POSITIVE = ("tolerance_m", "near_m", "cell_m")
OBJECTIVE_KEYS = ("kind", "phantom_metric", "max_phantom", "recall_loss_max", "erosion_only", "prefer", "bands_m",
                  "min_points", "decay_frames") + OBJECTIVE_POSITIVE


def list_profiles() -> List[str]:
    return sorted(p.stem for p in PROFILE_DIR.glob("*.toml"))


def _fail(path: Path, message: str) -> None:
    raise AscswError(f"profile {path}: {message}")


def _number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def validate(data: Dict[str, Any], path: Path) -> Dict[str, Any]:
    if not isinstance(data.get("schema"), int) or isinstance(data.get("schema"), bool):
        _fail(path, "needs `schema` (int)")
    if data["schema"] != SCHEMA:
        _fail(path, f"schema {data['schema']} is not the one this ascsw reads ({SCHEMA}); "
                    + ("upgrade ascsw" if data["schema"] > SCHEMA else "update the profile"))
    for key, kind in REQUIRED.items():
        if not isinstance(data.get(key), kind):
            _fail(path, f"needs `{key}` ({kind.__name__})")
    sw = data["software"]
    for key, kind in REQUIRED_SOFTWARE.items():
        if not isinstance(sw.get(key), kind) or isinstance(sw.get(key), bool):
            _fail(path, f"needs `software.{key}` ({kind.__name__})")
    for key in ("precisions", "formats", "providers"):
        items = sw.get(key, []) if key != "providers" else data["execution"].get(key, [])
        if not isinstance(items, list) or not all(isinstance(x, str) for x in items):
            _fail(path, f"`{key}` must be a list of strings")
    if not isinstance(sw.get("refused_precisions", {}), dict):
        _fail(path, "software.refused_precisions must be a table")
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
    if not OPSET_RANGE[0] <= sw["max_onnx_opset"] <= OPSET_RANGE[1]:
        _fail(path, f"software.max_onnx_opset {sw['max_onnx_opset']} is outside what the exporter can write "
                    f"({OPSET_RANGE[0]}..{OPSET_RANGE[1]})")
    hw = data["hardware"]
    for key, v in hw.items():
        if isinstance(v, dict) and "value" in v and (v.get("status") not in STATUSES or not _number(v["value"])):
            if not _number(v["value"]):
                _fail(path, f"hardware.{key} value must be a finite number, got {v['value']!r}")
            _fail(path, f"hardware.{key} needs status = one of {', '.join(STATUSES)}")
    for key in NONNEGATIVE_HARDWARE + POSITIVE_HARDWARE:
        if key in hw:
            v = figure(hw[key])
            if not _number(v) or v < 0 or (key in POSITIVE_HARDWARE and v <= 0):
                _fail(path, f"hardware.{key} must be a finite number {'> 0' if key in POSITIVE_HARDWARE else '>= 0'}, "
                            f"got {v!r}")
    threads = data["execution"].get("intra_op_threads")
    if threads is not None and (not isinstance(threads, int) or isinstance(threads, bool) or
                                not 1 <= threads <= MAX_PROFILE_THREADS):
        _fail(path, f"execution.intra_op_threads must be an integer from 1 to {MAX_PROFILE_THREADS}, got {threads!r}")
    for key, v in data["protocol"].items():
        if key != "pin_clocks" and (not _number(v) or v < 0):
            _fail(path, f"protocol.{key} must be a finite number >= 0, got {v!r}")
        high = PROTOCOL_MAX.get(key)
        if high is not None and v > high:  # seconds and iterations of measurement per configuration
            _fail(path, f"protocol.{key} must be at most {high:g}, got {v!r}")
    dep = data.get("deployment", {})
    if not isinstance(dep, dict) or any(not _number(dep[k]) or dep[k] <= 0 for k in ("budget_ms", "realtime_fps")
                                        if k in dep):
        _fail(path, "deployment.budget_ms and deployment.realtime_fps must be positive numbers")
    _validate_objective(data.get("objective", {}), path)
    for key in ("detect", "aliases"):
        if not isinstance(data.get(key, []), list) or not all(isinstance(x, str) for x in data.get(key, [])):
            _fail(path, f"`{key}` must be a list of strings")
    refs = data.get("reference", [])
    if not isinstance(refs, list) or not all(isinstance(r, dict) for r in refs):
        _fail(path, "`reference` must be a list of [[reference]] tables")
    for i, ref in enumerate(refs):
        for key in ("model", "resolution", "latency_ms", "precision", "status", "source"):
            if key not in ref:
                _fail(path, f"reference #{i + 1} needs `{key}`")
        if not all(isinstance(ref[k], str) for k in ("model", "resolution", "precision", "source")):
            _fail(path, f"reference #{i + 1}: model, resolution, precision and source must be strings")
        if ref["status"] not in STATUSES:
            _fail(path, f"reference #{i + 1} status must be one of {', '.join(STATUSES)}")
        if not _number(ref["latency_ms"]) or ref["latency_ms"] <= 0:
            _fail(path, f"reference #{i + 1} latency_ms must be a positive number")
    return data


def _validate_objective(obj: Any, path: Path) -> None:
    if not isinstance(obj, dict):
        _fail(path, "`objective` must be a table")
    unknown = sorted(set(obj) - set(OBJECTIVE_KEYS))
    if unknown:
        _fail(path, f"objective.{unknown[0]} is not an objective setting; valid: {', '.join(OBJECTIVE_KEYS)}")
    if obj.get("kind", "robot") not in OBJECTIVE_KINDS:
        _fail(path, f"objective.kind must be one of {', '.join(OBJECTIVE_KINDS)}, got {obj.get('kind')!r}")
    if obj.get("phantom_metric", PHANTOM_METRICS[0]) not in PHANTOM_METRICS:
        _fail(path, f"objective.phantom_metric must be one of {', '.join(PHANTOM_METRICS)}, got "
                    f"{obj.get('phantom_metric')!r}")
    for key in OBJECTIVE_POSITIVE:
        if key in obj and (not _number(obj[key]) or obj[key] <= 0):
            _fail(path, f"objective.{key} must be a positive number of metres, got {obj[key]!r}")
    if obj.get("prefer", OBJECTIVE_PREFER[0]) not in OBJECTIVE_PREFER:
        _fail(path, f"objective.prefer must be one of {', '.join(OBJECTIVE_PREFER)}, got {obj.get('prefer')!r}")
    if "erosion_only" in obj and not isinstance(obj["erosion_only"], bool):
        _fail(path, f"objective.erosion_only must be true or false, got {obj['erosion_only']!r}")
    if "max_phantom" in obj and (not _number(obj["max_phantom"]) or obj["max_phantom"] < 0):
        _fail(path, f"objective.max_phantom must be a number >= 0, got {obj['max_phantom']!r}")
    if "recall_loss_max" in obj and (not _number(obj["recall_loss_max"]) or not 0 <= obj["recall_loss_max"] <= 1):
        _fail(path, f"objective.recall_loss_max must be a number from 0 to 1, got {obj['recall_loss_max']!r}")
    bands = obj.get("bands_m", [0, 1])
    if not isinstance(bands, list) or len(bands) < 2 or not all(_number(b) for b in bands) or bands[0] < 0 or \
            any(a >= b for a, b in zip(bands, bands[1:])):
        _fail(path, f"objective.bands_m must be increasing distances from 0 (e.g. [0, 1, 2, 3, 5]), got {bands!r}")
    for key, high in (("min_points", 10 ** 6), ("decay_frames", 10_000)):
        v = obj.get(key, 1)
        if not isinstance(v, int) or isinstance(v, bool) or not (key == "decay_frames" or v >= 1) or not 0 <= v <= high:
            _fail(path, f"objective.{key} must be a whole number from {0 if key == 'decay_frames' else 1} to {high}, "
                        f"got {v!r}")


def _read(path: Path) -> Dict[str, Any]:
    """A profile's TOML, parsed with the document limits (size, nesting: ascsw.runtime.documents)."""
    from ascsw.runtime.documents import MAX_TOML_BYTES, load_toml, read_limited

    data = read_limited(path, MAX_TOML_BYTES, "device profile", "a profile is a few kB of TOML")
    return load_toml(data, f"profile {path}", MAX_TOML_BYTES, "a profile is a few kB of TOML")


def resolve_name(name: str) -> str:
    """A shipped profile's file stem from its name, an alias or an unambiguous prefix."""
    names = list_profiles()
    if name in names:
        return name
    aliases = {}
    for n in names:
        for a in _read(PROFILE_DIR / f"{n}.toml").get("aliases", []) or []:
            aliases[a] = n
    if name in aliases:
        return aliases[name]
    matches = sorted({n for n in names if n.startswith(name)} | {n for a, n in aliases.items() if a.startswith(name)})
    if len(matches) == 1 and name:
        return matches[0]
    if matches:
        raise AscswError(f"profile {name!r} is ambiguous: it could be {', '.join(matches)}")
    shown = ", ".join(n + (f" ({', '.join(a for a, m in aliases.items() if m == n)})" if n in aliases.values() else "")
                      for n in names)
    raise AscswError(f"unknown profile {name!r}; available: {shown}")


def aliases_of(name: str) -> List[str]:
    return list(_read(PROFILE_DIR / f"{name}.toml").get("aliases", []) or [])


def load_profile(name_or_path: str) -> Profile:
    """A shipped profile by name, alias or prefix, or a TOML file of the same schema; checked, then typed."""
    path = Path(name_or_path)
    if not path.suffix == ".toml":
        path = PROFILE_DIR / f"{resolve_name(name_or_path)}.toml"
    else:
        from ascsw.runtime.documents import check_input_file

        check_input_file(path, "profile file")
    return Profile.from_dict(validate(_read(path), path), str(path))
