"""The export job: checkpoint -> artifacts -> parity -> bundle, written atomically.

Order matters for the user: every option is validated (profile, formats, precisions, opset, sources,
output path) before the first artifact is made, so a mistake costs seconds and leaves nothing behind.
"""
from __future__ import annotations

import datetime
import json
import platform
import tarfile
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np

from ascsw.errors import AscswError
from ascsw.export.options import ExportOptions, resolve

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


def load_source(spec: Optional[str]):
    from ascsw import checkpoint
    from ascsw.fsutil import sha256_file

    name = spec or "ascnet"
    path = Path(name) if Path(name).exists() else checkpoint.bundled(name) if name in checkpoint.list_bundled() \
        else Path(name)
    model = checkpoint.load(path)
    return model, {"path": str(path), "name": path.stem if spec is None or not Path(spec).exists() else str(spec),
                   "bundled": spec is None or not Path(spec).exists(), "sha256": sha256_file(path)}


def _say(quiet: bool) -> Callable[[str], None]:
    import sys

    return (lambda msg: None) if quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))


def build(opts: ExportOptions) -> Dict[str, Any]:
    import onnx
    import onnxruntime as ort
    import torch

    from ascsw.export import graph_cost, onnx_export, parity, quantize, reference, sources
    from ascsw.export.fp16 import to_fp16
    from ascsw.export.fuse import check_folding, count_batchnorm, fold_batchnorm
    from ascsw.export.runners import runner_for
    from ascsw.fsutil import atomic_dir, check_writable, sha256_file
    from ascsw.models.complexity import summarize
    from ascsw.profiles import load_profile
    from ascsw.progress import progress_bar

    ort.set_default_logger_severity(3)
    say = _say(opts.quiet)
    t_all = time.perf_counter()
    profile = load_profile(opts.profile)
    opts = resolve(opts, profile)
    if not opts.out:
        raise AscswError("-o/--out DIR is required: the bundle folder to write")
    check_writable(opts.out, opts.force)
    if opts.archive:
        check_writable(opts.out.rstrip("/") + ".tar.gz", opts.force)
    tol = parity.tolerances(opts.tolerance_overrides)
    model, source = load_source(opts.checkpoint)  # a bad checkpoint fails here, before any artifact
    config = model.config
    if opts.input_size:
        config.input_size = tuple(opts.input_size)
    hw = tuple(config.input_size)
    # sources are read up front too: an empty or unreadable folder must not cost an export
    p_rgb, p_gt, p_desc = sources.load_frames(opts.parity_data, opts.parity_frames, sources.PARITY_SEED,
                                              "--parity-data", need=16)
    calib = None
    if "int8" in opts.precisions:
        c_rgb, _, c_desc = sources.load_frames(opts.calib, opts.calib_frames, sources.CALIB_SEED, "--calib")
        calib = (c_rgb, c_desc)
    cx = summarize(model, hw)
    complexity = {k: cx[k] for k in ("params_used", "params_paper", "macs", "flops", "input_size")}
    timings: Dict[str, float] = {}
    artifacts: List[Dict[str, Any]] = []
    base_meta = {
        "format_version": 1, "architecture": config.architecture, "options": config.options, "layout": "NCHW",
        "input_name": onnx_export.INPUT_NAME, "output_name": onnx_export.OUTPUT_NAME,
        **reference.config_metadata(config), "source_checkpoint": {"name": source["name"], "sha256": source["sha256"]},
        "toolchain": versions(), "profile": profile["name"],
    }

    t = time.perf_counter()
    fused = fold_batchnorm(model)
    probe = np.stack([reference.reference_preprocess(f, config)[0] for f in p_rgb[:2]])
    fold_err = check_folding(model, fused, torch.from_numpy(probe))
    if fold_err > 1e-3:
        raise RuntimeError(f"BatchNorm folding changed the logits by {fold_err}")  # a bug, not a user error
    timings["fold_batchnorm"] = time.perf_counter() - t
    say(f"folded {count_batchnorm(model)} BatchNorms into convs (max logit change {fold_err:.2e})")

    with atomic_dir(opts.out, opts.force) as tmp:
        (tmp / "parity").mkdir()

        def add(fmt: str, precision: str, info: Dict[str, Any]) -> Dict[str, Any]:
            entry = {"file": ARTIFACT_FILES[(fmt, precision)], "format": fmt, "precision": precision, **info}
            artifacts.append(entry)
            return entry

        if "onnx" in opts.formats:
            t = time.perf_counter()
            raw = onnx_export.export_onnx(fused, hw, opts.opset, opts.exporter, opts.dynamic_batch)
            nodes_raw = len(raw.graph.node)
            pools = onnx_export.reduce_mean_to_global_pool(raw)
            slim = onnx_export.simplify(raw)
            meta = dict(base_meta, precision="fp32")
            onnx_export.embed_metadata(slim, meta)
            onnx_export.portable_ir(slim)
            fp32_path = tmp / ARTIFACT_FILES[("onnx", "fp32")]
            onnx.save(slim, str(fp32_path))
            onnx_export.check_model(str(fp32_path))
            timings["onnx_fp32"] = time.perf_counter() - t
            cost = graph_cost.node_costs(slim)
            add("onnx", "fp32", {"opset": onnx_export.opset_of(slim), "ir_version": slim.ir_version,
                                 "exporter": opts.exporter,
                                 **onnx_export.input_output_spec(slim),
                                 "nodes": {"exported": nodes_raw, "simplified": len(slim.graph.node),
                                           "ops": onnx_export.op_counts(slim), "pools_rewritten": pools},
                                 "macs": sum(c["macs"] for c in cost)})
            say(f"model.onnx: opset {opts.opset} ({opts.exporter} exporter), {nodes_raw} -> {len(slim.graph.node)} "
                f"nodes, {timings['onnx_fp32']:.1f} s")
            if "fp16" in opts.precisions:
                t = time.perf_counter()
                half = to_fp16(slim)
                onnx_export.embed_metadata(half, dict(base_meta, precision="fp16"))
                onnx_export.portable_ir(half)
                path = tmp / ARTIFACT_FILES[("onnx", "fp16")]
                onnx.save(half, str(path))
                onnx_export.check_model(str(path))
                timings["onnx_fp16"] = time.perf_counter() - t
                add("onnx", "fp16", {"opset": onnx_export.opset_of(half), **onnx_export.input_output_spec(half),
                                     "nodes": {"simplified": len(half.graph.node), "ops": onnx_export.op_counts(half)},
                                     "io_types": "fp32"})
            if "int8" in opts.precisions:
                t = time.perf_counter()
                c_rgb, c_desc = calib
                x_cal = [reference.reference_preprocess(f, config) for f in c_rgb]

                def make_int8(keep: List[str]) -> Dict[str, Any]:
                    path = tmp / ARTIFACT_FILES[("onnx", "int8")]
                    with progress_bar(len(x_cal), f"calibrate int8 ({opts.calib_method})", disable=opts.quiet) as bar:
                        qinfo = quantize.quantize_int8(fp32_path, path, x_cal, onnx_export.INPUT_NAME,
                                                       opts.calib_method, opts.int8_activations, keep, tick=bar.update)
                    qmodel = onnx.load(str(path))
                    onnx_export.embed_metadata(qmodel, dict(base_meta, precision="int8", int8=qinfo))
                    onnx_export.portable_ir(qmodel)
                    onnx.save(qmodel, str(path))
                    onnx_export.check_model(str(path))
                    return {"opset": onnx_export.opset_of(qmodel), **onnx_export.input_output_spec(qmodel),
                            "nodes": {"quantized": len(qmodel.graph.node), "ops": onnx_export.op_counts(qmodel)},
                            "quantization": {**qinfo, "calibration": {"source": c_desc, "frames": len(x_cal)}},
                            "cpu_structure": quantize.int8_structure(path)}

                int8_entry = add("onnx", "int8", make_int8(list(opts.keep_fp32)))
                timings["onnx_int8"] = time.perf_counter() - t
                structure = int8_entry["cpu_structure"]
                say(f"model.int8.onnx: {structure['int8_convs']} int8 convs, {structure['fp32_convs']} fp32 convs, "
                    f"{structure['inner_quantize']}/{structure['inner_dequantize']} inner Q/DQ left, "
                    f"{timings['onnx_int8']:.1f} s")
        torch_meta = dict(base_meta, precision="fp32")
        from ascsw.export import torch_artifacts

        if "torchscript" in opts.formats:
            t = time.perf_counter()
            info = torch_artifacts.save_torchscript(fused, tmp / ARTIFACT_FILES[("torchscript", "fp32")], hw, torch_meta)
            timings["torchscript"] = time.perf_counter() - t
            add("torchscript", "fp32", info)
        if "torch_export" in opts.formats:
            t = time.perf_counter()
            info = torch_artifacts.save_torch_export(fused, tmp / ARTIFACT_FILES[("torch_export", "fp32")], hw, torch_meta)
            timings["torch_export"] = time.perf_counter() - t
            add("torch_export", "fp32", info)

        # parity against the unfused eager model
        t = time.perf_counter()
        frames = parity.ParityFrames(p_rgb, p_gt, p_desc)
        x_ref = reference.preprocess_all(p_rgb, config)
        ref = parity.Reference(x_ref, reference.reference_logits(model, x_ref), reference.config_metadata(config))
        results = []
        for a in artifacts:
            results.append(parity.compare(a, runner_for(a, tmp), frames, ref, tol[a["precision"]]))
        timings["parity"] = time.perf_counter() - t
        int8_index = next((i for i, r in enumerate(results) if r["precision"] == "int8"), None)
        advice, fallback = None, None
        if int8_index is not None and not results[int8_index]["passed"]:
            candidates = suggest_keep_fp32(fp32_path, count=4)
            if opts.auto_fallback and not opts.keep_fp32:
                # accuracy-aware fallback (NNCF's max_drop in spirit): keep the decoder's last convs in fp32,
                # one more each try, until the int8 tolerance holds
                for k in range(1, len(candidates) + 1):
                    keep = candidates[-k:]
                    say(f"int8 outside tolerance; retrying with {', '.join(keep)} in fp32")
                    entry = {"file": ARTIFACT_FILES[("onnx", "int8")], "format": "onnx", "precision": "int8",
                             **make_int8(keep)}
                    retry = parity.compare(entry, runner_for(entry, tmp), frames, ref, tol["int8"])
                    artifacts[artifacts.index(next(a for a in artifacts if a["precision"] == "int8"))] = entry
                    results[int8_index] = retry
                    fallback = {"kept_fp32": keep, "tries": k, "passed": retry["passed"]}
                    if retry["passed"]:
                        break
                next(a for a in artifacts if a["precision"] == "int8")["fallback"] = fallback
            if not results[int8_index]["passed"]:
                advice = candidates
        np.savez_compressed(tmp / REFERENCE_FILE, frames=np.stack(p_rgb), x=x_ref, logits=ref.logits,
                            gt=np.stack(p_gt) if p_gt is not None else np.zeros(0, bool))
        (tmp / "parity" / "parity.json").write_text(json.dumps(
            {"frames": len(p_rgb), "source": p_desc, "tolerances": tol, "results": results,
             "int8_keep_fp32_suggestion": advice}, indent=2))
        (tmp / "parity" / "parity.md").write_text(parity.markdown(results, frames)
                                                  + (f"\nint8 outside tolerance: try `--keep-fp32 {' '.join(advice)}`\n"
                                                     if advice else ""))
        (tmp / "README.md").write_text(robot_readme(profile, artifacts, base_meta))
        for a, r in zip(artifacts, results):
            a["parity"] = {"passed": r["passed"], **{k: r["measures"][k] for k in
                                                     ("logits_max_abs", "mask_agreement", "mask_iou") if k in r["measures"]}}
            if "cable_iou" in r["measures"]:
                a["parity"].update(cable_iou=r["measures"]["cable_iou"], cable_iou_drop=r["measures"]["cable_iou_drop"])
        timings["total"] = time.perf_counter() - t_all
        files = {}
        for p in sorted(tmp.rglob("*")):
            if p.is_file():
                files[str(p.relative_to(tmp))] = {"sha256": sha256_file(p), "size": p.stat().st_size}
        manifest = {
            "format": "ascsw-bundle", "format_version": 1,
            "created": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "command": opts.command, "profile": profile["name"], "opset": opts.opset, "exporter": opts.exporter,
            "int8_activations": opts.int8_activations if "int8" in opts.precisions else None,
            "source_checkpoint": source, "metadata": base_meta, "versions": base_meta["toolchain"],
            "artifacts": artifacts, "parity": {"passed": all(r["passed"] for r in results), "frames": len(p_rgb),
                                               "source": p_desc, "tolerances": tol,
                                               "failures": parity.failures(results), "report": "parity/parity.md"},
            "int8_keep_fp32_suggestion": advice, "complexity": complexity, "reference": REFERENCE_FILE, "graph_cost": cost if "onnx" in opts.formats else [],
            "timings_s": {k: round(v, 3) for k, v in timings.items()}, "files": files,
            "machine": {"platform": platform.platform(), "processor": platform.processor() or platform.machine()},
        }
        (tmp / "manifest.json").write_text(json.dumps(manifest, indent=2))
    if opts.archive:
        from ascsw.fsutil import atomic_file

        with atomic_file(opts.out.rstrip("/") + ".tar.gz", force=True) as arch:
            with tarfile.open(arch, "w:gz") as tar:
                tar.add(opts.out, arcname=Path(opts.out).name)
    return manifest


def suggest_keep_fp32(fp32_path: Path, count: int = 3) -> List[str]:
    """The nodes to try in fp32 first: the decoder's last convs, where int8 rounding reaches the mask."""
    import onnx

    convs = [n.name for n in onnx.load(str(fp32_path)).graph.node if n.op_type == "Conv"]
    return convs[-count:]


def robot_readme(profile: Dict[str, Any], artifacts: List[Dict[str, Any]], meta: Dict[str, Any]) -> str:
    rows = "\n".join(f"- `{a['file']}`: {a['format']} {a['precision']}" for a in artifacts)
    return f"""# ascsw bundle ({meta['architecture']}, profile {profile['name']})

{rows}

Input: RGB camera frame, resized (bilinear, whole frame) to {meta['input_size'][0]}x{meta['input_size'][1]},
{meta['colour_order'].upper()} order, (pixel / 255 - mean) / std with mean {meta['mean']} and std {meta['std']},
NCHW float32. Output `logits` (1, {len(meta['classes'])}, H, W): classes {meta['classes']}, cable channel
{meta['cable_channel']}, cable where softmax probability > {meta['threshold']}.

Every file's sha256 is in `manifest.json`; the runtime refuses a file that does not match. On the robot
(no torch needed):

    from ascsw.runtime import Pipeline
    pipe = Pipeline.from_bundle("THIS_FOLDER")
    result = pipe.process(rgb, depth)   # result.mask, result.filtered_mask, result.points, result.timings

Check the bundle in CI with `ascsw-export --verify THIS_FOLDER`. Parity figures: `parity/parity.md`.
"""
