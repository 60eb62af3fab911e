"""The one place inference sessions are made: onnxruntime (runtime, export parity, int8 checks, verify) and
OpenVINO (the CPU backend, when installed).

Sessions are made from bytes the caller has already checked (never from a path it could re-open after the
check), with the threading the runtime wants: workers do not spin after a run, because spinning steals the cores
the SW filter and the projector need right after inference. A model that names external-data files gets
exactly the checked bytes of those files in a private folder, since a model loaded from bytes would otherwise
read them from the working directory.
"""
from __future__ import annotations

import contextlib
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

from ascsw.errors import AscswError

ProviderSpec = Union[str, Tuple[str, Dict[str, Any]]]


def session_options(threads: Optional[int] = None, spin: bool = False, optimized_model_path: Optional[str] = None,
                    profile_prefix: Optional[str] = None):
    """``optimized_model_path``: also write the graph onnxruntime runs after its optimisation there;
    ``profile_prefix``: onnxruntime's per-node profiling, into files with that prefix (benchmarks)."""
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads:
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    opts.log_severity_level = 3
    if not spin:
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
    if optimized_model_path:
        opts.optimized_model_filepath = optimized_model_path
    if profile_prefix:
        opts.enable_profiling = True
        opts.profile_file_prefix = profile_prefix
    return opts


@contextlib.contextmanager
def checked_model_file(model: bytes, name: str, external: Optional[Dict[str, bytes]]) -> Iterator[Optional[Path]]:
    """None for a self-contained model (load it from its bytes); else a private folder's copy of the model and
    exactly the external-data files it names, each from the checked bytes. Refuses a name it was not given, and
    any name that would land outside the private folder (every file is written through
    :func:`ascsw.runtime.paths.confined`). onnxruntime and OpenVINO both refuse locations that climb out of the
    model's folder, so such a name is refused here before anything is written."""
    from ascsw.runtime.onnx_proto import external_data_locations
    from ascsw.runtime.paths import confined

    wanted = external_data_locations(model, name)
    given = dict(external or {})
    missing = [w for w in wanted if w not in given]
    if missing:
        raise AscswError(f"{name} loads weights from {', '.join(missing)}, which the bundle's manifest does not list "
                         "for it; such a file cannot be checked and is refused (re-export the bundle)")
    if not wanted:
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="ascsw-model-") as private:
        targets = {w: confined(private, w, f"{name}: external data") for w in wanted}  # all checked before any write
        path = Path(private) / "model.onnx"
        if path in targets.values():
            raise AscswError(f"{name} names model.onnx, its own private copy, as its external data; refused")
        for location, target in targets.items():
            target.parent.mkdir(parents=True, exist_ok=True)
            target.write_bytes(given[location])
        path.write_bytes(model)
        yield path


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    return (text.splitlines()[0] if text else type(exc).__name__)[:300]


def create_session(model: bytes, name: str, providers: Sequence[ProviderSpec] = ("CPUExecutionProvider",),
                   threads: Optional[int] = None, spin: bool = False, external: Optional[Dict[str, bytes]] = None,
                   optimized_model_path: Optional[str] = None,
                   profile_prefix: Optional[str] = None) -> Tuple[Any, float]:
    """(onnxruntime InferenceSession, seconds to create it) for checked model bytes; ``external`` maps each
    external-data location the model names to its checked bytes. Load failures become one AscswError."""
    import onnxruntime as ort

    opts = session_options(threads, spin, optimized_model_path, profile_prefix)
    t0 = time.perf_counter()
    with checked_model_file(model, name, external) as path:
        try:
            session = ort.InferenceSession(str(path) if path else model, opts, providers=list(providers))
        except Exception as exc:  # onnxruntime raises its own types (Fail, InvalidGraph, ...) for unusable models
            raise AscswError(f"onnxruntime cannot load {name}: {_first_line(exc)}") from None
    return session, time.perf_counter() - t0


def available_providers() -> List[str]:
    import onnxruntime as ort

    return list(ort.get_available_providers())


def openvino_available() -> bool:
    try:
        import openvino  # noqa: F401
    except ImportError:
        return False
    return True


def create_openvino(model: bytes, name: str, threads: Optional[int], inference_precision: Optional[str],
                    external: Optional[Dict[str, bytes]] = None,
                    prepare: Optional[Callable[[Any], Any]] = None,
                    extra_config: Optional[Dict[str, Any]] = None) -> Tuple[Any, float]:
    """(OpenVINO CompiledModel on the CPU, seconds to compile it). Latency hint and a fixed thread count, as the
    onnxruntime path has; ``inference_precision`` 'f32' or 'bf16' (None: what OpenVINO picks for this CPU);
    ``prepare`` rewrites the read model before it is compiled (the runtime folds its pre/post-processing in);
    ``extra_config``: further CPU plugin settings (a benchmark's per-node counters, PERF_COUNT)."""
    import io

    try:
        import openvino as ov
    except ImportError:
        raise AscswError("the OpenVINO backend needs the [openvino] extra: pip install 'ascsw[openvino]'") from None
    config: Dict[str, Any] = {"PERFORMANCE_HINT": "LATENCY"}
    if threads:
        config["INFERENCE_NUM_THREADS"] = int(threads)
    if inference_precision:
        config["INFERENCE_PRECISION_HINT"] = inference_precision
    config.update(extra_config or {})
    t0 = time.perf_counter()
    with checked_model_file(model, name, external) as path:
        try:
            core = ov.Core()
            graph = core.read_model(str(path)) if path else ov.convert_model(io.BytesIO(model))
            if prepare is not None:
                graph = prepare(graph)
            compiled = core.compile_model(graph, "CPU", config)
        except Exception as exc:  # OpenVINO raises RuntimeError and friends for models it cannot take
            raise AscswError(f"OpenVINO cannot load {name}: {_first_line(exc)}") from None
    return compiled, time.perf_counter() - t0


def openvino_default_precision() -> str:
    """What OpenVINO's CPU plugin computes fp32 graphs in by default here: bf16 where the CPU has AMX or
    AVX-512 BF16 and the plugin enables it, else f32."""
    import openvino as ov

    hint = str(ov.Core().get_property("CPU", "INFERENCE_PRECISION_HINT")).lower()
    return "bf16" if "bf16" in hint or "bfloat16" in hint else "f32"
