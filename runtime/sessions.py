"""The one place onnxruntime sessions are made (runtime, export parity, int8 structure checks, verify).

Sessions are made from bytes the caller has already checked (never from a path it could re-open after the
check), with the threading the runtime wants: onnxruntime's workers do not spin after a run, because spinning
steals the cores the SW filter and the projector need right after inference. A model that names external-data
files gets exactly the checked bytes of those files in a private folder, since a model loaded from bytes would
otherwise read them from the working directory.
"""
from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

from ascsw.errors import AscswError

ProviderSpec = Union[str, Tuple[str, Dict[str, Any]]]


def session_options(threads: Optional[int] = None, spin: bool = False, optimized_model_path: Optional[str] = None):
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
    return opts


def create_session(model: bytes, name: str, providers: Sequence[ProviderSpec] = ("CPUExecutionProvider",),
                   threads: Optional[int] = None, spin: bool = False, external: Optional[Dict[str, bytes]] = None,
                   optimized_model_path: Optional[str] = None) -> Tuple[Any, float]:
    """(InferenceSession, seconds to create it) for checked model bytes; ``external`` maps each external-data
    location the model names to its checked bytes. Load failures become one AscswError naming ``name``."""
    import onnxruntime as ort

    from ascsw.runtime.onnx_external import external_data_locations

    wanted = external_data_locations(model, name)
    given = dict(external or {})
    missing = [w for w in wanted if w not in given]
    if missing:
        raise AscswError(f"{name} loads weights from {', '.join(missing)}, which the bundle's manifest does not list "
                         "for it; such a file cannot be checked and is refused (re-export the bundle)")
    opts = session_options(threads, spin, optimized_model_path)
    t0 = time.perf_counter()
    try:
        if wanted:
            with tempfile.TemporaryDirectory(prefix="ascsw-model-") as private:
                for location in wanted:
                    target = Path(private) / location
                    target.parent.mkdir(parents=True, exist_ok=True)
                    target.write_bytes(given[location])
                model_path = Path(private) / "model.onnx"
                model_path.write_bytes(model)
                session = ort.InferenceSession(str(model_path), opts, providers=list(providers))
        else:
            session = ort.InferenceSession(model, opts, providers=list(providers))
    except AscswError:
        raise
    except Exception as exc:  # onnxruntime raises its own types (Fail, InvalidGraph, ...) for unusable models
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise AscswError(f"onnxruntime cannot load {name}: {first[:300]}") from None
    return session, time.perf_counter() - t0


def available_providers() -> List[str]:
    import onnxruntime as ort

    return list(ort.get_available_providers())
