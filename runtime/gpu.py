"""What GPU and TensorRT an engine would be built for, so that cached engines are never reused across them."""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path


def _device_tree_model() -> str:
    try:
        return Path("/proc/device-tree/model").read_text(errors="replace").replace("\x00", "").strip()
    except OSError:
        return ""


def gpu_identity() -> str:
    """`<name>-sm<compute capability>` from nvidia-smi, else the Jetson's device-tree model, else 'nogpu'."""
    if shutil.which("nvidia-smi"):
        try:
            out = subprocess.run(["nvidia-smi", "--query-gpu=name,compute_cap", "--format=csv,noheader"],
                                 capture_output=True, text=True, timeout=5).stdout.strip().splitlines()
        except (OSError, subprocess.SubprocessError):
            out = []
        if out and "," in out[0]:
            name, cap = (p.strip() for p in out[0].split(",", 1))
            return f"{name}-sm{cap}"
    return _device_tree_model() or "nogpu"


def tensorrt_version() -> str:
    try:
        import tensorrt  # the Python bindings, where installed

        return str(tensorrt.__version__)
    except ImportError:
        pass
    for lib in ("/usr/lib/aarch64-linux-gnu", "/usr/lib/x86_64-linux-gnu"):  # libnvinfer.so.MAJOR.MINOR.PATCH
        found = sorted(Path(lib).glob("libnvinfer.so.*.*.*")) if Path(lib).is_dir() else []
        if found:
            return found[-1].name.split(".so.", 1)[1]
    return "unknown"


def tensorrt_key() -> str:
    """A file-name-safe key of the GPU and TensorRT version (the two an engine is bound to)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "_", f"{gpu_identity()}-trt{tensorrt_version()}")[:120]
