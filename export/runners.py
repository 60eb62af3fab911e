"""Runners: small objects with ``metadata`` and ``infer(x) -> logits``, one per artifact format."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import numpy as np


class OnnxRunner:
    def __init__(self, path: Path, threads: int = 2):
        import onnxruntime as ort

        from ascsw.runtime.segmenter import read_onnx_metadata

        so = ort.SessionOptions()
        so.intra_op_num_threads = threads
        so.log_severity_level = 3
        self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        self.metadata: Dict[str, Any] = read_onnx_metadata(self.session)
        self.input_name = self.session.get_inputs()[0].name

    def infer(self, x: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self.input_name: x})[0]


class TorchRunner:
    def __init__(self, module, metadata: Dict[str, Any]):
        self.module, self.metadata = module, metadata

    def infer(self, x: np.ndarray) -> np.ndarray:
        import torch

        with torch.no_grad():
            return self.module(torch.from_numpy(np.ascontiguousarray(x))).numpy()


def runner_for(artifact: Dict[str, Any], bundle_dir: Path, threads: int = 2):
    from ascsw.export import torch_artifacts

    path = Path(bundle_dir) / artifact["file"]
    if artifact["format"] == "onnx":
        return OnnxRunner(path, threads)
    if artifact["format"] == "torchscript":
        return TorchRunner(*torch_artifacts.load_torchscript(path))
    if artifact["format"] == "torch_export":
        return TorchRunner(*torch_artifacts.load_torch_export(path))
    raise ValueError(f"no runner for format {artifact['format']}")
