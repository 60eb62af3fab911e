"""Power on a Jetson: tegrastats sampled while a row is measured, mean and peak watts per rail, FPS per watt.

tegrastats prints one line per interval. Rails appear as ``NAME current/average``: with units on JetPack 5 and 6
(``VDD_IN 4345mW/4345mW VDD_CPU_GPU_CV 484mW/484mW VDD_SOC 1411mW/1411mW``, Orin), without on JetPack 4
(``VDD_IN 14025/14416 VDD_CPU 2209/2538 VDD_GPU 6854/6903``, TX1/TX2; ``POM_5V_IN 4520/4680`` on the Nano), in
milliwatts either way (NVIDIA L4T Development Guide, "tegrastats Utility"). The input rail is VDD_IN (POM_5V_IN
on the Nano): the whole module. GR3D_FREQ ``x%@f`` (``x%@[f,f]`` on Orin) gives the GPU clock, so a run whose
clock changed while it was measured can be flagged. Where tegrastats is absent, power is "not measured".
"""
from __future__ import annotations

import re
import shutil
import subprocess
import threading
from typing import Any, Dict, List, Optional

RAIL = re.compile(r"\b((?:VDD|POM|VIN)_[A-Z0-9_]+)\s+(\d+)(?:mW)?/(\d+)(?:mW)?")
GPU_FREQ = re.compile(r"GR3D_FREQ\s+\d+%@\[?([\d,]+)\]?")
EMC_FREQ = re.compile(r"EMC_FREQ\s+\d+%@(\d+)")
INPUT_RAILS = ("VDD_IN", "POM_5V_IN", "VIN_SYS_5V0")


def parse_line(line: str) -> Dict[str, Any]:
    """One tegrastats line -> {"rails_mw": {name: current mW}, "gpu_mhz": [..], "emc_mhz": int or None}."""
    rails = {m.group(1): int(m.group(2)) for m in RAIL.finditer(line)}
    g = GPU_FREQ.search(line)
    e = EMC_FREQ.search(line)
    return {"rails_mw": rails, "gpu_mhz": [int(v) for v in g.group(1).split(",") if v] if g else [],
            "emc_mhz": int(e.group(1)) if e else None}


def summarize(lines: List[str], fps: Optional[float] = None) -> Dict[str, Any]:
    """Mean and peak watts per rail over the samples, FPS per watt of the input rail, clock stability."""
    samples = [parse_line(line) for line in lines if line.strip()]
    samples = [s for s in samples if s["rails_mw"]]
    if not samples:
        return {"measured": False, "note": "not measured (no tegrastats samples with power rails)"}
    names = sorted({n for s in samples for n in s["rails_mw"]})
    rails = {}
    for n in names:
        vals = [s["rails_mw"][n] for s in samples if n in s["rails_mw"]]
        rails[n] = {"mean_w": sum(vals) / len(vals) / 1000.0, "peak_w": max(vals) / 1000.0}
    inp = next((n for n in INPUT_RAILS if n in rails), None)
    gpu = sorted({tuple(s["gpu_mhz"]) for s in samples if s["gpu_mhz"]})
    emc = sorted({s["emc_mhz"] for s in samples if s["emc_mhz"] is not None})
    out: Dict[str, Any] = {"measured": True, "samples": len(samples), "rails": rails, "input_rail": inp,
                           "gpu_mhz_seen": [list(g) for g in gpu], "emc_mhz_seen": emc,
                           "clocks_changed": len(gpu) > 1 or len(emc) > 1}
    if inp and fps:
        out["fps_per_watt"] = fps / rails[inp]["mean_w"]
    return out


class TegrastatsSampler:
    """``with TegrastatsSampler() as s: ...measure...``; then ``s.lines``. A no-op where tegrastats is absent."""

    def __init__(self, interval_ms: int = 100):
        self.interval_ms, self.lines, self.proc = interval_ms, [], None
        self._thread: Optional[threading.Thread] = None

    @staticmethod
    def available() -> bool:
        return shutil.which("tegrastats") is not None

    def __enter__(self) -> "TegrastatsSampler":
        if self.available():
            try:
                self.proc = subprocess.Popen(["tegrastats", "--interval", str(self.interval_ms)], stdout=subprocess.PIPE,
                                             stderr=subprocess.DEVNULL, text=True)
            except OSError:
                self.proc = None
            if self.proc is not None:
                self._thread = threading.Thread(target=self._read, daemon=True)
                self._thread.start()
        return self

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.strip())

    def __exit__(self, *exc: Any) -> None:
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
            if self._thread is not None:
                self._thread.join(timeout=2)
