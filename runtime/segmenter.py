"""Segmenter: a bundle's ONNX model in onnxruntime, from RGB camera frame to cable mask at camera size.

Execution providers are chosen by preference and availability: TensorRT (fp16, engine cache), then CUDA,
then CPU; the session reports which it got. The artifact follows the provider: the fp32 graph for TensorRT
(which builds its own fp16 engine), the fp16 graph for CUDA, the int8 graph for the CPU where the bundle has
one. Preprocessing follows the artifact's embedded metadata, never assumptions.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.bundle import Bundle
from ascsw.runtime.preprocess import Preprocessor, cable_score, mask_from_score, score_threshold

PROVIDER_ORDER = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")
PRECISIONS = ("auto", "fp32", "fp16", "int8")


def read_onnx_metadata(session) -> Dict[str, Any]:
    custom = session.get_modelmeta().custom_metadata_map
    if "ascsw" not in custom:
        raise AscswError("the ONNX model carries no ascsw metadata (input size, mean/std, colour order); "
                         "export it with ascsw-export")
    return json.loads(custom["ascsw"])


def provider_options(name: str, precision: str, cache_dir: Optional[str]) -> Dict[str, Any]:
    if name == "TensorrtExecutionProvider":
        opts: Dict[str, Any] = {"trt_fp16_enable": precision in ("fp32", "fp16")}
        if precision == "int8":
            opts["trt_int8_enable"] = True
        if cache_dir:
            opts.update(trt_engine_cache_enable=True, trt_engine_cache_path=cache_dir)
        return opts
    return {}


def choose_providers(available: Sequence[str], wanted: Optional[Sequence[str]] = None) -> List[str]:
    wanted = list(wanted or PROVIDER_ORDER)
    unknown = [p for p in wanted if p not in PROVIDER_ORDER and p not in available]
    if unknown:
        raise AscswError(f"requested provider(s) {unknown} are not available; available: {', '.join(available)}")
    chosen = [p for p in wanted if p in available]
    if "CPUExecutionProvider" not in chosen and "CPUExecutionProvider" in available:
        chosen.append("CPUExecutionProvider")
    return chosen


def pick_precision(bundle: Bundle, precision: str, first_provider: str) -> str:
    have = bundle.precisions("onnx")
    if precision != "auto":
        if precision not in have:
            raise AscswError(f"{bundle.path} has no {precision} ONNX model; it has: {', '.join(have)}")
        return precision
    if first_provider == "TensorrtExecutionProvider":
        order = ("int8", "fp32") if "int8" in have and bundle.manifest.get("int8_activations") == "int8_symmetric" \
            else ("fp32",)
    elif first_provider == "CUDAExecutionProvider":
        order = ("fp16", "fp32")
    else:
        order = ("int8", "fp32")
    return next((p for p in order if p in have), have[0])


class Segmenter:
    """Open a bundle once; call :meth:`segment` per frame."""

    def __init__(self, bundle: Union[str, Path, Bundle], precision: str = "auto",
                 providers: Optional[Sequence[str]] = None, threads: Optional[int] = None,
                 engine_cache: Optional[str] = None, model_file: Optional[str] = None, spin: bool = False):
        import onnxruntime as ort

        if precision not in PRECISIONS:
            raise AscswError(f"precision {precision!r} is not one of {', '.join(PRECISIONS)}")
        self.bundle = bundle if isinstance(bundle, Bundle) else Bundle(bundle)
        chosen = choose_providers(ort.get_available_providers(), providers)
        if model_file is None:
            self.precision = pick_precision(self.bundle, precision, chosen[0])
            model_file = self.bundle.artifact("onnx", self.precision)["file"]
        else:
            self.precision = next((a["precision"] for a in self.bundle.artifacts if a["file"] == model_file), precision)
        path = self.bundle.check_file(model_file)
        cache = engine_cache or str(self.bundle.path / ".trt_cache")
        if "TensorrtExecutionProvider" in chosen:
            os.makedirs(cache, exist_ok=True)
        opts = ort.SessionOptions()
        if threads:
            opts.intra_op_num_threads = int(threads)
            opts.inter_op_num_threads = 1
        opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
        if not spin:
            # onnxruntime's workers spin-wait after each run; on a small CPU that steals the cores the SW filter
            # and the projector need right after inference
            opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        t0 = time.perf_counter()
        self.session = ort.InferenceSession(
            str(path), opts, providers=[(p, provider_options(p, self.precision, cache)) for p in chosen])
        self.session_create_s = time.perf_counter() - t0
        self.providers = self.session.get_providers()
        self.model_file = model_file
        self.metadata = read_onnx_metadata(self.session)
        self.preprocess = Preprocessor.from_metadata(self.metadata)
        self.input_name = self.session.get_inputs()[0].name
        self.output_name = self.session.get_outputs()[0].name
        self.cable_channel = int(self.metadata.get("cable_channel", 1))
        self.threshold_score = score_threshold(self.metadata.get("threshold", 0.5))

    def describe(self) -> str:
        return f"{self.model_file} ({self.precision}) on {', '.join(self.providers)}"

    def infer(self, x: np.ndarray) -> np.ndarray:
        return self.session.run([self.output_name], {self.input_name: x})[0]

    def score(self, rgb: np.ndarray) -> np.ndarray:
        return cable_score(self.infer(self.preprocess(rgb)), self.cable_channel)

    def segment(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 {0, 255} cable mask at the frame's resolution."""
        return mask_from_score(self.score(rgb), rgb.shape[:2], self.threshold_score)

    def segment_timed(self, rgb: np.ndarray) -> Tuple[np.ndarray, Dict[str, float]]:
        t0 = time.perf_counter()
        x = self.preprocess(rgb)
        t1 = time.perf_counter()
        logits = self.infer(x)
        t2 = time.perf_counter()
        mask = mask_from_score(cable_score(logits, self.cable_channel), rgb.shape[:2], self.threshold_score)
        t3 = time.perf_counter()
        return mask, {"preprocess": (t1 - t0) * 1e3, "inference": (t2 - t1) * 1e3, "resize_back": (t3 - t2) * 1e3}
