"""Shared helpers for the benchmark scripts: machine description, stats, result files, and the two switches a test
run sets (``ASCSW_BENCH_QUICK=1``: a smoke run, ``ASCSW_BENCH_RESULTS=DIR``: where its results go)."""
import contextlib
import datetime
import json
import os
import platform
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results"  # the recorded results, inputs to some scripts


def quick() -> bool:
    """``ASCSW_BENCH_QUICK=1``: every code path of a script on a few frames and iterations, so that a test can run
    them all in minutes; its figures measure nothing and are never recorded."""
    return os.environ.get("ASCSW_BENCH_QUICK") == "1"


def sized(full, smoke):
    """``full`` in a real run, ``smoke`` in a quick one: the one place a script says how far quick mode cuts it."""
    return smoke if quick() else full


def results_dir() -> Path:
    """Where a script writes: ``$ASCSW_BENCH_RESULTS`` when set (a test's temporary folder), else
    benchmarks/results/. A quick run must name a folder, so that it cannot replace the recorded figures."""
    chosen = os.environ.get("ASCSW_BENCH_RESULTS")
    if quick() and not chosen:
        raise SystemExit("ASCSW_BENCH_QUICK=1 needs ASCSW_BENCH_RESULTS=DIR: a quick run's figures must not replace "
                         f"the recorded ones in {RESULTS}")
    out = Path(chosen) if chosen else RESULTS
    out.mkdir(parents=True, exist_ok=True)
    return out


def shipped(path: Path) -> Path:
    """Where a script that regenerates a file shipped in the package (the estimator's fit, the reference graphs)
    writes it: in place in a real run, beside the other results when ``$ASCSW_BENCH_RESULTS`` redirects them."""
    return results_dir() / path.name if os.environ.get("ASCSW_BENCH_RESULTS") else path


def default_bundle() -> Path:
    """The bundle a script measures when none is given: ``$ASCSW_BENCH_BUNDLE`` (benchmarks/run_all.sh --bundle),
    else the default export (made on first use)."""
    if os.environ.get("ASCSW_BENCH_BUNDLE"):
        return Path(os.environ["ASCSW_BENCH_BUNDLE"])
    from ascsw.bundles import default_bundle as default_export

    return default_export(quiet=True)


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
    out = results_dir()
    (out / f"{name}.json").write_text(json.dumps(payload, indent=2))
    (out / f"{name}.md").write_text(markdown)
    print(markdown)


@contextlib.contextmanager
def compiled_paths(on: bool):
    """Objects made inside use the fast-sw extra's compiled paths (``on``) or the numpy/OpenCV ones
    (``ASCSW_SW_COMPILED=0``); the variable is restored after, whatever it was."""
    previous = os.environ.get("ASCSW_SW_COMPILED")
    os.environ["ASCSW_SW_COMPILED"] = "1" if on else "0"
    try:
        yield
    finally:
        if previous is None:
            del os.environ["ASCSW_SW_COMPILED"]
        else:
            os.environ["ASCSW_SW_COMPILED"] = previous
