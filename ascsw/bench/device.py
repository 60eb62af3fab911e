"""What machine this is: a Jetson named by a profile (device tree / L4T release), or a host, with its state."""
from __future__ import annotations

import os
import platform
import shutil
import subprocess
from pathlib import Path
from typing import Any, Dict, Optional, Set

from ascsw.profiles.profile import Profile


def _read(path: str) -> str:
    try:
        return Path(path).read_text(errors="replace").replace("\x00", "").strip()
    except OSError:
        return ""


def _run(cmd) -> str:
    if shutil.which(cmd[0]) is None:
        return ""
    try:
        return subprocess.run(cmd, capture_output=True, text=True, timeout=5).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def cpu_model() -> str:
    for line in _read("/proc/cpuinfo").splitlines():
        if line.lower().startswith(("model name", "hardware")):
            return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


# The instruction sets that int8 and bf16 inference speed depend on, as /proc/cpuinfo spells them and as vendors
# name them. Without VNNI (AVX-512 or AVX-VNNI) the int8 kernels of onnxruntime and oneDNN (under OpenVINO) multiply
# with VPMADDUBSW, slower and with 16-bit sums that can saturate (onnxruntime's quantization guide, oneDNN's "Nuances
# of int8 computations"); AMX is what Sapphire Rapids adds. ARM: the dot-product and int8 matrix extensions (the Orin's
# Cortex-A78AE has the dot product, the TX1's Cortex-A57 neither).
INSTRUCTION_SETS = (("avx2", "AVX2"), ("avx512f", "AVX-512"), ("avx512_vnni", "AVX-512 VNNI"), ("avx_vnni", "AVX-VNNI"),
                    ("avx512_bf16", "AVX-512 BF16"), ("amx_int8", "AMX"), ("asimddp", "NEON dot product"),
                    ("i8mm", "I8MM"))


def _first_processor() -> Dict[str, str]:
    """The fields of /proc/cpuinfo's first processor block, keys in lower case (x86 writes ``flags``, ARM
    ``Features``)."""
    fields: Dict[str, str] = {}
    for line in _read("/proc/cpuinfo").splitlines():
        key, colon, value = line.partition(":")
        key = key.strip().lower()
        if not key and fields:
            break  # the blank line that ends the block
        if colon and key not in fields:
            fields[key] = value.strip()
    return fields


def cpu_flags() -> Set[str]:
    """The first processor's feature flags."""
    fields = _first_processor()
    return set((fields.get("flags") or fields.get("features") or "").split())


def cpu_isa() -> str:
    """The int8-relevant instruction sets this CPU has, e.g. ``AVX2, no VNNI`` or ``AVX2, AVX-512, AVX-512 VNNI, AMX``:
    two CPUs with the same model name (a cloud's "AMD EPYC", "Intel Xeon Processor") can differ here, and int8
    latency and parity differ with them. Empty where /proc/cpuinfo gives no flags."""
    flags = cpu_flags()
    have = [name for flag, name in INSTRUCTION_SETS if flag in flags]
    if "avx2" in flags and not flags & {"avx512_vnni", "avx_vnni"}:
        have.append("no VNNI")
    return ", ".join(have)


def cpu_id() -> str:
    """x86 family and model numbers (``family 25 model 1``), which tell CPU generations apart where the model name
    does not; empty elsewhere."""
    fields = _first_processor()
    if "cpu family" not in fields or not fields.get("model", "").isdigit():
        return ""
    return f"family {fields['cpu family']} model {fields['model']}"


def host_label(host: Dict[str, Any]) -> str:
    """The CPU as reports name it: model name, then family/model and instruction sets where known."""
    detail = "; ".join(v for v in (host.get("cpu_id"), host.get("isa")) if v)
    return f"{host['cpu']} ({detail})" if detail else str(host["cpu"])


def memory_gb() -> Optional[float]:
    for line in _read("/proc/meminfo").splitlines():
        if line.startswith("MemTotal:"):
            return round(int(line.split()[1]) / 1024 / 1024, 1)
    return None


def host_info() -> Dict[str, Any]:
    return {"cpu": cpu_model(), "cpu_id": cpu_id(), "isa": cpu_isa(), "cores": os.cpu_count(), "memory_gb": memory_gb(),
            "machine": platform.machine(), "platform": platform.platform(), "python": platform.python_version()}


def jetson_state() -> Dict[str, Any]:
    """Device model, L4T release, power mode and whether clocks look pinned (jetson_clocks)."""
    model = _read("/proc/device-tree/model")
    release = _read("/etc/nv_tegra_release")
    state: Dict[str, Any] = {"model": model, "l4t": release.splitlines()[0] if release else ""}
    if not model and not release:
        return state
    state["nvpmodel"] = _run(["nvpmodel", "-q"]).replace("\n", "; ")
    show = _run(["jetson_clocks", "--show"])
    state["clocks"] = show.splitlines()[:6]
    # jetson_clocks pins the GPU: MinFreq == MaxFreq == CurrentFreq in its --show output
    gpu = next((line for line in show.splitlines() if "GPU" in line and "MinFreq" in line), "")
    parts = dict(p.split("=", 1) for p in gpu.split() if "=" in p)
    state["clocks_pinned"] = bool(parts) and parts.get("MinFreq") == parts.get("MaxFreq")
    return state


def matches(profile: Profile, state: Dict[str, Any]) -> bool:
    """Is this the device the profile names? Its `detect` strings are matched against the device-tree model."""
    model = state.get("model", "")
    return bool(model) and any(k in model for k in profile.detect)
