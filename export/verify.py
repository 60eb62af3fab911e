"""`ascsw-export --verify BUNDLE`: hashes, then parity re-run against the reference, for CI on CPU.

The reference is the stored PyTorch output (hash-checked like every file). When torch is installed and the
source checkpoint is at hand with the sha256 the manifest names, the reference is recomputed from PyTorch
instead, and the stored one must agree with it.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Tuple

import numpy as np

from ascsw.errors import AscswError


def _recompute_reference(manifest: Dict[str, Any], x: np.ndarray):
    try:
        import torch  # noqa: F401
    except ImportError:
        return None, "torch not installed: using the stored reference"
    from ascsw import checkpoint
    from ascsw.export.reference import reference_logits
    from ascsw.fsutil import sha256_file

    src = manifest.get("source_checkpoint", {})
    path = Path(src.get("path", ""))
    if not path.is_file() and src.get("name") in checkpoint.list_bundled():
        path = checkpoint.bundled(src["name"])
    if not path.is_file() or sha256_file(path) != src.get("sha256"):
        return None, "source checkpoint not found with the manifest's sha256: using the stored reference"
    return reference_logits(checkpoint.load(path), x), f"recomputed from {path}"


def verify(bundle_dir: str, threads: int = 2) -> Tuple[bool, List[str], List[Dict[str, Any]], str]:
    import onnxruntime as ort

    from ascsw.export import parity
    from ascsw.export.runners import runner_for
    from ascsw.runtime.bundle import Bundle

    ort.set_default_logger_severity(3)
    bundle = Bundle(bundle_dir)
    problems = bundle.check_all()
    for a in bundle.artifacts:
        if a["file"] not in bundle.files:
            problems.append(f"{bundle.path}: artifact {a['file']} is not listed in manifest.json files")
    if problems:
        return False, problems, [], "hash check failed"
    ref_path = bundle.check_file(bundle.manifest["reference"])
    with np.load(ref_path) as z:
        frames, x, logits, gt = z["frames"], z["x"], z["logits"], z["gt"]
    recomputed, note = _recompute_reference(bundle.manifest, x)
    if recomputed is not None:
        drift = float(np.abs(recomputed - logits).max())
        if drift > 1e-3:
            return False, [f"stored reference differs from PyTorch by {drift:.3g} (max abs logit): "
                           "parity/reference.npz does not belong to this checkpoint"], [], note
        logits = recomputed
    meta = bundle.manifest["metadata"]
    ref = parity.Reference(x, logits, {k: meta[k] for k in ("threshold", "cable_channel")})
    pf = parity.ParityFrames(list(frames), list(gt) if gt.size else None, bundle.manifest["parity"]["source"])
    tol = bundle.manifest["parity"]["tolerances"]
    results, skipped = [], []
    for a in bundle.artifacts:
        if a["format"] != "onnx":
            try:
                import torch  # noqa: F401
            except ImportError:
                skipped.append(f"{a['file']}: skipped (needs torch)")
                continue
        results.append(parity.compare(a, runner_for(a, bundle.path, threads), pf, ref, tol[a["precision"]]))
    bad = parity.failures(results)
    return not bad, bad + skipped, results, note
