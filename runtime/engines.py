"""Inference engines behind Segmenter: onnxruntime (CPU, CUDA, TensorRT providers) and OpenVINO (CPU).

An engine takes checked model bytes and offers ``infer(x) -> logits`` plus what a report needs: backend,
device, the precision it really computes in, providers, input shape and session creation time. Which engine
``backend="auto"`` picks: onnxruntime whenever a GPU provider (TensorRT, CUDA) is available or providers are
requested, else OpenVINO when it is installed (the faster CPU path, measured in benchmarks/results/backends.md),
else onnxruntime.
"""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ascsw.errors import AscswError
from ascsw.runtime.contract import BACKEND_CHOICES

OPENVINO_PRECISIONS = ("auto", "f32", "bf16")
GPU_PROVIDERS = ("TensorrtExecutionProvider", "CUDAExecutionProvider")


def choose_backend(backend: str, providers: Optional[Sequence[str]], available: Sequence[str]) -> str:
    from ascsw.runtime.sessions import openvino_available

    if backend not in BACKEND_CHOICES:
        raise AscswError(f"backend {backend!r} is not one of {', '.join(BACKEND_CHOICES)}")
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
        self.threads = threads
        self.providers = self.session.get_providers()
        self.device = "GPU" if self.providers[0] in GPU_PROVIDERS else "CPU"
        self.inference_precision = "fp16" if (self.providers[0] == "TensorrtExecutionProvider" and precision == "fp32") \
            else precision
        self.input_name = self.session.get_inputs()[0].name
        self.output_name = self.session.get_outputs()[0].name
        self.input_shape = list(self.session.get_inputs()[0].shape)
        # On the CPU with a static output, the output is bound once to a buffer of our own (IOBinding): no
        # allocation per frame, and the input is read in place.
        shape = self.session.get_outputs()[0].shape
        self._binding: Any = None
        if self.providers[0] == "CPUExecutionProvider" and all(isinstance(d, int) for d in shape) \
                and self.session.get_outputs()[0].type == "tensor(float)":
            self._out = np.empty(shape, np.float32)
            self._binding = self.session.io_binding()
            self._binding.bind_output(self.output_name, "cpu", 0, np.float32, list(shape), self._out.ctypes.data)

    def infer(self, x: np.ndarray, copy: bool = True) -> np.ndarray:
        """Logits of a normalised (1, 3, h, w) float32 tensor. ``copy=False`` may return the engine's own output
        buffer, which the next call overwrites."""
        if self._binding is None or x.dtype != np.float32 or not x.flags.c_contiguous:
            return self.session.run([self.output_name], {self.input_name: x})[0]
        self._binding.bind_cpu_input(self.input_name, x)
        self.session.run_with_iobinding(self._binding)
        return self._out.copy() if copy else self._out

    def describe(self) -> str:
        return f"onnxruntime on {', '.join(self.providers)}"


def _opset():
    """The OpenVINO operation set used to extend a graph (opset8 has every op needed; its module moved in 2024)."""
    try:
        import openvino.opset8 as ops
    except ImportError:  # OpenVINO 2023.x
        import openvino.runtime.opset8 as ops  # type: ignore
    return ops


class FrameProcessing:
    """What an engine may fold into its compiled model: the frame's layout, colour order and mean/std (uint8
    (1, h, w, 3) frames in at the network's size), and the cable mask at the network's resolution out beside the
    logits (uint8 {0, 255}: score > threshold, the same float32 comparison as the runtime's numpy path)."""

    def __init__(self, input_size: Sequence[int], mean: Sequence[float], std: Sequence[float], colour_order: str,
                 cable_channel: int, threshold_score: float):
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.mean, self.std = [float(v) for v in mean], [float(v) for v in std]
        self.colour_order, self.cable_channel = colour_order, int(cable_channel)
        self.threshold_score = float(threshold_score)
        # the float32 constants of the normalisation (p - mean_255) * inverse_std_255, as the graph holds them
        self.mean_255 = np.float32([255.0 * v for v in self.mean]).reshape(1, 1, 1, 3)
        self.inverse_std_255 = np.float32([1.0 / (255.0 * v) for v in self.std]).reshape(1, 1, 1, 3)

    def frame_input(self, name: str = "frame", size: Optional[Tuple[Any, Any]] = None) -> Tuple[Any, Any]:
        """(a uint8 (1, h, w, 3) RGB frame parameter, the model's normalised (1, 3, h, w) float32 input made from
        it): (p - 255 mean) * (1 / (255 std)), channels in the model's colour order (the CPU plugin makes the two
        one multiply-add, as it did PrePostProcessor's steps: tests/runtime/test_openvino.py compares the logits).

        Written as graph operations in the frame's NHWC layout with the transpose last, rather than with
        OpenVINO's PrePostProcessor: that put its transpose first and the CPU plugin then reordered the normalised
        tensor back to NHWC for the first convolution (three passes over the frame); here the plugin folds the
        transpose into that reorder. About 1.1 ms less per 480x640 frame on the 2-core Skylake-SP Xeon, the same values
        (benchmarks/results/folded_graph.md)."""
        import openvino as ov

        ops = _opset()
        h, w = size or self.input_size
        frame = ops.parameter(ov.PartialShape([1, h, w, 3]), ov.Type.u8, name=name)
        x = frame.output(0)
        if self.colour_order == "bgr":
            x = ops.gather(x, ops.constant(np.int64([2, 1, 0])), ops.constant(np.int64(3))).output(0)
        x = ops.convert(x, ov.Type.f32)
        x = ops.multiply(ops.subtract(x, ops.constant(self.mean_255)), ops.constant(self.inverse_std_255))
        return frame, ops.transpose(x, ops.constant(np.int64([0, 3, 1, 2])))

    def fold_input(self, graph: Any) -> Any:
        """``graph`` taking uint8 NHWC RGB frames (:meth:`frame_input`) instead of its normalised NCHW input, at the
        graph's own height and width (a graph that disagrees with its metadata is then refused by name, not by a
        shape error inside OpenVINO)."""
        (parameter,) = graph.get_parameters()
        shape = parameter.get_partial_shape()
        frame, normalised = self.frame_input(parameter.get_friendly_name(), (shape[2], shape[3]))
        for consumer in list(parameter.output(0).get_target_inputs()):
            consumer.replace_source_output(normalised.output(0))
        graph.replace_parameter(0, frame)
        graph.validate_nodes_and_infer_types()
        return graph

    def mask_of(self, logits: Any) -> Optional[Any]:
        """The uint8 {0, 255} mask node of a 1- or 2-channel logits output (None for more channels: a softmax,
        whose mask is made from the logits outside the graph)."""
        ops = _opset()
        channels = logits.get_partial_shape()[1]
        if not channels.is_static or channels.get_length() not in (1, 2):
            return None
        if channels.get_length() == 1:
            score = logits
        else:
            # The cable channel minus the other as one multiply-and-sum over the channels: x * +-1 is exact and a
            # sum of two terms is rounded once, so this is the subtraction's float32 value. A Split and a Subtract
            # cost 2.3 ms more at 480x640 on the Skylake-SP Xeon (the plugin has only a reference Split for the
            # channels of its NHWC layout); a 1x1 convolution would be cheaper still, but where the CPU infers in
            # bf16 its plugin runs convolutions in bf16 and keeps only the graph's tail after the last one in f32
            # (Graph::EnforceInferencePrecision in openvino's src/plugins/intel_cpu/src/graph.cpp)
            weights = np.full((1, 2, 1, 1), -1.0, np.float32)
            weights[0, self.cable_channel] = 1.0
            score = ops.reduce_sum(ops.multiply(logits, ops.constant(weights)), ops.constant(np.int64([1])), True)
        cable = ops.greater(score, ops.constant(np.float32(self.threshold_score)))
        return ops.select(cable, ops.constant(np.uint8(255)), ops.constant(np.uint8(0)))

    def __call__(self, graph: Any) -> Any:
        """The model with the frame's preprocessing folded in and, for 1- or 2-channel outputs, a mask output."""
        graph = self.fold_input(graph)
        mask = self.mask_of(graph.get_results()[0].input_value(0))
        if mask is not None:
            graph.add_outputs([mask.output(0)])
        return graph

    def mask_only(self, graph: Any) -> Any:
        """The same graph with the mask as its only output, for frames at the network's size. Without the logits
        as an output OpenVINO need not write them out (2.4 MB of float32 at 480x640): 0.4-0.7 ms of a 22 ms frame
        on the 2-core Xeon, the two models interleaved in one process. It costs a second compilation and ~50 MB."""
        import openvino as ov

        graph = self(graph)
        results = graph.get_results()
        if len(results) != 2:
            return graph
        return ov.Model([results[1]], graph.get_parameters(), graph.get_friendly_name())

    def identity(self) -> Any:
        """A model that is only the folded preprocessing: what the network receives, for parity's check."""
        import openvino as ov

        frame, normalised = self.frame_input()
        return ov.Model([_opset().result(normalised)], [frame], "preprocessing")


class OpenVinoEngine:
    backend = "openvino"

    def __init__(self, model: bytes, name: str, threads: Optional[int], external: Optional[Dict[str, bytes]],
                 precision: str, inference_precision: str = "auto", frames: Optional[FrameProcessing] = None):
        """``frames``: fold the frame's preprocessing and the mask into the compiled model (:meth:`infer_frame`);
        :meth:`infer` on normalised tensors then compiles the plain model on first use."""
        from ascsw.runtime.sessions import create_openvino

        if inference_precision not in OPENVINO_PRECISIONS:
            raise AscswError(f"OpenVINO inference precision {inference_precision!r} is not one of "
                             f"{', '.join(OPENVINO_PRECISIONS)}")
        hint = None if inference_precision == "auto" else inference_precision
        self.threads, self.hint, self.frames = threads, hint, frames
        self._source = (model, name, external)
        self.compiled, self.create_s = create_openvino(model, name, threads, hint, external, frames)
        self.request = self.compiled.create_infer_request()
        self.folds_mask = frames is not None and len(self.compiled.outputs) == 2
        # Frames at the network's size need only the mask: a second compiled model without the logits output,
        # made now (not on the first frame, which a live node would see as a 1-2 s stall)
        self._mask_request: Any = None
        self.mask_hw: Optional[Tuple[int, int]] = None
        if self.folds_mask:
            masked, mask_s = create_openvino(model, name, threads, hint, external, frames.mask_only)
            self._mask_request = masked.create_infer_request()
            self.create_s += mask_s
            shape = masked.outputs[0].get_partial_shape()
            self.mask_hw = (shape[2].get_length(), shape[3].get_length()) if shape.is_static else None
        self._tensor_request: Any = None
        self._identity: Any = None
        self.providers = ["OpenVINO CPU"]
        self.device = "CPU"
        hinted = str(self.compiled.get_property("INFERENCE_PRECISION_HINT")).lower()
        self.compute = "bf16" if "bf16" in hinted or "bfloat16" in hinted else "f32"
        self.kernels = self._conv_precisions()
        # what the convolutions really run in: u8/i8 kernels for a QDQ artifact, else the floating hint
        self.inference_precision = "int8" if any(k in ("u8", "i8") for k in self.kernels) else self.compute
        shape = self.compiled.inputs[0].get_partial_shape()
        shape = [d.get_length() if d.is_static else "?" for d in shape]
        self.input_shape = [shape[0], shape[3], shape[1], shape[2]] if frames is not None else shape  # as NCHW

    def _conv_precisions(self) -> Dict[str, int]:
        counts: Dict[str, int] = {}
        for op in self.compiled.get_runtime_model().get_ordered_ops():
            info = op.get_rt_info()
            if "layerType" in info and info["layerType"].astype(str) == "Convolution" and "runtimePrecision" in info:
                p = info["runtimePrecision"].astype(str)
                counts[p] = counts.get(p, 0) + 1
        return counts

    def infer(self, x: np.ndarray, copy: bool = True) -> np.ndarray:
        """Logits of a normalised (1, 3, h, w) float32 tensor. ``copy=False`` returns OpenVINO's own output buffer,
        which the next call overwrites."""
        request = self.request if self.frames is None else self._plain_request()
        request.infer({0: x}, share_inputs=True, share_outputs=True)  # the outputs are read from the tensor below
        out = request.get_output_tensor(0).data
        return out.copy() if copy else out

    def infer_frame(self, frame: np.ndarray) -> Tuple[np.ndarray, Optional[np.ndarray]]:
        """(logits, mask or None) of a uint8 (1, h, w, 3) RGB frame at the network's size, read in place (shared
        memory) and answered in OpenVINO's own buffers, which the next call overwrites."""
        # share_outputs: infer() would otherwise copy every output (2.4 MB of logits at 480x640) into the dict it
        # returns, which nothing reads
        self.request.infer({0: frame}, share_inputs=True, share_outputs=True)
        logits = self.request.get_output_tensor(0).data
        return logits, (self.request.get_output_tensor(1).data[0, 0] if self.folds_mask else None)

    def infer_mask(self, frame: np.ndarray) -> np.ndarray:
        """The (h, w) uint8 mask alone of a frame at the network's size (:attr:`mask_hw`), from the mask-only
        model, in OpenVINO's buffer (overwritten by the next call)."""
        self._mask_request.infer({0: frame}, share_inputs=True, share_outputs=True)
        return self._mask_request.get_output_tensor(0).data[0, 0]

    def preprocessed(self, frame: np.ndarray) -> np.ndarray:
        """The normalised tensor the folded preprocessing hands the network for ``frame`` (parity checks it)."""
        if self._identity is None:
            import openvino as ov

            self._identity = ov.Core().compile_model(self.frames.identity(), "CPU").create_infer_request()
        self._identity.infer({0: frame})
        return self._identity.get_output_tensor(0).data.copy()

    def _plain_request(self) -> Any:
        if self._tensor_request is None:
            from ascsw.runtime.sessions import create_openvino

            model, name, external = self._source
            compiled, _ = create_openvino(model, name, self.threads, self.hint, external)
            self._tensor_request = compiled.create_infer_request()
        return self._tensor_request

    def describe(self) -> str:
        convs = ", ".join(f"{n} {p}" for p, n in sorted(self.kernels.items()))
        return f"OpenVINO CPU, {self.compute} (convolutions: {convs})"
