"""The bundle format as code: what `ascsw-export` writes and every reader (runtime, verify, eval, bench) reads.

Torch-free and Python 3.8+, so a robot can validate a bundle with nothing but this package. Each part is a
dataclass whose ``from_dict`` checks types and ranges and names the offending field, so a malformed manifest or
metadata ends in one :class:`BundleFormatError` (an AscswError), never a KeyError three calls later.

A bundle is a folder::

    manifest.json          Manifest: format, version, the model's metadata, artifacts, parity summary, files
    model.onnx ...         the artifacts (ArtifactEntry), each also listed in ``files`` with sha256 and size
    parity/reference.npz   the PyTorch reference the parity check compares against
    parity/parity.md       the parity report;  README.md  a short note for the robot side

Versioning rule (``format_version``, "MAJOR.MINOR"): a minor release only adds optional fields, so a reader reads
any minor of its own major and ignores what it does not know; a new major changes meaning, so a reader refuses a
newer major with the version found and the one supported. Older majors are read where this module knows how
(1 -> 2: the same fields, version written as the integer 1). The same version stamps the metadata embedded in
each ONNX file (``metadata_props["ascsw"]``), which is what the runtime preprocesses by.

Units: ``input_size`` is (height, width) in pixels; ``mean``/``std`` apply to pixel / 255 in ``colour_order``;
``threshold`` is a probability of the cable class; ``sw.match_distance`` is in pixels of the camera-resolution
mask; sizes in ``files`` are bytes.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import PurePosixPath, PureWindowsPath
from typing import Any, Dict, FrozenSet, List, Optional, Sequence, Tuple

from ascsw.errors import AscswError
from ascsw.runtime.limits import MAX_BUNDLE_FILES, MAX_NETWORK_SIDE

FORMAT = "ascsw-bundle"
FORMAT_VERSION = (2, 0)
READABLE_MAJORS = (1, 2)

FORMATS = ("onnx", "torchscript", "torch_export")
PRECISIONS = ("fp32", "fp16", "int8")
BACKENDS = ("onnxruntime", "openvino")  # the engines a bundle runs on (ascsw.runtime.engines)
AUTO = "auto"  # where a precision or backend is asked for: let the runtime choose (ascsw.runtime.segmenter, engines)
PRECISION_CHOICES = (AUTO,) + PRECISIONS
BACKEND_CHOICES = (AUTO,) + BACKENDS
COLOUR_ORDERS = ("rgb", "bgr")
RESIZE_POLICIES = ("stretch", "letterbox")
OUTPUTS = ("logits",)
MORPHS = ("erode", "dilate", "close")
ENCODER_STRIDE = 16  # the MobileNetV2 encoder's coarsest stride: every input side must be a multiple of it


class BundleFormatError(AscswError):
    """A manifest, metadata or SW setting that does not follow the bundle format."""


def version_text(version: Tuple[int, int] = FORMAT_VERSION) -> str:
    return f"{version[0]}.{version[1]}"


def parse_version(value: Any, where: str) -> Tuple[int, int]:
    """(major, minor) from "2.0", 2 or 1; refuses a newer major and anything unreadable."""
    if isinstance(value, bool) or not isinstance(value, (int, str)):
        raise BundleFormatError(f"{where}: format_version must be \"MAJOR.MINOR\", got {value!r}")
    m = re.fullmatch(r"(\d+)(?:\.(\d+))?", str(value).strip())
    if not m:
        raise BundleFormatError(f"{where}: format_version must be \"MAJOR.MINOR\", got {value!r}")
    version = (int(m.group(1)), int(m.group(2) or 0))
    if version[0] > FORMAT_VERSION[0]:
        raise BundleFormatError(f"{where}: format version {version_text(version)} is newer than this ascsw reads "
                                f"(up to {FORMAT_VERSION[0]}.x); upgrade ascsw (pip install -U ascsw) or re-export "
                                "the bundle with this version")
    if version[0] not in READABLE_MAJORS:
        raise BundleFormatError(f"{where}: format version {version_text(version)} is not one this ascsw can read "
                                f"({', '.join(f'{v}.x' for v in READABLE_MAJORS)}); re-export the bundle")
    return version


# ---- field checks: each names the field and what it must be --------------------------------------------------

BUNDLE_FIX = "re-export the bundle or fix the file"


def _fail(where: str, key: str, want: str, got: Any) -> BundleFormatError:
    shown = repr(got)
    return BundleFormatError(f"{where}: `{key}` must be {want}, got {shown[:80]}; {BUNDLE_FIX}")


def with_fix(exc: BundleFormatError, fix: str) -> AscswError:
    """The same message with another fix, for the documents these checks also serve that are not a bundle's (a
    checkpoint's config, a recorded operating point): "re-export the bundle" would send a user the wrong way."""
    return AscswError(str(exc).replace(BUNDLE_FIX, fix))


def _mapping(d: Any, where: str) -> Dict[str, Any]:
    if not isinstance(d, dict):
        raise BundleFormatError(f"{where}: must be a JSON object, got {type(d).__name__}; {BUNDLE_FIX}")
    return d


def _get(d: Dict[str, Any], key: str, where: str, default: Any = dataclasses.MISSING) -> Any:
    if key in d:
        return d[key]
    if default is dataclasses.MISSING:
        raise BundleFormatError(f"{where}: `{key}` is missing; {BUNDLE_FIX}")
    return default


def _str(d, key, where, default=dataclasses.MISSING, choices: Optional[Sequence[str]] = None) -> str:
    v = _get(d, key, where, default)
    if not isinstance(v, str) or (choices is not None and v not in choices):
        raise _fail(where, key, f"one of {', '.join(choices)}" if choices else "a string", v)
    return v


def _int(d, key, where, default=dataclasses.MISSING, low: Optional[int] = None) -> int:
    v = _get(d, key, where, default)
    if isinstance(v, bool) or not isinstance(v, int) or (low is not None and v < low):
        raise _fail(where, key, "an integer" + (f" >= {low}" if low is not None else ""), v)
    return v


def finite(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def _float(d, key, where, default=dataclasses.MISSING, positive: bool = False,
           open_unit: bool = False) -> float:
    v = _get(d, key, where, default)
    ok = finite(v) and (not positive or v > 0) and (not open_unit or 0 < v < 1)
    if not ok:
        want = "a number in (0, 1)" if open_unit else "a finite number" + (" > 0" if positive else "")
        raise _fail(where, key, want, v)
    return float(v)


def _floats(d, key, where, n: int, positive: bool = False) -> Tuple[float, ...]:
    v = _get(d, key, where)
    if not isinstance(v, (list, tuple)) or len(v) != n or not all(finite(x) and (not positive or x > 0) for x in v):
        raise _fail(where, key, f"{n} finite numbers" + (" > 0" if positive else ""), v)
    return tuple(float(x) for x in v)


def _dict(d, key, where, default=dataclasses.MISSING) -> Dict[str, Any]:
    v = _get(d, key, where, default)
    if not isinstance(v, dict):
        raise _fail(where, key, "an object", v)
    return v


def safe_name(name: Any, where: str) -> str:
    """A bundle-relative file name: relative, no `..`, no drive or backslash tricks. (Symlinks are refused when
    the file is read, see ascsw.runtime.bundle.)"""
    if not isinstance(name, str) or not name or "\x00" in name or "\\" in name:
        raise BundleFormatError(f"{where}: file name {name!r} is not a plain relative path inside the bundle")
    posix, win = PurePosixPath(name), PureWindowsPath(name)
    if posix.is_absolute() or win.is_absolute() or win.drive or ".." in posix.parts or name != posix.as_posix():
        raise BundleFormatError(f"{where}: file name {name!r} points outside the bundle (absolute or `..`); "
                                "a bundle may only name its own files")
    return name


# ---- the parts ----------------------------------------------------------------------------------------------

# Upper bounds where an SW number creates resources (a kernel array per frame, state per window frame); far above
# any useful setting (the paper's is kernel 1x1, window 55; the sweeps go to 2x2 and a few hundred frames).
SW_MAX_KERNEL = 64
SW_MAX_WINDOW = 10000


@dataclasses.dataclass(frozen=True)
class SWSettings:
    """SlidingWindowFilter parameters (SW.md), as a bundle recommends them."""

    kernel: Tuple[int, int] = (1, 1)
    window: int = 55
    tolerance: int = 10
    match_distance: Optional[float] = None
    morph: str = "erode"
    connectivity: int = 8

    @classmethod
    def from_dict(cls, d: Any, where: str = "sw") -> "SWSettings":
        d = _mapping(d, where)
        k = _get(d, "kernel", where, list(cls.kernel))  # the defaults are the class's: the paper's values
        if not isinstance(k, (list, tuple)) or len(k) != 2 or not all(
                isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= SW_MAX_KERNEL for x in k):
            raise _fail(where, "kernel", f"[rows, columns], two integers from 1 to {SW_MAX_KERNEL}", k)
        md = _get(d, "match_distance", where, None)
        if md is not None and not (finite(md) and md > 0):
            raise _fail(where, "match_distance", "null or a finite number of pixels > 0", md)
        conn = _int(d, "connectivity", where, cls.connectivity)
        if conn not in (4, 8):
            raise _fail(where, "connectivity", "4 or 8", conn)
        window = _int(d, "window", where, cls.window, low=1)
        if window > SW_MAX_WINDOW:
            raise _fail(where, "window", f"an integer from 1 to {SW_MAX_WINDOW} frames", window)
        return cls(kernel=(int(k[0]), int(k[1])), window=window,
                   tolerance=_int(d, "tolerance", where, cls.tolerance, low=0),
                   match_distance=None if md is None else float(md),
                   morph=_str(d, "morph", where, cls.morph, MORPHS), connectivity=conn)

    def to_dict(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {"kernel": list(self.kernel), "window": self.window, "tolerance": self.tolerance,
                               "match_distance": self.match_distance}
        if self.morph != "erode":
            out["morph"] = self.morph
        if self.connectivity != 8:
            out["connectivity"] = self.connectivity
        return out

    def filter_options(self) -> Dict[str, Any]:
        """Keyword arguments of SlidingWindowFilter."""
        return dataclasses.asdict(self)

    def replace(self, **changes: Any) -> "SWSettings":
        """A copy with some parameters changed, validated like a file would be."""
        return SWSettings.from_dict({**self.to_dict(), "morph": self.morph, "connectivity": self.connectivity,
                                     **{k: (list(v) if k == "kernel" else v) for k, v in changes.items()
                                        if v is not None}}, "SW override")


PAPER_SW = SWSettings()  # the paper's tuned values (SW.md) are SWSettings' defaults: their one home


def check_preprocessing(d: Dict[str, Any], where: str) -> Dict[str, Any]:
    """The fields a consumer needs to feed the network and read its output, checked; shared by bundle metadata
    and checkpoint configs so that both refuse the same mistakes."""
    size = _get(d, "input_size", where)
    if not isinstance(size, (list, tuple)) or len(size) != 2 or not all(
            isinstance(x, int) and not isinstance(x, bool) and 0 < x <= MAX_NETWORK_SIDE and x % ENCODER_STRIDE == 0
            for x in size):
        raise _fail(where, "input_size", f"[height, width], positive multiples of {ENCODER_STRIDE} up to "
                    f"{MAX_NETWORK_SIDE} (what --input-size takes)", size)
    classes = _get(d, "classes", where)
    if not isinstance(classes, (list, tuple)) or not classes or not all(isinstance(c, str) for c in classes):
        raise _fail(where, "classes", "a non-empty list of class names", classes)
    channel = _int(d, "cable_channel", where, 1 if len(classes) > 1 else 0, low=0)
    if channel >= len(classes):
        raise _fail(where, "cable_channel", f"a channel index below {len(classes)} (the number of classes)", channel)
    return {"input_size": (int(size[0]), int(size[1])), "mean": _floats(d, "mean", where, 3),
            "std": _floats(d, "std", where, 3, positive=True),
            "colour_order": _str(d, "colour_order", where, "rgb", COLOUR_ORDERS),
            "resize": _str(d, "resize", where, "stretch", RESIZE_POLICIES), "classes": tuple(classes),
            "output": _str(d, "output", where, "logits", OUTPUTS), "cable_channel": channel,
            "threshold": _float(d, "threshold", where, 0.5, open_unit=True)}


@dataclasses.dataclass(frozen=True)
class ModelMetadata:
    """What the runtime needs to use a model: embedded in every ONNX artifact and copied into the manifest."""

    architecture: str
    input_size: Tuple[int, int]
    mean: Tuple[float, float, float]
    std: Tuple[float, float, float]
    classes: Tuple[str, ...]
    cable_channel: int
    threshold: float
    colour_order: str = "rgb"
    resize: str = "stretch"
    output: str = "logits"
    layout: str = "NCHW"
    input_name: str = "input"
    output_name: str = "logits"
    options: Dict[str, Any] = dataclasses.field(default_factory=dict)
    sw: Optional[SWSettings] = None  # the recommended SW setting, None: the paper's
    source_checkpoint: Dict[str, Any] = dataclasses.field(default_factory=dict)
    toolchain: Dict[str, str] = dataclasses.field(default_factory=dict)
    profile: str = ""
    precision: Optional[str] = None  # set in an artifact's embedded copy
    operating_point: Optional[Dict[str, Any]] = None  # provenance of a chosen input size / SW (ascsw-frontier)
    extra: Dict[str, Any] = dataclasses.field(default_factory=dict)  # e.g. int8 quantisation details
    format_version: Tuple[int, int] = FORMAT_VERSION

    @classmethod
    def from_dict(cls, d: Any, where: str = "metadata") -> "ModelMetadata":
        d = _mapping(d, where)
        version = parse_version(d.get("format_version", 1), where)
        pre = check_preprocessing(d, where)
        sw = d.get("sw")
        precision = d.get("precision")
        if precision is not None and precision not in PRECISIONS:
            raise _fail(where, "precision", f"one of {', '.join(PRECISIONS)}", precision)
        layout = _str(d, "layout", where, "NCHW", ("NCHW",))
        known = {f.name for f in dataclasses.fields(cls)}
        return cls(architecture=_str(d, "architecture", where), layout=layout,
                   input_name=_str(d, "input_name", where, "input"), output_name=_str(d, "output_name", where, "logits"),
                   options=_dict(d, "options", where, {}),
                   sw=None if sw is None else SWSettings.from_dict(sw, f"{where}.sw"),
                   source_checkpoint=_dict(d, "source_checkpoint", where, {}), toolchain=_dict(d, "toolchain", where, {}),
                   profile=_str(d, "profile", where, ""), precision=precision,
                   operating_point=d.get("operating_point") if isinstance(d.get("operating_point"), dict) else None,
                   extra={k: v for k, v in d.items() if k not in known}, format_version=version, **pre)

    def to_dict(self) -> Dict[str, Any]:
        out = {"format_version": version_text(self.format_version), "architecture": self.architecture,
               "options": self.options, "layout": self.layout, "input_name": self.input_name,
               "output_name": self.output_name, "input_size": list(self.input_size), "mean": list(self.mean),
               "std": list(self.std), "colour_order": self.colour_order, "resize": self.resize,
               "classes": list(self.classes), "output": self.output, "cable_channel": self.cable_channel,
               "threshold": self.threshold, "sw": None if self.sw is None else self.sw.to_dict(),
               "source_checkpoint": self.source_checkpoint, "toolchain": self.toolchain, "profile": self.profile}
        if self.precision is not None:
            out["precision"] = self.precision
        if self.operating_point is not None:
            out["operating_point"] = self.operating_point
        out.update(self.extra)
        return out

    def for_artifact(self, precision: str, **extra: Any) -> "ModelMetadata":
        return dataclasses.replace(self, precision=precision, extra={**self.extra, **extra})

    @property
    def sw_settings(self) -> SWSettings:
        """The recommended setting, or the paper's when the model carries none."""
        return self.sw if self.sw is not None else PAPER_SW


@dataclasses.dataclass(frozen=True)
class ParityResult:
    """One parity check: an artifact on one backend, in the precision it really computed in, with its measures
    (logits_max_abs, mask_agreement, mask_iou, cable_iou, cable_iou_drop, preprocess_max_abs, ...)."""

    passed: bool
    backend: str = "onnxruntime"
    inference_precision: str = ""
    measures: Dict[str, float] = dataclasses.field(default_factory=dict)
    extra: Dict[str, Any] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Any, where: str) -> "ParityResult":
        d = _mapping(d, where)
        passed = _get(d, "passed", where)
        if not isinstance(passed, bool):
            raise _fail(where, "passed", "true or false", passed)
        known = {"passed", "backend", "inference_precision"}
        measures = {k: float(v) for k, v in d.items() if k not in known and isinstance(v, (int, float))
                    and not isinstance(v, bool)}
        return cls(passed=passed, backend=_str(d, "backend", where, "onnxruntime"),
                   inference_precision=_str(d, "inference_precision", where, ""), measures=measures,
                   extra={k: v for k, v in d.items() if k not in known and k not in measures})

    def to_dict(self) -> Dict[str, Any]:
        out: Dict[str, Any] = {"passed": self.passed, "backend": self.backend}
        if self.inference_precision:
            out["inference_precision"] = self.inference_precision
        out.update(self.measures)
        out.update(self.extra)
        return out


@dataclasses.dataclass(frozen=True)
class BackendParity:
    """An artifact's checks on one more backend (OpenVINO: one per inference precision it can compute in)."""

    passed: bool
    results: Tuple[ParityResult, ...] = ()

    @classmethod
    def from_dict(cls, d: Any, where: str) -> "BackendParity":
        d = _mapping(d, where)
        passed = _get(d, "passed", where)
        rows = _get(d, "results", where, [])
        if not isinstance(passed, bool) or not isinstance(rows, list):
            raise _fail(where, "passed/results", "a verdict and a list of results", d)
        return cls(passed, tuple(ParityResult.from_dict(r, f"{where}.results[{i}]") for i, r in enumerate(rows)))

    def to_dict(self) -> Dict[str, Any]:
        return {"passed": self.passed, "results": [r.to_dict() for r in self.results]}


@dataclasses.dataclass(frozen=True)
class ArtifactParity:
    """What an artifact's manifest entry records of its parity: the reference backend's check (its fields at the
    top level of the entry's ``parity``) and each other backend's checks (``parity.backends`` on disk)."""

    result: Optional[ParityResult] = None  # None: not checked
    other_backends: Dict[str, BackendParity] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Any, where: str) -> "ArtifactParity":
        d = dict(_mapping(d, where))
        others = d.pop("backends", {})
        if not isinstance(others, dict):
            raise _fail(where, "backends", "an object of backend name -> checks", others)
        return cls(result=ParityResult.from_dict(d, where) if d else None,
                   other_backends={k: BackendParity.from_dict(v, f"{where}.backends.{k}") for k, v in others.items()})

    def to_dict(self) -> Dict[str, Any]:
        out = self.result.to_dict() if self.result is not None else {}
        if self.other_backends:
            out["backends"] = {k: v.to_dict() for k, v in self.other_backends.items()}
        return out

    def __bool__(self) -> bool:
        return self.result is not None or bool(self.other_backends)

    @property
    def passed(self) -> bool:
        return self.result is not None and self.result.passed

    def failed_inference_precisions(self, backend: str) -> FrozenSet[str]:
        """The precisions ``backend`` computed this artifact in and failed parity with (never to be used)."""
        record = self.other_backends.get(backend)
        return frozenset(r.inference_precision for r in (record.results if record else ()) if not r.passed)


@dataclasses.dataclass(frozen=True)
class BundleParity:
    """The bundle's parity verdict: frames, their source, the tolerances applied, failures, the report, and the
    backends checked (``backends`` on disk: names, where an artifact's ``backends`` holds checks)."""

    passed: bool = False
    frames: int = 0
    source: str = ""
    tolerances: Dict[str, Dict[str, float]] = dataclasses.field(default_factory=dict)
    failures: Tuple[str, ...] = ()
    report: str = ""
    backends_checked: Tuple[str, ...] = ()
    extra: Dict[str, Any] = dataclasses.field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: Any, where: str) -> "BundleParity":
        d = _mapping(d, where)
        if not d:
            return cls()
        tol = _dict(d, "tolerances", where, {})
        if not all(isinstance(v, dict) and all(isinstance(x, (int, float)) and not isinstance(x, bool)
                                               for x in v.values()) for v in tol.values()):
            raise _fail(where, "tolerances", "precision -> {measure: number}", tol)
        failures, backends = _get(d, "failures", where, []), _get(d, "backends", where, [])
        if not isinstance(failures, list) or not isinstance(backends, list):
            raise _fail(where, "failures/backends", "lists", d)
        passed = _get(d, "passed", where, False)
        if not isinstance(passed, bool):
            raise _fail(where, "passed", "true or false", passed)
        known = {"passed", "frames", "source", "tolerances", "failures", "report", "backends"}
        return cls(passed=passed, frames=_int(d, "frames", where, 0, low=0), source=_str(d, "source", where, ""),
                   tolerances={k: {m: float(x) for m, x in v.items()} for k, v in tol.items()},
                   failures=tuple(str(f) for f in failures), report=_str(d, "report", where, ""),
                   backends_checked=tuple(str(b) for b in backends),
                   extra={k: v for k, v in d.items() if k not in known})

    def to_dict(self) -> Dict[str, Any]:
        return {"passed": self.passed, "frames": self.frames, "source": self.source, "tolerances": self.tolerances,
                "failures": list(self.failures), "report": self.report, "backends": list(self.backends_checked),
                **self.extra}


@dataclasses.dataclass(frozen=True)
class FileEntry:
    sha256: str
    size: int

    @classmethod
    def from_dict(cls, d: Any, where: str) -> "FileEntry":
        d = _mapping(d, where)
        digest = _str(d, "sha256", where)
        if not re.fullmatch(r"[0-9a-f]{64}", digest):
            raise _fail(where, "sha256", "64 lowercase hex digits", digest)
        return cls(sha256=digest, size=_int(d, "size", where, low=0))


@dataclasses.dataclass(frozen=True)
class ArtifactEntry:
    file: str
    format: str
    precision: str
    parity: ArtifactParity = dataclasses.field(default_factory=ArtifactParity)
    external_data: Tuple[str, ...] = ()  # files the ONNX graph loads its weights from, each hash-checked
    details: Dict[str, Any] = dataclasses.field(default_factory=dict)  # opset, nodes, quantisation, ...

    @classmethod
    def from_dict(cls, d: Any, where: str) -> "ArtifactEntry":
        d = _mapping(d, where)
        ext = _get(d, "external_data", where, [])
        if not isinstance(ext, list):
            raise _fail(where, "external_data", "a list of file names", ext)
        core = {"file", "format", "precision", "parity", "external_data"}
        return cls(file=safe_name(_get(d, "file", where), f"{where}.file"),
                   format=_str(d, "format", where, choices=FORMATS),
                   precision=_str(d, "precision", where, choices=PRECISIONS),
                   parity=ArtifactParity.from_dict(_dict(d, "parity", where, {}), f"{where}.parity"),
                   external_data=tuple(safe_name(n, f"{where}.external_data") for n in ext),
                   details={k: v for k, v in d.items() if k not in core})

    def to_dict(self) -> Dict[str, Any]:
        out = {"file": self.file, "format": self.format, "precision": self.precision, **self.details}
        if self.external_data:
            out["external_data"] = list(self.external_data)
        if self.parity:
            out["parity"] = self.parity.to_dict()
        return out

    @property
    def label(self) -> str:
        return f"{self.format}/{self.precision}"


def check_one_file_one_artifact(artifacts: Sequence[ArtifactEntry], where: str) -> None:
    """Each file is one artifact and each (format, precision) one file: the same bytes listed twice under two
    labels (fp32 as int8, say) would be described, chosen and verified as something they are not."""
    by_file: Dict[str, List[str]] = {}
    by_label: Dict[str, List[str]] = {}
    for a in artifacts:
        by_file.setdefault(a.file, []).append(a.label)
        by_label.setdefault(a.label, []).append(a.file)
        if len(set(a.external_data)) != len(a.external_data):
            raise BundleFormatError(f"{where}: artifact {a.file} lists an external-data file twice; re-export the bundle")
    for name, labels in by_file.items():
        if len(labels) > 1:
            raise BundleFormatError(f"{where}: lists {name} as {len(labels)} artifacts ({', '.join(labels)}); one file "
                                    "is one artifact: re-export the bundle")
    for label, names in by_label.items():
        if len(names) > 1:
            raise BundleFormatError(f"{where}: two {label} artifacts ({', '.join(names)}); which one runs would be "
                                    "arbitrary: re-export the bundle")
    for a in artifacts:
        shared = [n for n in a.external_data if n in by_file]
        if shared:
            raise BundleFormatError(f"{where}: artifact {a.file} loads weights from {shared[0]}, which is also an "
                                    "artifact; re-export the bundle")


def _check_same(where: str, name: str, in_manifest: Any, in_metadata: Any) -> None:
    """The manifest and the model metadata both record the profile and the source checkpoint (the metadata
    travels into the model file's own metadata): two records of one fact must agree, or the bundle was edited."""
    if in_manifest and in_metadata and in_manifest != in_metadata:
        raise BundleFormatError(f"{where}: {name} is {in_manifest!r} in the manifest but {in_metadata!r} in its "
                                "metadata; re-export the bundle")


@dataclasses.dataclass(frozen=True)
class Manifest:
    metadata: ModelMetadata
    artifacts: Tuple[ArtifactEntry, ...]
    files: Dict[str, FileEntry]
    reference: str
    profile: str
    parity: BundleParity = dataclasses.field(default_factory=BundleParity)
    source_checkpoint: Dict[str, Any] = dataclasses.field(default_factory=dict)
    graph_cost: Tuple[Dict[str, Any], ...] = ()  # per-node FLOPs and bytes of model.onnx (the estimator's input)
    complexity: Dict[str, Any] = dataclasses.field(default_factory=dict)
    int8_activations: Optional[str] = None
    format_version: Tuple[int, int] = FORMAT_VERSION
    extra: Dict[str, Any] = dataclasses.field(default_factory=dict)  # created, command, versions, timings, ...

    @classmethod
    def from_dict(cls, d: Any, where: str = "manifest.json") -> "Manifest":
        d = _mapping(d, where)
        fmt = d.get("format")
        if fmt != FORMAT:
            raise BundleFormatError(f"{where}: `format` is {fmt!r}, not {FORMAT!r}: not an ascsw bundle manifest")
        version = parse_version(_get(d, "format_version", where), where)
        files_raw = _dict(d, "files", where)
        if len(files_raw) > MAX_BUNDLE_FILES:  # before any entry is checked or any file looked for
            raise BundleFormatError(f"{where}: lists {len(files_raw)} files, more than the {MAX_BUNDLE_FILES} a bundle may "
                                    "hold (ascsw-export writes about 10); the manifest is damaged: re-export the bundle")
        files = {safe_name(name, f"{where}: files"): FileEntry.from_dict(e, f"{where}: files[{name!r}]")
                 for name, e in files_raw.items()}
        arts = _get(d, "artifacts", where)
        if not isinstance(arts, list):
            raise _fail(where, "artifacts", "a list", arts)
        artifacts = tuple(ArtifactEntry.from_dict(a, f"{where}: artifacts[{i}]") for i, a in enumerate(arts))
        check_one_file_one_artifact(artifacts, where)
        for a in artifacts:
            for name in (a.file,) + a.external_data:
                if name not in files:
                    raise BundleFormatError(f"{where}: artifact {a.file} uses {name}, which is not listed in `files`"
                                            " (no hash to check it by); re-export the bundle")
        reference = safe_name(_get(d, "reference", where), f"{where}: reference")
        cost = _get(d, "graph_cost", where, [])
        if not isinstance(cost, list) or not all(isinstance(c, dict) and finite(c.get("flops")) and
                                                 finite(c.get("bytes")) for c in cost):
            raise _fail(where, "graph_cost", "a list of nodes with numeric flops and bytes", str(cost)[:60])
        known = {f.name for f in dataclasses.fields(cls)} | {"format"}
        metadata = ModelMetadata.from_dict(_get(d, "metadata", where), f"{where}: metadata")
        profile, source = _str(d, "profile", where, ""), _dict(d, "source_checkpoint", where, {})
        _check_same(where, "profile", profile, metadata.profile)
        _check_same(where, "source_checkpoint.sha256", source.get("sha256"), metadata.source_checkpoint.get("sha256"))
        return cls(metadata=metadata, artifacts=artifacts, files=files, reference=reference, profile=profile,
                   parity=BundleParity.from_dict(_dict(d, "parity", where, {}), f"{where}: parity"),
                   source_checkpoint=source,
                   graph_cost=tuple(cost), complexity=_dict(d, "complexity", where, {}),
                   int8_activations=d.get("int8_activations"), format_version=version,
                   extra={k: v for k, v in d.items() if k not in known})

    def to_dict(self) -> Dict[str, Any]:
        out = {"format": FORMAT, "format_version": version_text(self.format_version), "profile": self.profile,
               "int8_activations": self.int8_activations, "source_checkpoint": self.source_checkpoint,
               "metadata": self.metadata.to_dict(), "artifacts": [a.to_dict() for a in self.artifacts],
               "parity": self.parity.to_dict(), "complexity": self.complexity, "reference": self.reference,
               "graph_cost": list(self.graph_cost)}
        out.update(self.extra)
        out["files"] = {k: {"sha256": v.sha256, "size": v.size} for k, v in self.files.items()}
        return out

    def artifact(self, fmt: str = "onnx", precision: Optional[str] = None) -> ArtifactEntry:
        for a in self.artifacts:
            if a.format == fmt and (precision is None or a.precision == precision):
                return a
        have = ", ".join(a.label for a in self.artifacts) or "none"
        raise AscswError(f"the bundle has no {fmt} artifact in {precision or 'any precision'}; it has: {have}")

    def precisions(self, fmt: str = "onnx") -> List[str]:
        return [a.precision for a in self.artifacts if a.format == fmt]
