"""Shared helpers for the benchmark scripts: machine description, stats, result files."""
import datetime
import json
import os
import platform
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"


def machine():
    import onnxruntime

    from ascsw.bench.device import host_info

    info = host_info()
    info.update(onnxruntime=onnxruntime.__version__, numpy=np.__version__, date=datetime.date.today().isoformat(),
                load_average=os.getloadavg() if hasattr(os, "getloadavg") else None, python=platform.python_version())
    try:
        import torch

        info["torch"] = torch.__version__
    except ImportError:
        pass
    return info


def stats(samples_s):
    a = np.asarray(samples_s) * 1e3
    return {"p50": round(float(np.median(a)), 4), "p90": round(float(np.percentile(a, 90)), 4),
            "p99": round(float(np.percentile(a, 99)), 4), "mean": round(float(a.mean()), 4), "n": int(a.size)}


def save(name, payload, markdown):
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(payload, indent=2))
    (RESULTS / f"{name}.md").write_text(markdown)
    print(markdown)
