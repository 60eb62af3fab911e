"""Export options, validated against the profile before any work starts."""
from __future__ import annotations

import dataclasses
from typing import List, Optional, Tuple

from ascsw.errors import AscswError
from ascsw.profiles.profile import Profile
from ascsw.runtime.contract import ENCODER_STRIDE, FORMATS, PRECISIONS, RESIZE_POLICIES

CALIB_METHODS = ("minmax", "entropy", "percentile")
MIN_DYNAMO_OPSET = 18  # torch's new exporter starts here; below it the TorchScript-based exporter is used
MIN_OPSET = 11


@dataclasses.dataclass
class ExportOptions:
    checkpoint: Optional[str] = None
    out: str = ""
    profile: str = "host"
    formats: Optional[List[str]] = None  # None: the profile's formats
    precisions: Optional[List[str]] = None  # None: the profile's precisions
    opset: Optional[int] = None  # None: the profile's highest, capped at 18 for the new exporter
    input_size: Optional[Tuple[int, int]] = None
    resize: Optional[str] = None  # None: the checkpoint's (stretch)
    dynamic_batch: bool = False
    calib: Optional[str] = None
    calib_method: str = "minmax"
    calib_frames: int = 64
    keep_fp32: List[str] = dataclasses.field(default_factory=list)
    parity_data: Optional[str] = None
    parity_frames: int = 16
    auto_fallback: bool = True
    int8_report: bool = False  # per-node int8 sensitivity in parity/ (always written when int8 misses its tolerance)
    archive: bool = False
    force: bool = False
    command: str = ""
    quiet: bool = False
    tolerance_overrides: Optional[dict] = None

    # filled in by resolve()
    exporter: str = "dynamo"
    int8_activations: str = "uint8"


def _split(values: Optional[List[str]]) -> Optional[List[str]]:
    if values is None:
        return None
    out: List[str] = []
    for v in values:
        out += [p.strip() for p in v.split(",") if p.strip()]
    return out


def resolve(opts: ExportOptions, profile: Profile) -> ExportOptions:
    """Fill defaults from the profile and refuse impossible combinations, naming the valid choices."""
    sw = profile.software
    name = profile.name
    formats = _split(opts.formats) or list(sw.formats)
    bad = [f for f in formats if f not in FORMATS]
    if bad:
        raise AscswError(f"--formats {','.join(bad)} is not a format; valid: {', '.join(FORMATS)}")
    not_here = [f for f in formats if f not in sw.formats]
    if not_here:
        raise AscswError(f"--formats {','.join(not_here)}: profile {name} takes {', '.join(sw.formats)}")
    precisions = _split(opts.precisions) or list(sw.precisions)
    bad = [p for p in precisions if p not in PRECISIONS]
    if bad:
        raise AscswError(f"--precision {','.join(bad)} is not a precision; valid: {', '.join(PRECISIONS)}")
    for p in precisions:
        if p not in sw.precisions:
            reason = sw.refused_precisions.get(p, f"profile {name} supports {', '.join(sw.precisions)}")
            raise AscswError(f"--precision {p} is refused for profile {name}: {reason}")
    if "fp32" not in precisions:
        precisions.insert(0, "fp32")  # the fp32 graph is the base every other precision is made from
    max_opset = sw.max_onnx_opset
    if opts.opset is None:
        opset = max_opset if sw.onnx_exporter == "torchscript" else min(max_opset, MIN_DYNAMO_OPSET)
    else:
        opset = int(opts.opset)
        if opset > max_opset:
            raise AscswError(f"--opset {opset} is above what profile {name} can parse (TensorRT "
                             f"{sw.extra.get('tensorrt', '?')}: opset <= {max_opset}); use --opset {max_opset} or lower")
        if opset < MIN_OPSET:
            raise AscswError(f"--opset {opset} is too old; use {MIN_OPSET}..{max_opset}")
    opts.exporter = "dynamo" if opset >= MIN_DYNAMO_OPSET and sw.onnx_exporter == "dynamo" else "torchscript"
    if opts.calib_method not in CALIB_METHODS:
        raise AscswError(f"--calib-method {opts.calib_method} is not one of {', '.join(CALIB_METHODS)}")
    if opts.calib_frames < 1:
        raise AscswError("--calib-frames must be at least 1")
    int8_only = [o for o, given in (("--calib", opts.calib), ("--keep-fp32", opts.keep_fp32),
                                    ("--calib-method", opts.calib_method != "minmax")) if given]
    if int8_only and "int8" not in precisions:  # they would be ignored without a word
        raise AscswError(f"{int8_only[0]} is read only when int8 is exported, and profile {name} with these "
                         "precisions exports none: add int8 to --precision, or drop it")
    if opts.parity_frames < 16:
        raise AscswError("--parity-frames must be at least 16: fewer frames say too little about masks")
    if opts.input_size is not None and (opts.input_size[0] % ENCODER_STRIDE or opts.input_size[1] % ENCODER_STRIDE):
        raise AscswError(f"--input-size {opts.input_size[0]}x{opts.input_size[1]}: both sides must be multiples "
                         f"of {ENCODER_STRIDE} (the encoder's output stride)")
    if opts.resize is not None and opts.resize not in RESIZE_POLICIES:
        raise AscswError(f"--resize {opts.resize} is not one of {', '.join(RESIZE_POLICIES)}")
    if "onnx" not in formats and len(precisions) > 1:
        raise AscswError("fp16 and int8 artifacts are ONNX graphs: add onnx to --formats")
    opts.formats, opts.precisions, opts.opset = formats, precisions, opset
    opts.int8_activations = sw.int8_activations
    return opts
