"""Parity: every artifact against the PyTorch reference, judged by measures that fit segmentation.

Two comparisons per artifact, on the same frames (at least 16, realistic: synthetic oblique frames by
default, or the user's images):

* model parity: the artifact and the reference run on the *same* preprocessed tensor; logits max / mean
  absolute error. A changed weight shows here.
* pipeline parity: the artifact runs on camera frames through the runtime's own path from the artifact's
  *own* embedded metadata, as on the robot (``runtime.segmenter.FramePath``: on OpenVINO the preprocessing and
  the mask are folded into the compiled model, and what that preprocessing hands the network is measured
  too); preprocessing difference, mask pixel agreement and mask IoU against the reference's mask at camera
  resolution, and cable IoU / mIoU against ground truth where labels exist. A wrong mean/std or colour order
  shows here.

Runners (anything with ``metadata`` and ``infer(x) -> logits``) are kept apart from the comparator, which
sees only arrays. :func:`check` is the one parity stage: the export runs it on the files it just wrote and
``--verify`` on a bundle's checked files, with the project's tolerances (a bundle cannot loosen them).
"""
from __future__ import annotations

import copy
import dataclasses
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.agreement import iou
from ascsw.runtime.contract import ModelMetadata
from ascsw.runtime.preprocess import Preprocessor, cable_score, score_threshold

# Documented defaults (README "Parity"); override with --tol PRECISION.MEASURE=VALUE.
DEFAULT_TOLERANCES: Dict[str, Dict[str, float]] = {
    "fp32": {"preprocess_max_abs": 0.02, "logits_max_abs": 1e-2, "mask_agreement_min": 0.999},
    "fp16": {"preprocess_max_abs": 0.02, "logits_max_abs": 0.25, "mask_agreement_min": 0.995},
    "int8": {"preprocess_max_abs": 0.02, "mask_iou_min": 0.95, "cable_iou_drop_max": 0.01},
    # an fp32 graph computed in bfloat16 (OpenVINO's default on CPUs with AMX): 8 mantissa bits, judged like fp16
    "bf16": {"preprocess_max_abs": 0.02, "logits_max_abs": 0.5, "mask_agreement_min": 0.995},
}


@dataclasses.dataclass
class ParityFrames:
    rgb: List[np.ndarray]  # uint8 RGB camera frames
    gt: Optional[List[np.ndarray]]  # bool masks at camera resolution, or None
    source: str


@dataclasses.dataclass
class Reference:
    x: np.ndarray  # (N, 3, h, w) reference-preprocessed inputs
    logits: np.ndarray  # (N, C, h, w)
    metadata: ModelMetadata


def masks_from_logits(logits: np.ndarray, meta: ModelMetadata, out_hw) -> List[np.ndarray]:
    t = score_threshold(meta.threshold)
    post = Preprocessor.from_metadata(meta)
    return [post.mask(cable_score(l[None], meta.cable_channel), out_hw, t) > 0 for l in logits]


def gt_scores(masks: List[np.ndarray], gt: List[np.ndarray]) -> Dict[str, float]:
    """Dataset-level cable IoU and 2-class mIoU (pixels summed over frames)."""
    pred, true = np.stack(masks), np.stack(gt)
    cable = iou(pred, true)
    background = iou(~pred, ~true)
    return {"cable_iou": cable, "miou": (cable + background) / 2}


def tolerances(overrides: Optional[Dict[str, float]] = None) -> Dict[str, Dict[str, float]]:
    """The project's tolerances with ``PRECISION.MEASURE`` overrides (given on the command line, never read from
    a bundle: a bundle that could loosen its own tolerances could pass a wrong model)."""
    tol = copy.deepcopy(DEFAULT_TOLERANCES)
    for key, value in (overrides or {}).items():
        precision, measure = key.split(".", 1)
        tol[precision][measure] = float(value)
    return tol


def looser(recorded: Any, used: Dict[str, Dict[str, float]]) -> List[str]:
    """Where a bundle's recorded tolerances are looser than the ones being applied (worth a warning)."""
    notes = []
    if not isinstance(recorded, dict):
        return notes
    for precision, limits in recorded.items():
        if not isinstance(limits, dict) or precision not in used:
            continue
        for name, value in limits.items():
            mine = used[precision].get(name)
            if mine is None or not isinstance(value, (int, float)):
                continue
            if (name.endswith("_min") and value < mine) or (not name.endswith("_min") and value > mine):
                notes.append(f"the bundle records {precision}.{name} = {value:g}, looser than the {mine:g} applied")
    return notes


def compare(artifact: Any, runner, frames: ParityFrames, ref: Reference,
            tol: Dict[str, float]) -> Dict[str, Any]:
    """Measures and verdicts for one artifact."""
    hw = frames.rgb[0].shape[:2]
    y_same = np.concatenate([runner.infer(ref.x[i:i + 1]) for i in range(len(ref.x))]).astype(np.float32)
    path = getattr(runner, "frames", None)
    if path is not None:  # the runtime's own path (runtime.segmenter.FramePath), frame by frame, as on the robot
        x_own = np.concatenate([path.preprocessed(f) for f in frames.rgb])
        own_masks = []
        for f in frames.rgb:
            logits, net_mask = path.run(path.prepare(f), hw)
            own_masks.append(path.mask(logits, net_mask, hw) > 0)
    else:  # torch artifacts: the runtime's preprocessing, then the artifact
        x_own = np.concatenate([Preprocessor.from_metadata(runner.metadata)(f) for f in frames.rgb])
        y_own = np.concatenate([runner.infer(x_own[i:i + 1]) for i in range(len(x_own))]).astype(np.float32)
        own_masks = masks_from_logits(y_own, runner.metadata, hw)
    ref_masks = masks_from_logits(ref.logits, ref.metadata, hw)
    err = np.abs(y_same - ref.logits) if y_same.shape == ref.logits.shape else np.array([np.inf])
    measures: Dict[str, Any] = {
        "frames": len(frames.rgb),
        "preprocess_max_abs": float(np.abs(x_own - ref.x).max()) if x_own.shape == ref.x.shape else float("inf"),
        "logits_max_abs": float(err.max()),
        "logits_mean_abs": float(err.mean()),
        "mask_agreement": float(np.mean([np.mean(a == b) for a, b in zip(own_masks, ref_masks)])),
        "mask_iou": iou(np.stack(own_masks), np.stack(ref_masks)),
    }
    if frames.gt is not None:
        ours, theirs = gt_scores(own_masks, frames.gt), gt_scores(ref_masks, frames.gt)
        measures.update({"cable_iou": ours["cable_iou"], "miou": ours["miou"],
                         "reference_cable_iou": theirs["cable_iou"], "reference_miou": theirs["miou"],
                         "cable_iou_drop": theirs["cable_iou"] - ours["cable_iou"]})
    checks = []
    for name, limit in tol.items():
        if name.endswith("_min"):
            measure, ok = name[:-4], None
            if measure in measures:
                ok = measures[measure] >= limit
                checks.append({"measure": measure, "rule": f">= {limit}", "value": measures[measure],
                               "passed": ok, "by": limit - measures[measure]})
        else:
            measure = name[:-4] if name.endswith("_max") else name
            if measure in measures:
                ok = measures[measure] <= limit
                checks.append({"measure": measure, "rule": f"<= {limit}", "value": measures[measure],
                               "passed": ok, "by": measures[measure] - limit})
    return {"file": artifact.file, "format": artifact.format, "precision": artifact.precision,
            "backend": getattr(runner, "backend", "onnxruntime"), "device": getattr(runner, "device", "CPU"),
            "inference_precision": getattr(runner, "inference_precision", None) or artifact.precision,
            "measures": measures, "checks": checks, "passed": bool(checks) and all(c["passed"] for c in checks)}


def check(artifacts: Sequence[Any], files, frames: ParityFrames, ref: Reference,
          tol: Dict[str, Dict[str, float]], threads: int = 2) -> List[Dict[str, Any]]:
    """The parity stage: one result per artifact (``files`` is a Bundle or the export's staged files)."""
    from ascsw.export.runners import runner_for

    if not artifacts:
        raise AscswError("no artifact to check: the bundle lists none (re-export it)")
    return [compare(a, runner_for(a, files, threads), frames, ref, tol[a.precision]) for a in artifacts]


def check_openvino(artifacts: Sequence[Any], files, frames: ParityFrames, ref: Reference,
                   tol: Dict[str, Dict[str, float]], threads: int = 2) -> Dict[str, List[Dict[str, Any]]]:
    """Parity of every ONNX artifact on OpenVINO when it is installed ({} otherwise), in the precision the
    runtime would pick; where that is bf16 and it fails, f32 is checked too (the runtime then uses f32).
    A bf16 run is judged by the bf16 tolerances, an int8 artifact by int8's."""
    from ascsw.export.runners import runner_for
    from ascsw.runtime.sessions import openvino_available

    if not openvino_available():
        return {}
    out: Dict[str, List[Dict[str, Any]]] = {}
    for a in artifacts:
        if a.format != "onnx" or a.precision == "fp16":  # fp16 graphs are for GPUs
            continue
        rows = []
        for hint in ("auto", "f32"):
            runner = runner_for(a, files, threads, backend="openvino", inference_precision=hint)
            if rows and runner.inference_precision == rows[0]["inference_precision"]:
                break
            key = "bf16" if runner.inference_precision == "bf16" else a.precision
            rows.append(compare(a, runner, frames, ref, tol[key]))
            if rows[-1]["passed"]:
                break
        out[a.file] = rows
    return out


def openvino_verdict(rows: List[Dict[str, Any]]) -> bool:
    """An artifact passes on OpenVINO when the precision the runtime will use there passed."""
    return any(r["passed"] for r in rows)


def failures(results: Sequence[Dict[str, Any]]) -> List[str]:
    out = []
    for r in results:
        for c in r["checks"]:
            if not c["passed"]:
                where = "" if r.get("backend", "onnxruntime") in ("onnxruntime", "torch") else \
                    f" on {r['backend']} {r['inference_precision']}"
                out.append(f"{r['file']} ({r['precision']}){where}: {c['measure']} = {c['value']:.6g}, "
                           f"needs {c['rule']} (off by {abs(c['by']):.3g})")
    return out


def markdown(results: Sequence[Dict[str, Any]], frames: ParityFrames,
             tol: Optional[Dict[str, Dict[str, float]]] = None) -> str:
    lines = ["# Parity report\n", f"Frames: {len(frames.rgb)} ({frames.source}); reference: PyTorch fp32 eager.\n",
             "| artifact | precision | backend (computes in) | logits max abs | logits mean abs | preprocess max abs | "
             "mask agreement | mask IoU vs ref | cable IoU (ref) | mIoU (ref) | verdict |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in results:
        m = r["measures"]
        gt = (f"{m['cable_iou']:.4f} ({m['reference_cable_iou']:.4f})", f"{m['miou']:.4f} ({m['reference_miou']:.4f})") \
            if "cable_iou" in m else ("-", "-")
        lines.append(f"| {r['file']} | {r['precision']} | {r.get('backend', 'onnxruntime')} "
                     f"({r.get('inference_precision') or r['precision']}) | {m['logits_max_abs']:.3g} | {m['logits_mean_abs']:.3g} | "
                     f"{m['preprocess_max_abs']:.3g} | {100 * m['mask_agreement']:.3f}% | {m['mask_iou']:.4f} | "
                     f"{gt[0]} | {gt[1]} | {'pass' if r['passed'] else 'FAIL'} |")
    lines.append("\nTolerances (per precision): " + "; ".join(
        f"{p}: " + ", ".join(f"{k} {v}" for k, v in t.items()) for p, t in (tol or DEFAULT_TOLERANCES).items()))
    bad = failures(results)
    if bad:
        lines += ["\n## Failures\n"] + [f"- {b}" for b in bad]
    return "\n".join(lines) + "\n"
