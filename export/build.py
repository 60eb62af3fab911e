"""The export job as stages: plan -> fold -> artifacts -> parity -> bundle files -> manifest, written atomically.

Each stage is a function that returns what it made, so each can be run and tested alone. :func:`plan_export`
validates every option (profile, formats, precisions, opset, sources, output path) and loads the checkpoint
and the frames before the first artifact is made, so a mistake costs seconds and leaves nothing behind.
Parity is the one stage ``--verify`` shares (:func:`ascsw.export.parity.check`).
"""
from __future__ import annotations

import dataclasses
import datetime
import json
import platform
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError
from ascsw.export.options import ExportOptions, resolve
from ascsw.profiles.profile import Profile
from ascsw.runtime.bundle import MANIFEST
from ascsw.runtime.contract import (
    ArtifactEntry,
    ArtifactParity,
    BundleParity,
    FileEntry,
    Manifest,
    ModelMetadata,
    version_text,
)

ARTIFACT_FILES = {
    ("onnx", "fp32"): "model.onnx", ("onnx", "fp16"): "model.fp16.onnx", ("onnx", "int8"): "model.int8.onnx",
    ("torchscript", "fp32"): "model.ts", ("torch_export", "fp32"): "model.pt2",
}
REFERENCE_FILE = "parity/reference.npz"


def versions() -> Dict[str, str]:
    import onnx
    import onnxruntime
    import onnxslim
    import torch

    import ascsw

    return {"ascsw": ascsw.__version__, "torch": torch.__version__, "onnx": onnx.__version__,
            "onnxruntime": onnxruntime.__version__, "onnxslim": onnxslim.__version__,
            "numpy": np.__version__, "python": platform.python_version()}


def checkpoint_path(spec: Optional[str]) -> Path:
    """The file a checkpoint option names: a path, else a bundled checkpoint's name (none: the bundled ascnet)."""
    from ascsw import checkpoint

    name = spec or "ascnet"
    return Path(name) if Path(name).exists() else checkpoint.bundled(name) if name in checkpoint.list_bundled() \
        else Path(name)


def load_source(spec: Optional[str]):
    from ascsw import checkpoint
    from ascsw.fsutil import sha256_file

    path = checkpoint_path(spec)
    model = checkpoint.load(path)
    return model, {"path": str(path), "name": path.stem if spec is None or not Path(spec).exists() else str(spec),
                   "bundled": spec is None or not Path(spec).exists(), "sha256": sha256_file(path)}


def _say(quiet: bool) -> Callable[[str], None]:
    return (lambda msg: None) if quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))


@dataclasses.dataclass
class ExportPlan:
    """Everything the stages need, checked: options, profile, model, metadata, frames."""

    opts: ExportOptions
    profile: Profile
    model: Any
    source: Dict[str, Any]
    metadata: ModelMetadata
    tolerances: Dict[str, Dict[str, float]]
    parity_frames: Any  # parity.ParityFrames
    calibration: Optional[Tuple[List[np.ndarray], str]]
    complexity: Dict[str, Any]
    say: Callable[[str], None]
    timings: Dict[str, float] = dataclasses.field(default_factory=dict)
    scratch: Optional[Path] = None  # outside the bundle: what the stages keep for each other (int8's ranges)
    started: float = dataclasses.field(default_factory=time.perf_counter)

    @property
    def input_size(self) -> Tuple[int, int]:
        return self.metadata.input_size


@dataclasses.dataclass
class Made:
    """An artifact written into the staging folder, with what later stages need from it."""

    entry: ArtifactEntry
    path: Path
    proto: Any = None  # the onnx.ModelProto, for the fp32 graph
    cost: Optional[List[Dict[str, Any]]] = None  # per-node FLOPs and bytes, for the fp32 graph


def plan_export(opts: ExportOptions) -> ExportPlan:
    from ascsw.export import parity, reference, sources
    from ascsw.fsutil import check_writable
    from ascsw.models.complexity import summarize
    from ascsw.profiles import load_profile

    say = _say(opts.quiet)
    profile = load_profile(opts.profile)
    opts = resolve(opts, profile)
    if not opts.out:
        raise AscswError("-o/--out DIR is required: the bundle folder to write")
    source_file = checkpoint_path(opts.checkpoint)  # a bundled one too: -o onto its folder would delete the package's
    inputs = [source_file if source_file.exists() else None,
              opts.calib if opts.calib not in (None, "synthetic") else None,
              opts.parity_data if opts.parity_data not in (None, "synthetic") else None]
    check_writable(opts.out, opts.force, inputs=inputs)
    if opts.archive:
        check_writable(opts.out.rstrip("/") + ".tar.gz", opts.force, inputs=inputs)
    tol = parity.tolerances(opts.tolerance_overrides)
    model, source = load_source(opts.checkpoint)  # a bad checkpoint fails here, before any artifact
    config = model.config
    point = None if opts.input_size else operating_point_for(source, profile)
    sw = config.sw
    if opts.input_size:
        config.input_size = tuple(opts.input_size)
    elif point is not None:
        config.input_size, config.resize, sw = tuple(point["input_size"]), point["resize"], point["sw"]
        say(f"input size {config.input_size[0]}x{config.input_size[1]} ({config.resize}), SW {sw}: the operating "
            f"point chosen for profile {profile.name} by `{point['provenance'].get('command', 'ascsw-frontier')}`")
    if opts.resize:
        config.resize = opts.resize
    metadata = ModelMetadata.from_dict({
        **reference.config_metadata(config), "sw": sw, "format_version": version_text(), "architecture": config.architecture, "options": config.options,
        "input_name": "input", "output_name": "logits", "layout": "NCHW",
        "source_checkpoint": {"name": source["name"], "sha256": source["sha256"]},
        "toolchain": versions(), "profile": profile.name,
        "operating_point": point["provenance"] if point is not None else None,
    }, f"checkpoint {source['path']}")
    config.input_size, config.sw = metadata.input_size, None if metadata.sw is None else metadata.sw.to_dict()
    # sources are read up front too: an empty or unreadable folder must not cost an export
    p_rgb, p_gt, p_desc = sources.load_frames(opts.parity_data, opts.parity_frames, sources.PARITY_SEED,
                                              "--parity-data", need=16)
    calib = None
    if "int8" in opts.precisions:
        c_rgb, _, c_desc = sources.load_frames(opts.calib, opts.calib_frames, sources.CALIB_SEED, "--calib")
        calib = (c_rgb, c_desc)
    cx = summarize(model, metadata.input_size)
    return ExportPlan(opts=opts, profile=profile, model=model, source=source, metadata=metadata, tolerances=tol,
                      parity_frames=parity.ParityFrames(p_rgb, p_gt, p_desc), calibration=calib,
                      complexity={k: cx[k] for k in ("params_used", "params_paper", "macs", "flops", "input_size")},
                      say=say)


def operating_point_for(source: Dict[str, Any], profile: Profile) -> Optional[Dict[str, Any]]:
    """The input size, resize policy and SW that ascsw-frontier chose (and recorded) for this checkpoint on this
    profile, if any; ``--input-size`` overrides it."""
    from ascsw.checkpoint import operating_points

    return operating_points(source["path"]).get(profile.name)


def fold(plan: ExportPlan):
    """The model with BatchNorm folded into its convs, checked against the original on real frames."""
    import torch

    from ascsw.export import reference
    from ascsw.export.fuse import check_folding, count_batchnorm, fold_batchnorm

    t = time.perf_counter()
    fused = fold_batchnorm(plan.model)
    probe = np.stack([reference.reference_preprocess(f, plan.model.config)[0] for f in plan.parity_frames.rgb[:2]])
    err = check_folding(plan.model, fused, torch.from_numpy(probe))
    if err > 1e-3:
        raise RuntimeError(f"BatchNorm folding changed the logits by {err}")  # a bug, not a user error
    plan.timings["fold_batchnorm"] = time.perf_counter() - t
    plan.say(f"folded {count_batchnorm(plan.model)} BatchNorms into convs (max logit change {err:.2e})")
    return fused


def _save_onnx(proto, path: Path, meta: ModelMetadata) -> None:
    import onnx

    from ascsw.export import onnx_export

    onnx_export.embed_metadata(proto, meta.to_dict())
    onnx_export.portable_ir(proto)
    onnx.save(proto, str(path))
    onnx_export.check_model(str(path))


def export_fp32_onnx(plan: ExportPlan, fused, tmp: Path) -> Made:
    from ascsw.export import graph_cost, onnx_export

    t = time.perf_counter()
    raw = onnx_export.export_onnx(fused, plan.input_size, plan.opts.opset, plan.opts.exporter, plan.opts.dynamic_batch)
    nodes_raw = len(raw.graph.node)
    pools = onnx_export.reduce_mean_to_global_pool(raw)
    slim = onnx_export.simplify(raw)
    path = tmp / ARTIFACT_FILES[("onnx", "fp32")]
    _save_onnx(slim, path, plan.metadata.for_artifact("fp32"))
    plan.timings["onnx_fp32"] = time.perf_counter() - t
    cost = graph_cost.node_costs(slim)
    entry = ArtifactEntry(file=path.name, format="onnx", precision="fp32", details={
        "opset": onnx_export.opset_of(slim), "ir_version": slim.ir_version, "exporter": plan.opts.exporter,
        **onnx_export.input_output_spec(slim),
        "nodes": {"exported": nodes_raw, "simplified": len(slim.graph.node), "ops": onnx_export.op_counts(slim),
                  "pools_rewritten": pools},
        "macs": sum(c["macs"] for c in cost)})
    plan.say(f"model.onnx: opset {plan.opts.opset} ({plan.opts.exporter} exporter), {nodes_raw} -> "
             f"{len(slim.graph.node)} nodes, {plan.timings['onnx_fp32']:.1f} s")
    return Made(entry, path, slim, cost)


def export_fp16_onnx(plan: ExportPlan, fp32: Made, tmp: Path) -> Made:
    from ascsw.export import onnx_export
    from ascsw.export.fp16 import to_fp16

    t = time.perf_counter()
    half = to_fp16(fp32.proto)
    path = tmp / ARTIFACT_FILES[("onnx", "fp16")]
    _save_onnx(half, path, plan.metadata.for_artifact("fp16"))
    plan.timings["onnx_fp16"] = time.perf_counter() - t
    return Made(ArtifactEntry(file=path.name, format="onnx", precision="fp16", details={
        "opset": onnx_export.opset_of(half), **onnx_export.input_output_spec(half),
        "nodes": {"simplified": len(half.graph.node), "ops": onnx_export.op_counts(half)}, "io_types": "fp32"}), path)


def export_int8_onnx(plan: ExportPlan, fp32: Made, tmp: Path, keep_fp32: List[str]) -> Made:
    import onnx

    from ascsw.export import onnx_export, quantize, reference
    from ascsw.progress import progress_bar

    t = time.perf_counter()
    c_rgb, c_desc = plan.calibration
    x_cal = [reference.reference_preprocess(f, plan.model.config) for f in c_rgb]
    path = tmp / ARTIFACT_FILES[("onnx", "int8")]
    # a fallback's retry quantises with the first try's ranges: the same graph as calibrating again, minutes sooner
    ranges = plan.scratch / "int8_ranges.json" if plan.scratch is not None else None
    reused = ranges is not None and ranges.is_file()
    if reused:
        plan.say("int8: the calibrated ranges of the first try, reused")
    with progress_bar(len(x_cal), f"calibrate int8 ({plan.opts.calib_method})",
                      disable=plan.opts.quiet or reused) as bar:
        qinfo = quantize.quantize_int8(fp32.path, path, x_cal, plan.metadata.input_name, plan.opts.calib_method,
                                       plan.opts.int8_activations, keep_fp32, tick=bar.update, ranges=ranges)
    qmodel = onnx.load(str(path))
    _save_onnx(qmodel, path, plan.metadata.for_artifact("int8", int8=qinfo))
    structure = quantize.int8_structure(path)
    took = time.perf_counter() - t
    key = "onnx_int8_retries" if "onnx_int8" in plan.timings else "onnx_int8"  # a fallback's retries on their own
    plan.timings[key] = plan.timings.get(key, 0.0) + took
    plan.say(f"model.int8.onnx: {structure['int8_convs']} int8 convs, {structure['fp32_convs']} fp32 convs, "
             f"{structure['inner_quantize']}/{structure['inner_dequantize']} inner Q/DQ left, {took:.1f} s")
    return Made(ArtifactEntry(file=path.name, format="onnx", precision="int8", details={
        "opset": onnx_export.opset_of(qmodel), **onnx_export.input_output_spec(qmodel),
        "nodes": {"quantized": len(qmodel.graph.node), "ops": onnx_export.op_counts(qmodel)},
        "quantization": {**qinfo, "calibration": {"source": c_desc, "frames": len(x_cal)}},
        "cpu_structure": structure}), path)


def export_torch_artifacts(plan: ExportPlan, fused, tmp: Path) -> List[Made]:
    from ascsw.export import torch_artifacts

    meta = plan.metadata.for_artifact("fp32").to_dict()
    made = []
    for fmt, save in (("torchscript", torch_artifacts.save_torchscript), ("torch_export", torch_artifacts.save_torch_export)):
        if fmt in plan.opts.formats:
            t = time.perf_counter()
            path = tmp / ARTIFACT_FILES[(fmt, "fp32")]
            info = save(fused, path, plan.input_size, meta)
            plan.timings[fmt] = time.perf_counter() - t
            made.append(Made(ArtifactEntry(file=path.name, format=fmt, precision="fp32", details=info), path))
    return made


def reference_outputs(plan: ExportPlan):
    """The unfused eager model's logits on the parity frames (the reference every artifact is held to)."""
    from ascsw.export import parity, reference

    x_ref = reference.preprocess_all(plan.parity_frames.rgb, plan.model.config)
    return parity.Reference(x_ref, reference.reference_logits(plan.model, x_ref), plan.metadata)


def make_artifacts(plan: ExportPlan, fused, tmp: Path) -> List[Made]:
    made: List[Made] = []
    if "onnx" in plan.opts.formats:
        fp32 = export_fp32_onnx(plan, fused, tmp)
        made.append(fp32)
        if "fp16" in plan.opts.precisions:
            made.append(export_fp16_onnx(plan, fp32, tmp))
        if "int8" in plan.opts.precisions:
            made.append(export_int8_onnx(plan, fp32, tmp, list(plan.opts.keep_fp32)))
    return made + export_torch_artifacts(plan, fused, tmp)


def int8_fallback(plan: ExportPlan, made: List[Made], results: List[Dict[str, Any]], ref, tmp: Path,
                  ranked: Optional[List[str]] = None):
    """Accuracy-aware fallback (NNCF's max_drop in spirit): when int8 misses its tolerance, keep nodes in fp32,
    one more each try, until it holds: the most sensitive ones first when the int8 report ranked them, else the
    decoder's last convs. Returns (made, results, suggestion or None)."""
    from ascsw.export import parity
    from ascsw.export.runners import StagedFiles

    i = next((k for k, m in enumerate(made) if m.entry.precision == "int8"), None)
    if i is None or results[i]["passed"]:
        return made, results, None
    fp32 = next(m for m in made if m.entry.format == "onnx" and m.entry.precision == "fp32")
    candidates = list(ranked[:4]) if ranked else suggest_keep_fp32(fp32.path, count=4)[::-1]
    if plan.opts.auto_fallback and not plan.opts.keep_fp32:
        fallback: Dict[str, Any] = {}
        convs = {n.name for n in fp32.proto.graph.node if n.op_type == "Conv"} if fp32.proto is not None else set()
        int8_convs = [made[i].entry.details["cpu_structure"]["int8_convs"]]
        for k in range(1, len(candidates) + 1):
            keep = candidates[:k]
            plan.say(f"int8 outside tolerance; retrying with {', '.join(keep)} in fp32")
            made[i] = export_int8_onnx(plan, fp32, tmp, keep)
            int8_convs.append(made[i].entry.details["cpu_structure"]["int8_convs"])
            if keep[-1] in convs and int8_convs[-1] == int8_convs[-2]:
                # onnxruntime's CPU optimiser quantises again the fp32 weights of a conv between quantised tensors
                # (with its own scales: the results still differ a little from the last try's, so parity runs)
                plan.say(f"  {keep[-1]} still runs in int8 on onnxruntime's CPU, which re-quantises a conv between "
                         "quantised tensors: this try changed no conv's precision there")
            results[i] = parity.check([made[i].entry], StagedFiles(tmp), plan.parity_frames, ref,
                                      plan.tolerances)[0]
            fallback = {"kept_fp32": keep, "tries": k, "passed": results[i]["passed"],
                        "order": "int8 sensitivity report" if ranked else "the decoder's last convs",
                        "int8_convs_on_cpu": list(int8_convs)}  # before the first try, then after each
            if results[i]["passed"]:
                break
        made[i].entry = dataclasses.replace(made[i].entry, details={**made[i].entry.details, "fallback": fallback})
    return made, results, None if results[i]["passed"] else candidates


def write_parity_files(plan: ExportPlan, tmp: Path, ref, results, advice: Optional[List[str]]) -> None:
    from ascsw.export import parity

    frames = plan.parity_frames
    (tmp / "parity").mkdir(exist_ok=True)
    np.savez_compressed(tmp / REFERENCE_FILE, frames=np.stack(frames.rgb), x=ref.x, logits=ref.logits,
                        gt=np.stack(frames.gt) if frames.gt is not None else np.zeros(0, bool))
    (tmp / "parity" / "parity.json").write_text(json.dumps(
        {"frames": len(frames.rgb), "source": frames.source, "tolerances": plan.tolerances, "results": results,
         "int8_keep_fp32_suggestion": advice}, indent=2))
    (tmp / "parity" / "parity.md").write_text(parity.markdown(results, frames, plan.tolerances)
                                              + (f"\nint8 outside tolerance: try `--keep-fp32 {' '.join(advice)}`\n"
                                                 if advice else ""))


def _brief(result: Dict[str, Any]) -> Dict[str, Any]:
    m = result["measures"]
    return {"passed": result["passed"], "backend": result["backend"], "inference_precision": result["inference_precision"],
            **{k: m[k] for k in ("logits_max_abs", "mask_agreement", "mask_iou", "cable_iou", "cable_iou_drop") if k in m}}


SENSITIVITY_FRAMES = 8


def int8_sensitivity(plan: ExportPlan, made: List[Made], results) -> Optional[Dict[str, Any]]:
    """The per-node int8 sensitivity of the int8 graph as first made (export/int8_report.py), when asked or when
    it missed its tolerance; the fallback then keeps its most sensitive nodes in fp32 first."""
    from ascsw.export import int8_report

    i = next((k for k, m in enumerate(made) if m.entry.precision == "int8"), None)
    if i is None or (results[i]["passed"] and not plan.opts.int8_report):
        return None
    fp32 = next(m for m in made if m.entry.format == "onnx" and m.entry.precision == "fp32")
    t = time.perf_counter()
    report = int8_report.sensitivity(fp32.path, made[i].path, plan.parity_frames.rgb[:SENSITIVITY_FRAMES], plan.metadata)
    plan.timings["int8_sensitivity"] = time.perf_counter() - t
    plan.say(f"int8 sensitivity: most sensitive {', '.join(report['keep_fp32_suggestion'])}")
    return report


def write_int8_report(tmp: Path, report: Optional[Dict[str, Any]]) -> None:
    from ascsw.export import int8_report

    if report is not None:
        (tmp / "parity" / "int8_sensitivity.json").write_text(json.dumps(report, indent=2))
        (tmp / "parity" / "int8_sensitivity.md").write_text(int8_report.markdown(report))


def parity_summary(result: Dict[str, Any], openvino: Optional[List[Dict[str, Any]]] = None) -> Dict[str, Any]:
    """What an artifact's manifest entry records of its parity: the reference backend's verdict and measures, and
    each other backend's runs with the precision each really computed in."""
    from ascsw.export import parity

    out = _brief(result)
    if openvino:
        out["backends"] = {"openvino": {"passed": parity.openvino_verdict(openvino),
                                        "results": [_brief(r) for r in openvino]}}
    return out


def write_manifest(plan: ExportPlan, tmp: Path, made: List[Made], results, advice,
                   backends: Optional[Dict[str, List[Dict[str, Any]]]] = None) -> Manifest:
    from ascsw.export import parity
    from ascsw.fsutil import sha256_file

    backends = backends or {}
    artifacts = [dataclasses.replace(m.entry, parity=ArtifactParity.from_dict(
        parity_summary(r, backends.get(m.entry.file)), m.entry.file)) for m, r in zip(made, results)]
    other_ok = all(parity.openvino_verdict(rows) for rows in backends.values())
    other_failures = [f for rows in backends.values() if not parity.openvino_verdict(rows) for f in parity.failures(rows)]
    cost = next((m.cost for m in made if m.cost is not None), [])
    (tmp / "README.md").write_text(robot_readme(plan.profile, artifacts, plan.metadata))
    files = {str(p.relative_to(tmp).as_posix()): FileEntry(sha256_file(p), p.stat().st_size)
             for p in sorted(tmp.rglob("*")) if p.is_file()}
    plan.timings["total"] = time.perf_counter() - plan.started
    manifest = Manifest(
        metadata=plan.metadata, artifacts=tuple(artifacts), files=files, reference=REFERENCE_FILE,
        profile=plan.profile.name, source_checkpoint=plan.source, graph_cost=tuple(cost),
        complexity=plan.complexity,
        int8_activations=plan.opts.int8_activations if "int8" in plan.opts.precisions else None,
        parity=BundleParity(passed=all(r["passed"] for r in results) and other_ok, frames=len(plan.parity_frames.rgb),
                            source=plan.parity_frames.source, tolerances=plan.tolerances,
                            failures=tuple(parity.failures(results) + other_failures), report="parity/parity.md",
                            backends_checked=("onnxruntime",) + (("openvino",) if backends else ())),
        extra={"created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
               "command": plan.opts.command, "opset": plan.opts.opset, "exporter": plan.opts.exporter,
               "versions": plan.metadata.toolchain, "int8_keep_fp32_suggestion": advice,
               "timings_s": {k: round(v, 3) for k, v in plan.timings.items()},
               "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine()}})
    # the manifest is checked like any reader would check it before it is written
    Manifest.from_dict(json.loads(json.dumps(manifest.to_dict())), "the manifest being written")
    (tmp / MANIFEST).write_text(json.dumps(manifest.to_dict(), indent=2))
    return manifest


def build(opts: ExportOptions) -> Manifest:
    """Run every stage; the bundle appears at ``opts.out`` only when all of them succeeded."""
    import onnxruntime as ort

    from ascsw.export import parity
    from ascsw.export.runners import StagedFiles
    from ascsw.fsutil import atomic_dir

    ort.set_default_logger_severity(3)
    plan = plan_export(opts)
    fused = fold(plan)
    with atomic_dir(plan.opts.out, plan.opts.force) as tmp, tempfile.TemporaryDirectory() as scratch:
        plan.scratch = Path(scratch)
        made = make_artifacts(plan, fused, tmp)
        t = time.perf_counter()
        ref = reference_outputs(plan)
        results = parity.check([m.entry for m in made], StagedFiles(tmp), plan.parity_frames, ref, plan.tolerances)
        sensitivity = int8_sensitivity(plan, made, results)
        ranked = [r["node"] for r in sensitivity["ranked"]] if sensitivity is not None else None
        made, results, advice = int8_fallback(plan, made, results, ref, tmp, ranked)
        backends = parity.check_openvino([m.entry for m in made], StagedFiles(tmp), plan.parity_frames, ref,
                                         plan.tolerances)
        plan.timings["parity"] = time.perf_counter() - t
        write_parity_files(plan, tmp, ref, results + [r for rows in backends.values() for r in rows], advice)
        write_int8_report(tmp, sensitivity)
        manifest = write_manifest(plan, tmp, made, results, advice, backends)
    if plan.opts.archive:
        from ascsw.fsutil import atomic_file

        with atomic_file(plan.opts.out.rstrip("/") + ".tar.gz", force=True) as arch:
            with tarfile.open(arch, "w:gz") as tar:
                tar.add(plan.opts.out, arcname=Path(plan.opts.out).name)
    return manifest


def suggest_keep_fp32(fp32_path: Path, count: int = 3) -> List[str]:
    """The nodes to try in fp32 first: the decoder's last convs, where int8 rounding reaches the mask."""
    import onnx

    convs = [n.name for n in onnx.load(str(fp32_path)).graph.node if n.op_type == "Conv"]
    return convs[-count:]


def robot_readme(profile: Profile, artifacts: List[ArtifactEntry], meta: ModelMetadata) -> str:
    rows = "\n".join(f"- `{a.file}`: {a.format} {a.precision}" for a in artifacts)
    resize = "resized (bilinear, whole frame)" if meta.resize == "stretch" else \
        "letterboxed (aspect kept, bilinear, padded with the mean colour)"
    return f"""# ascsw bundle ({meta.architecture}, profile {profile.name})

{rows}

Input: RGB camera frame, {resize} to {meta.input_size[0]}x{meta.input_size[1]},
{meta.colour_order.upper()} order, (pixel / 255 - mean) / std with mean {list(meta.mean)} and std {list(meta.std)},
NCHW float32. Output `logits` (1, {len(meta.classes)}, H, W): classes {list(meta.classes)}, cable channel
{meta.cable_channel}, cable where softmax probability > {meta.threshold}.

Every file's sha256 is in `manifest.json` (format {".".join(map(str, meta.format_version))}, documented in
`ascsw.runtime.contract`, described in docs/bundle-format.md of the ascsw source); the runtime refuses a file that
does not match. On the robot (no torch needed):

    from ascsw.runtime import Pipeline
    pipe = Pipeline.from_bundle("THIS_FOLDER", expect_sha256="<sha256 of manifest.json>")
    result = pipe.process(rgb, depth)   # result.mask, result.filtered_mask, result.points, result.timings

Check the bundle in CI with `ascsw-export --verify THIS_FOLDER --expect-sha256 <sha256 of manifest.json>`.
Parity figures: `parity/parity.md`.
"""
