"""What machine this is: a Jetson named by a profile (device tree / L4T release), or a host, with its state."""
from __future__ import annotations

import os
import platform
import shutil
import subprocess
from pathlib import Path
from typing import Any, Dict, Optional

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


def memory_gb() -> Optional[float]:
    for line in _read("/proc/meminfo").splitlines():
        if line.startswith("MemTotal:"):
            return round(int(line.split()[1]) / 1024 / 1024, 1)
    return None


def host_info() -> Dict[str, Any]:
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "memory_gb": memory_gb(), "machine": platform.machine(),
            "platform": platform.platform(), "python": platform.python_version()}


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
