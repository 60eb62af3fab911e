"""Segmenter: a bundle's ONNX model, from RGB camera frame to cable mask at camera size.

Execution providers are chosen by preference and availability: TensorRT (fp16, engine cache), then CUDA,
then CPU; the session reports which it got. The artifact follows the provider: the fp32 graph for TensorRT
(which builds its own fp16 engine), the fp16 graph for CUDA, the int8 graph for the CPU where the bundle has
one. Preprocessing follows the artifact's embedded metadata (validated by the bundle contract), never
assumptions, and a model whose graph input disagrees with its metadata is refused before the first frame.
"""
from __future__ import annotations

import hashlib
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.bundle import Bundle
from ascsw.runtime.contract import PRECISION_CHOICES, ModelMetadata
from ascsw.runtime.preprocess import Preprocessor, cable_score, mask_from_logits, score_threshold

PROVIDER_ORDER = ("TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider")


def read_onnx_metadata(model: bytes, name: str = "the ONNX model", precision: Optional[str] = None) -> ModelMetadata:
    """The ascsw metadata an artifact embeds (metadata_props["ascsw"]), validated by the bundle contract; with
    ``precision`` (the manifest's label for the artifact) the precision the file itself records must agree."""
    from ascsw.runtime.documents import MAX_METADATA_BYTES, load_json
    from ascsw.runtime.onnx_proto import metadata_props

    if not model:  # an empty protobuf parses as a model without metadata, which would be the message
        raise AscswError(f"{name} is empty (0 bytes): the file was truncated; re-export it or copy it again")
    custom = metadata_props(model, name)
    if "ascsw" not in custom:
        raise AscswError(f"{name} carries no ascsw metadata (input size, mean/std, colour order); "
                         "export it with ascsw-export")
    raw = load_json(custom["ascsw"], f"{name}: its ascsw metadata", MAX_METADATA_BYTES, "re-export it")
    meta = ModelMetadata.from_dict(raw, f"{name} (embedded metadata)")
    if precision is not None and meta.precision is not None and meta.precision != precision:
        raise AscswError(f"{name} is listed in the manifest as {precision}, but the file itself says {meta.precision}:"
                         " the manifest mislabels it; re-export the bundle")
    return meta


def check_graph_matches(shape: List[Any], meta: ModelMetadata, name: str) -> None:
    """The graph's static input size must be the metadata's, or every frame would fail (or be misread)."""
    dims = [d for d in shape[-2:] if isinstance(d, int)]
    if len(shape) != 4 or (len(dims) == 2 and tuple(dims) != tuple(meta.input_size)):
        raise AscswError(f"{name}: the graph takes input {shape} but its metadata says input_size "
                         f"{meta.input_size[0]}x{meta.input_size[1]}; the artifact is inconsistent, re-export it")


def check_graph_interface(model: bytes, meta: ModelMetadata, name: str) -> None:
    """Before any engine sees it: the graph takes one float (1, 3, H, W) tensor at the metadata's size and gives
    float (1, classes, h, w) logits, in a straight line of nodes. An adversarial pass loaded graphs that fail every
    frame or the engine (a 1-channel input, an output of rank 3, of size 0, or declared 8 TiB) and graphs that load
    for hours or never finish a frame (If nested 30 deep, a Loop's trip count): an ascsw export has none of them."""
    from ascsw.runtime.limits import MAX_NETWORK_SIDE
    from ascsw.runtime.onnx_proto import ONNX_FLOAT, graph_interface

    graph = graph_interface(model, name)
    fix = "the artifact is not what ascsw-export writes; re-export the bundle"
    if graph.control_flow:
        raise AscswError(f"{name}: refused: it has subgraphs (If, Loop, Scan) or model-local functions, which an "
                         f"ascsw export never has (they can load for hours or never finish a frame); {fix}")
    if len(graph.inputs) != 1 or not graph.outputs:
        raise AscswError(f"{name}: the graph has {len(graph.inputs)} inputs and {len(graph.outputs)} outputs, not "
                         f"one image in and logits out; {fix}")
    (_, in_type, in_dims), (_, out_type, out_dims) = graph.inputs[0], graph.outputs[0]
    if in_type != ONNX_FLOAT or out_type != ONNX_FLOAT:
        raise AscswError(f"{name}: the graph's input and output are not float32 tensors (ONNX element types "
                         f"{in_type} and {out_type}); {fix}")
    if in_dims is not None:
        check_graph_matches(in_dims, meta, name)  # rank and size, as the engine's view is checked again
        if in_dims[0] not in (None, 1) or in_dims[1] not in (None, 3):
            raise AscswError(f"{name}: the graph takes input {in_dims}, not one RGB frame (1, 3, h, w); {fix}")
    sides_ok = out_dims is not None and all(d is None or 0 < d <= MAX_NETWORK_SIDE for d in out_dims[2:])
    if out_dims is not None and (len(out_dims) != 4 or out_dims[0] not in (None, 1) or not sides_ok
                                 or out_dims[1] not in (None, len(meta.classes))):
        raise AscswError(f"{name}: the graph gives output {out_dims}, not (1, {len(meta.classes)}, h, w) logits of "
                         f"its {len(meta.classes)} classes with sides up to {MAX_NETWORK_SIDE}; {fix}")


def checked_logits(logits: np.ndarray, meta: ModelMetadata, name: str) -> np.ndarray:
    """What a frame's inference gave is (1, classes, h, w): a graph whose shapes are symbolic can give anything."""
    if logits.ndim != 4 or logits.shape[:2] != (1, len(meta.classes)) or 0 in logits.shape:
        raise AscswError(f"{name}: the network gave an output of shape {tuple(logits.shape)}, not (1, "
                         f"{len(meta.classes)}, h, w) logits; the artifact is not what ascsw-export writes, re-export "
                         "the bundle")
    return logits


def provider_options(name: str, precision: str, cache_dir: Optional[str]) -> Dict[str, Any]:
    if name == "TensorrtExecutionProvider":
        opts: Dict[str, Any] = {"trt_fp16_enable": precision in ("fp32", "fp16")}
        if precision == "int8":
            opts["trt_int8_enable"] = True
        if cache_dir:
            opts.update(trt_engine_cache_enable=True, trt_engine_cache_path=cache_dir,
                        trt_timing_cache_enable=True, trt_timing_cache_path=cache_dir)
        return opts
    return {}


def engine_cache_dir(model: bytes, precision: str, input_size: Sequence[int]) -> Path:
    """Where TensorRT keeps engines for this model: the user's cache, not the bundle (an engine is not covered by
    the bundle's hashes, and one built by another TensorRT or GPU must never be loaded), keyed by the model's
    bytes, precision, input shape, onnxruntime version and the GPU and TensorRT the engine was built with."""
    import onnxruntime as ort

    from ascsw.fsutil import cache_root
    from ascsw.runtime.gpu import tensorrt_key

    key = hashlib.sha256(model).hexdigest()[:16]
    shape = "x".join(str(int(v)) for v in input_size)
    return cache_root() / "trt" / f"{key}-{precision}-{shape}-ort{ort.__version__}-{tensorrt_key()}"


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
    if not have:
        raise AscswError(f"{bundle.path} has no ONNX artifact; re-export it with --formats onnx")
    if precision != "auto":
        if precision not in have:
            raise AscswError(f"{bundle.path} has no {precision} ONNX model; it has: {', '.join(have)}")
        return precision
    if first_provider == "TensorrtExecutionProvider":
        order = ("int8", "fp32") if "int8" in have and bundle.manifest.int8_activations == "int8_symmetric" \
            else ("fp32",)
    elif first_provider == "CUDAExecutionProvider":
        order = ("fp16", "fp32")
    else:
        order = ("int8", "fp32")
    return next((p for p in order if p in have), have[0])


class Segmenter:
    """Open a bundle once; call :meth:`segment` per frame.

    ``backend``: "auto" (onnxruntime with GPU providers; else OpenVINO when installed; else onnxruntime),
    "onnxruntime" or "openvino". ``inference_precision`` (OpenVINO): "auto" (what OpenVINO picks: bf16 on CPUs
    with AMX), "f32" or "bf16"; a precision the bundle's parity record shows failing is refused.
    """

    def __init__(self, bundle: Union[str, Path, Bundle], precision: str = "auto",
                 providers: Optional[Sequence[str]] = None, threads: Optional[int] = None,
                 engine_cache: Optional[str] = None, model_file: Optional[str] = None, spin: bool = False,
                 expect_sha256: Optional[str] = None, backend: str = "auto", inference_precision: str = "auto"):
        from ascsw.runtime.engines import OnnxruntimeEngine, OpenVinoEngine, choose_backend
        from ascsw.runtime.limits import check_threads
        from ascsw.runtime.sessions import available_providers

        if precision not in PRECISION_CHOICES:
            raise AscswError(f"precision {precision!r} is not one of {', '.join(PRECISION_CHOICES)}")
        check_threads(threads)
        self.bundle = bundle if isinstance(bundle, Bundle) else Bundle(bundle, expect_sha256=expect_sha256)
        available = available_providers()
        self.backend = choose_backend(backend, providers, available)
        chosen = choose_providers(available, providers) if self.backend == "onnxruntime" else ["CPUExecutionProvider"]
        if model_file is None:
            self.precision = pick_precision(self.bundle, precision, chosen[0])
            artifact = self.bundle.artifact("onnx", self.precision)
        else:
            artifact = next((a for a in self.bundle.artifacts if a.file == model_file and a.format == "onnx"), None)
            if artifact is None:
                raise AscswError(f"{self.bundle.path}: {model_file} is not an ONNX artifact of this bundle")
            self.precision = artifact.precision
        model, external = self.bundle.read_artifact(artifact)
        name = f"{self.bundle.path}/{artifact.file}"
        self.metadata: ModelMetadata = read_onnx_metadata(model, name, artifact.precision)
        check_graph_interface(model, self.metadata, name)
        self.engine_cache: Optional[str] = None
        trt_cache = None
        if self.backend == "openvino":
            inference_precision = refuse_failed_precision(artifact, inference_precision)
            self.engine = OpenVinoEngine(model, name, threads, external, self.precision, inference_precision,
                                         frame_processing(self.metadata))
        else:
            specs: List[Any] = []
            for p in chosen:
                if p == "TensorrtExecutionProvider":
                    from ascsw.runtime.engine_cache import EngineCache

                    self.engine_cache = engine_cache or str(engine_cache_dir(model, self.precision, self.metadata.input_size))
                    trt_cache = EngineCache(Path(self.engine_cache), hashlib.sha256(model).hexdigest())
                    trt_cache.prepare()  # only engines this runtime built from these bytes are left to load
                specs.append((p, provider_options(p, self.precision, self.engine_cache)))
            self.engine = OnnxruntimeEngine(model, name, specs, threads, spin, external, self.precision)
            if trt_cache is not None:
                trt_cache.record()  # what TensorRT just built (or kept) is vouched for, for the next session
        self.session_create_s = self.engine.create_s
        self.providers = self.engine.providers
        self.inference_precision = self.engine.inference_precision
        check_graph_matches(self.engine.input_shape, self.metadata, name)
        self.model_file = artifact.file
        self.frames = FramePath(self.engine, self.metadata, name)
        self.preprocess = self.frames.preprocess
        self.cable_channel = self.metadata.cable_channel
        self.threshold_score = self.frames.threshold_score

    def describe(self) -> str:
        return f"{self.model_file} ({self.precision}) on {self.engine.describe()}"

    def infer(self, x: np.ndarray) -> np.ndarray:
        """Logits of a normalised (1, 3, h, w) tensor (the network alone, as parity's model check runs it)."""
        return checked_logits(self.engine.infer(x), self.metadata, self.frames.name)

    def score(self, rgb: np.ndarray) -> np.ndarray:
        """(h, w) cable score at the network's resolution (see preprocess.cable_score)."""
        logits, _ = self.frames.run(self.frames.prepare(rgb))
        return cable_score(logits, self.cable_channel)

    def segment(self, rgb: np.ndarray) -> np.ndarray:
        """uint8 {0, 255} cable mask at the frame's resolution."""
        return self.segment_timed(rgb)[0]

    def segment_timed(self, rgb: np.ndarray) -> Tuple[np.ndarray, Dict[str, float]]:
        t0 = time.perf_counter()
        feed = self.frames.prepare(rgb)
        t1 = time.perf_counter()
        logits, net_mask = self.frames.run(feed, rgb.shape[:2])
        t2 = time.perf_counter()
        mask = self.frames.mask(logits, net_mask, rgb.shape[:2])
        t3 = time.perf_counter()
        return mask, {"preprocess": (t1 - t0) * 1e3, "inference": (t2 - t1) * 1e3, "resize_back": (t3 - t2) * 1e3}


def frame_processing(meta: ModelMetadata):
    """What an OpenVINO engine folds into its compiled model for this metadata (None: the numpy path). Letterbox
    stays on the numpy path: its padding is the mean colour after normalisation, which a uint8 frame cannot hold."""
    from ascsw.runtime.engines import FrameProcessing

    if meta.resize != "stretch":
        return None
    return FrameProcessing(meta.input_size, meta.mean, meta.std, meta.colour_order, meta.cable_channel,
                           score_threshold(meta.threshold))


class FramePath:
    """A camera frame's way through an engine, shared by the Segmenter and parity's check of it.

    Engines that fold the preprocessing in (OpenVINO) take the uint8 frame itself, resized with OpenCV on
    uint8 only when the camera's size is not the network's (so one compiled model serves every camera mode), and
    give the mask at the network's resolution from the same graph; the others get the float tensor from
    :class:`Preprocessor`. The mask is the network's own where the frame is the network's size; otherwise the
    score is resized bilinearly and thresholded (``Preprocessor.mask``), as before."""

    def __init__(self, engine: Any, meta: ModelMetadata, name: str = "the model"):
        self.engine, self.meta, self.name = engine, meta, name
        self.preprocess = Preprocessor.from_metadata(meta)
        self.folded = getattr(engine, "frames", None) is not None
        self.threshold_score = score_threshold(meta.threshold)
        self._tensor: Optional[np.ndarray] = None  # the float path's input, reused frame after frame

    def prepare(self, rgb: np.ndarray) -> np.ndarray:
        """What the engine takes: a uint8 (1, h, w, 3) frame at the network's size, or the normalised tensor
        (in a buffer this path reuses: valid until the next call)."""
        if self.folded:
            return self.preprocess.frame(rgb)
        if self._tensor is None:
            self._tensor = np.empty((1, 3) + self.preprocess.size, np.float32)
        return self.preprocess(rgb, out=self._tensor)

    def run(self, feed: np.ndarray, frame_hw: Optional[Tuple[int, int]] = None
            ) -> Tuple[Optional[np.ndarray], Optional[np.ndarray]]:
        """(logits, the mask at the network's resolution or None), in the engine's buffers. Given the frame's
        size, and where that is the size of the engine's own mask, only the mask is made: (None, mask)."""
        if self.folded:
            if frame_hw is not None and getattr(self.engine, "mask_hw", None) == tuple(frame_hw):
                return None, self.engine.infer_mask(feed)
            logits, mask = self.engine.infer_frame(feed)
            return checked_logits(logits, self.meta, self.name), mask
        return checked_logits(self.engine.infer(feed, copy=False), self.meta, self.name), None

    def mask(self, logits: Optional[np.ndarray], net_mask: Optional[np.ndarray],
             frame_hw: Tuple[int, int]) -> np.ndarray:
        """uint8 {0, 255} mask at the frame's resolution, the caller's own array."""
        if logits is None:  # the mask-only run: the network's mask is at the frame's size
            return net_mask.copy()  # the engine's buffer is overwritten by the next frame
        same_size = tuple(frame_hw) == tuple(logits.shape[2:])
        if net_mask is not None and same_size:
            return net_mask.copy()
        if same_size and self.meta.resize == "stretch":  # nothing to crop or resize
            return mask_from_logits(logits, self.meta.cable_channel, self.threshold_score)
        return self.preprocess.mask(cable_score(logits, self.meta.cable_channel), frame_hw, self.threshold_score)

    def preprocessed(self, rgb: np.ndarray) -> np.ndarray:
        """The normalised tensor the network receives for ``rgb`` on this path (parity compares it)."""
        feed = self.prepare(rgb)
        return self.engine.preprocessed(feed) if self.folded else feed.copy()


def refuse_failed_precision(artifact, inference_precision: str) -> str:
    """An OpenVINO inference precision the bundle's parity shows failing is not used: 'auto' falls back to f32,
    an explicit request is refused."""
    failed = artifact.parity.failed_inference_precisions("openvino")
    if inference_precision == "auto":
        from ascsw.runtime.sessions import openvino_default_precision

        if openvino_default_precision() in failed:
            return "f32"
        return inference_precision
    if inference_precision in failed:
        raise AscswError(f"{artifact.file} failed its parity check on OpenVINO in {inference_precision} (see the "
                         "bundle's parity/parity.md); use inference_precision='f32' or the onnxruntime backend")
    return inference_precision
