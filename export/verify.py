"""`ascsw-export --verify BUNDLE`: hashes, then the same parity stage as the export, for CI on CPU.

What cannot be talked out of failing: the tolerances are the project's (``--tol`` on the command line may
change them; the bundle's recorded ones are only compared, and reported when looser), a bundle that lists
no artifact fails, and ``--expect-sha256`` pins the manifest itself, so a tamperer who rewrites model,
reference and manifest together is caught too. The reference is the stored PyTorch output (hash-checked like
every file); when torch is installed and the source checkpoint is at hand with the sha256 the manifest names,
it is recomputed from PyTorch instead, and the stored one must agree with it.

Without torch (a robot-side install) the ONNX artifacts are checked and each TorchScript / torch.export
artifact gets a line saying it was not checked and what to install. Exit status: 0 when every checked
artifact passed (unchecked ones listed), 1 when anything failed or nothing could be checked.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError


@dataclasses.dataclass
class VerifyReport:
    ok: bool
    problems: List[str]  # failures: hashes, parity, reference
    results: List[Dict[str, Any]]  # parity results of the checked artifacts
    note: str  # where the reference came from
    skipped: List[str] = dataclasses.field(default_factory=list)  # artifacts not checked, and why
    warnings: List[str] = dataclasses.field(default_factory=list)
    manifest_sha256: str = ""


# What the runtime takes from an artifact's own copy of the metadata, and a reader of manifest.json from the manifest's
# (docs/bundle-format.md: the same record): the two must agree, or the bundle was edited after its export.
RUNTIME_FIELDS = ("architecture", "options", "layout", "input_name", "output_name", "input_size", "mean", "std",
                  "colour_order", "resize", "classes", "output", "cable_channel", "threshold", "sw")


def embedded_metadata(bundle, artifact) -> Dict[str, Any]:
    """The metadata an artifact carries: an ONNX file's metadata_props, a TorchScript or torch.export archive's
    extra/ascsw.json (read as a zip: no torch needed, nothing unpickled)."""
    from ascsw.export.archive_audit import open_archive, read_entry
    from ascsw.runtime.contract import ModelMetadata
    from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json
    from ascsw.runtime.segmenter import read_onnx_metadata

    name = f"{bundle.path}/{artifact.file}"
    data, _ = bundle.read_artifact(artifact)
    if artifact.format == "onnx":
        return read_onnx_metadata(data, name).to_dict()
    kind = {"torchscript": "TorchScript", "torch_export": "torch.export"}.get(artifact.format, artifact.format)
    archive, entries, root = open_archive(data, name, kind)
    entry = f"{root}/extra/ascsw.json"  # where torch.jit.save and torch.export.save put extra files
    if entry not in entries:
        raise AscswError(f"{name} carries no ascsw metadata (extra/ascsw.json); re-export the bundle")
    raw = read_entry(archive, entry, name, kind, MAX_METADATA_BYTES)
    meta = load_json(raw, f"{name}: its ascsw metadata", MAX_METADATA_BYTES, "re-export the bundle")
    return ModelMetadata.from_dict(meta, f"{name} (embedded metadata)").to_dict()


def metadata_disagreements(bundle) -> List[str]:
    """One line per artifact whose own metadata differs from the manifest's in what the runtime uses."""
    want = bundle.manifest.metadata.to_dict()
    out = []
    for artifact in bundle.manifest.artifacts:
        try:
            got = embedded_metadata(bundle, artifact)
        except AscswError as exc:
            out.append(str(exc))
            continue
        differ = [f for f in RUNTIME_FIELDS if got.get(f) != want.get(f)]
        if differ:
            f = differ[0]
            more = f" (and {len(differ) - 1} more field(s) differ)" if len(differ) > 1 else ""
            out.append(f"{artifact.file}: its embedded metadata has {f} {got.get(f)!r} but manifest.json has "
                       f"{want.get(f)!r}{more}: the manifest was edited after the export; re-export the bundle")
    return out


def _recompute_reference(manifest, x: np.ndarray) -> Tuple[Optional[np.ndarray], str]:
    from ascsw.export.runners import torch_available

    if not torch_available():
        return None, "torch not installed: using the stored reference"
    from ascsw import checkpoint
    from ascsw.export.reference import reference_logits
    from ascsw.fsutil import sha256_file

    src = manifest.source_checkpoint
    path = Path(str(src.get("path", "")))
    if not path.is_file() and src.get("name") in checkpoint.list_bundled():
        path = checkpoint.bundled(src["name"])
    if not path.is_file() or sha256_file(path) != src.get("sha256"):
        return None, "source checkpoint not found with the manifest's sha256: using the stored reference"
    return reference_logits(checkpoint.load(path), x), f"recomputed from {path}"


def verify(bundle_dir: str, threads: int = 2, tolerance_overrides: Optional[Dict[str, float]] = None,
           expect_sha256: Optional[str] = None) -> VerifyReport:
    import onnxruntime as ort

    from ascsw.export import parity
    from ascsw.export.runners import TORCH_FORMATS, torch_available
    from ascsw.runtime.bundle import Bundle

    ort.set_default_logger_severity(3)
    bundle = Bundle(bundle_dir, expect_sha256=expect_sha256)
    manifest = bundle.manifest
    problems = bundle.check_all()
    if problems:
        return VerifyReport(False, problems, [], "hash check failed", manifest_sha256=bundle.manifest_sha256)
    problems = metadata_disagreements(bundle)
    if problems:
        return VerifyReport(False, problems, [], "the manifest's metadata is not its artifacts'",
                            manifest_sha256=bundle.manifest_sha256)
    if not manifest.artifacts:
        return VerifyReport(False, [f"{bundle.path}: the manifest lists no artifact: nothing to verify"], [],
                            "nothing checked", manifest_sha256=bundle.manifest_sha256)
    ref_data = bundle.reference()
    x, logits, gt = ref_data["x"], ref_data["logits"], ref_data["gt"]
    recomputed, note = _recompute_reference(manifest, x)
    if recomputed is not None:
        drift = float(np.abs(recomputed - logits).max())
        if drift > 1e-3:
            return VerifyReport(False, [f"stored reference differs from PyTorch by {drift:.3g} (max abs logit): "
                                        f"{manifest.reference} does not belong to this checkpoint"], [], note,
                                manifest_sha256=bundle.manifest_sha256)
        logits = recomputed
    tol = parity.tolerances(tolerance_overrides)
    warnings = parity.looser(manifest.parity.tolerances, tol)
    ref = parity.Reference(x, logits, manifest.metadata)
    frames = parity.ParityFrames(list(ref_data["frames"]), list(gt) if gt.size else None,
                                 manifest.parity.source or manifest.reference)
    can_torch = torch_available()
    checked = [a for a in manifest.artifacts if a.format not in TORCH_FORMATS or can_torch]
    skipped = [f"{a.file}: {a.format} artifact not checked: needs torch (pip install torch==2.13.0, then "
               "pip install 'ascsw[export]')" for a in manifest.artifacts if a not in checked]
    if not checked:
        return VerifyReport(False, ["no artifact could be checked here"] + skipped, [], note, skipped, warnings,
                            bundle.manifest_sha256)
    results = parity.check(checked, bundle, frames, ref, tol, threads)
    bad = parity.failures(results)
    for rows in parity.check_openvino(checked, bundle, frames, ref, tol, threads).values():
        results += rows
        if not parity.openvino_verdict(rows):
            bad += parity.failures(rows)
    return VerifyReport(not bad, bad, results, note, skipped, warnings, bundle.manifest_sha256)


def expect_sha256_arg(value: Optional[str]) -> Optional[str]:
    """Validate --expect-sha256 before any work."""
    if value is None:
        return None
    v = value.strip().lower()
    if len(v) != 64 or any(c not in "0123456789abcdef" for c in v):
        raise AscswError(f"--expect-sha256 {value!r} is not a sha256 (64 hex digits); get it with "
                         "`sha256sum BUNDLE/manifest.json`")
    return v
