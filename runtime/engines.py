"""Inference engines behind Segmenter: onnxruntime (CPU, CUDA, TensorRT providers) and OpenVINO (CPU).

An engine takes checked model bytes and offers ``infer(x) -> logits`` plus what a report needs: backend,
device, the precision it really computes in, providers, input shape and session creation time. Which engine
``backend="auto"`` picks: onnxruntime whenever a GPU provider (TensorRT, CUDA) is available or providers are
requested, else OpenVINO when it is installed (the faster CPU path, measured in benchmarks/results/backends.md),
else onnxruntime.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from ascsw.errors import AscswError

BACKENDS = ("auto", "onnxruntime", "openvino")
OPENVINO_PRECISIONS = ("auto", "f32", "bf16")
GPU_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider")


def choose_backend(backend: str, providers: Optional[Sequence[str]], available: Sequence[str]) -> str:
    from ascsw.runtime.sessions import openvino_available

    if backend not in BACKENDS:
        raise AscswError(f"backend {backend!r} is not one of {', '.join(BACKENDS)}")
    if backend != "auto":
        return backend
    if providers or any(p in available for p in GPU_PROVIDERS):
        return "onnxruntime"
    return "openvino" if openvino_available() else "onnxruntime"


class OnnxruntimeEngine:
    backend = "onnxruntime"

    def __init__(self, model: bytes, name: str, providers: List[Any], threads: Optional[int], spin: bool,
                 external: Optional[Dict[str, bytes]], precision: str):
        from ascsw.runtime.sessions import create_session

        self.session, self.create_s = create_session(model, name, providers, threads, spin, external)
        self.providers = self.session.get_providers()
        self.device = "GPU" if self.providers[0] in GPU_PROVIDERS else "CPU"
        self.inference_precision = "fp16" if (self.providers[0] == "TensorrtExecutionProvider" and precision == "fp32") \
            else precision
        self.input_name = self.session.get_inputs()[0].name
        self.output_name = self.session.get_outputs()[0].name
        self.input_shape = list(self.session.get_inputs()[0].shape)

    def infer(self, x: np.ndarray, copy: bool = True) -> np.ndarray:
        return self.session.run([self.output_name], {self.input_name: x})[0]

    def describe(self) -> str:
        return f"onnxruntime on {', '.join(self.providers)}"


class OpenVinoEngine:
    backend = "openvino"

    def __init__(self, model: bytes, name: str, threads: Optional[int], external: Optional[Dict[str, bytes]],
                 precision: str, inference_precision: str = "auto"):
        from ascsw.runtime.sessions import create_openvino

        if inference_precision not in OPENVINO_PRECISIONS:
            raise AscswError(f"OpenVINO inference precision {inference_precision!r} is not one of "
                             f"{', '.join(OPENVINO_PRECISIONS)}")
        hint = None if inference_precision == "auto" else inference_precision
        self.compiled, self.create_s = create_openvino(model, name, threads, hint, external)
        self.request = self.compiled.create_infer_request()
        self.providers = ["OpenVINO CPU"]
        self.device = "CPU"
        hinted = str(self.compiled.get_property("INFERENCE_PRECISION_HINT")).lower()
        self.compute = "bf16" if "bf16" in hinted or "bfloat16" in hinted else "f32"
        self.kernels = self._conv_precisions()
        # what the convolutions really run in: u8/i8 kernels for a QDQ artifact, else the floating hint
        self.inference_precision = "int8" if any(k in ("u8", "i8") for k in self.kernels) else self.compute
        self.input_shape = [d.get_length() if d.is_static else "?" for d in self.compiled.inputs[0].get_partial_shape()]

    def _conv_precisions(self) -> Dict[str, int]:
        counts: Dict[str, int] = {}
        for op in self.compiled.get_runtime_model().get_ordered_ops():
            info = op.get_rt_info()
            if "layerType" in info and info["layerType"].astype(str) == "Convolution" and "runtimePrecision" in info:
                p = info["runtimePrecision"].astype(str)
                counts[p] = counts.get(p, 0) + 1
        return counts

    def infer(self, x: np.ndarray, copy: bool = True) -> np.ndarray:
        """``copy=False`` returns OpenVINO's own output buffer, which the next call overwrites."""
        self.request.infer({0: x})
        out = self.request.get_output_tensor(0).data
        return out.copy() if copy else out

    def describe(self) -> str:
        convs = ", ".join(f"{n} {p}" for p, n in sorted(self.kernels.items()))
        return f"OpenVINO CPU, {self.compute} (convolutions: {convs})"
