"""Runners: small objects with ``metadata`` and ``infer(x) -> logits``, one per artifact format (loaders apart).

A runner is made from an artifact's bytes, read by whoever holds them: the export's staging folder (files it
just wrote) or a :class:`Bundle` (files checked against the manifest). Only the torch formats need torch, and
they import it when asked, so ``--verify`` of ONNX artifacts runs on a robot-side install.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Tuple

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.contract import ArtifactEntry, ModelMetadata

TORCH_FORMATS = ("torchscript", "torch_export")


class StagedFiles:
    """The files of a bundle being written (not yet hashed into a manifest)."""

    def __init__(self, root: Path):
        self.path = Path(root)

    def read_artifact(self, artifact: ArtifactEntry) -> Tuple[bytes, Dict[str, bytes]]:
        return (self.path / artifact.file).read_bytes(), {n: (self.path / n).read_bytes() for n in artifact.external_data}


class EngineRunner:
    """An ONNX artifact on one of the runtime's engines (onnxruntime CPU, or OpenVINO in a given precision)."""

    def __init__(self, model: bytes, name: str, threads: int = 2, external: Dict[str, bytes] = None,
                 backend: str = "onnxruntime", precision: str = "fp32", inference_precision: str = "auto"):
        from ascsw.runtime.engines import OnnxruntimeEngine, OpenVinoEngine
        from ascsw.runtime.segmenter import FramePath, check_graph_interface, frame_processing, read_onnx_metadata

        self.metadata: ModelMetadata = read_onnx_metadata(model, name, precision)
        check_graph_interface(model, self.metadata, name)
        if backend == "openvino":  # as the Segmenter makes it: the frame's processing folded in where it can be
            self.engine = OpenVinoEngine(model, name, threads, external, precision, inference_precision,
                                         frame_processing(self.metadata))
        else:
            self.engine = OnnxruntimeEngine(model, name, ["CPUExecutionProvider"], threads, False, external, precision)
        self.backend, self.device = self.engine.backend, self.engine.device
        self.inference_precision = self.engine.inference_precision
        self.frames = FramePath(self.engine, self.metadata, name)  # the runtime's own way from camera frame to mask

    def infer(self, x: np.ndarray) -> np.ndarray:
        from ascsw.runtime.segmenter import checked_logits

        return checked_logits(self.engine.infer(x), self.metadata, self.frames.name)


class TorchRunner:
    def __init__(self, module, metadata: Dict[str, Any], name: str = "the artifact"):
        self.module, self.name = module, name
        self.metadata = ModelMetadata.from_dict(metadata, "embedded metadata")
        self.backend, self.device, self.inference_precision = "torch", "CPU", "fp32"

    def infer(self, x: np.ndarray) -> np.ndarray:
        import torch

        try:
            with torch.no_grad():
                out = self.module(torch.from_numpy(np.ascontiguousarray(x)))
        except Exception as exc:  # noqa: BLE001 - a damaged program fails in the interpreter; one message
            first = (str(exc).strip().splitlines() or [""])[0][:200]
            raise AscswError(f"{self.name}: its program fails on the parity frames ({type(exc).__name__}: {first}); "
                             "re-export the bundle with ascsw-export") from None
        if not isinstance(out, torch.Tensor):
            raise AscswError(f"{self.name}: its program returns a {type(out).__name__}, not a tensor of logits; "
                             "re-export the bundle with ascsw-export")
        from ascsw.runtime.segmenter import checked_logits

        return checked_logits(out.numpy(), self.metadata, self.name)


def torch_available() -> bool:
    try:
        import torch  # noqa: F401
    except ImportError:
        return False
    return True


def runner_for(artifact: ArtifactEntry, files, threads: int = 2, backend: str = "onnxruntime",
               inference_precision: str = "auto"):
    """A runner for one artifact, from ``files`` (a Bundle or StagedFiles); ONNX artifacts on ``backend``."""
    model, external = files.read_artifact(artifact)
    name = f"{files.path}/{artifact.file}"
    if artifact.format == "onnx":
        return EngineRunner(model, name, threads, external, backend, artifact.precision, inference_precision)
    if artifact.format in TORCH_FORMATS:
        if not torch_available():
            raise AscswError(f"{name} is a {artifact.format} artifact: checking it needs torch "
                             "(pip install torch==2.13.0, then pip install 'ascsw[export]')")
        from ascsw.export.torch_artifacts import load

        return TorchRunner(*load(artifact.format, model, name), name)
    raise AscswError(f"no runner for format {artifact.format}")
