"""Shared helpers for the benchmark scripts: machine description, stats, result files, and the two switches a test
run sets (``ASCSW_BENCH_QUICK=1``: a smoke run, ``ASCSW_BENCH_RESULTS=DIR``: where its results go)."""
import argparse
import contextlib
import datetime
import json
import os
import platform
import sys
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

from ascsw.errors import AscswError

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
        return checked_bundle(os.environ["ASCSW_BENCH_BUNDLE"], "ASCSW_BENCH_BUNDLE", "unset it")
    from ascsw.bundles import default_bundle as default_export

    return default_export(quiet=True)


def checked_bundle(given: str, named: str = "BUNDLE", default: str = "leave it out") -> Path:
    """``given`` as a bundle folder, refused at once when it is not one: a typo ends the script in one line before
    its work (some render frames or export models for minutes before they open the bundle). ``default``: how the
    user gets the default export instead ("" where the script needs a bundle named)."""
    path = Path(given)
    if not (path / "manifest.json").is_file():
        raise AscswError(f"{named} {given} is not a bundle (no manifest.json in it): give an ascsw-export folder"
                         + (f", or {default} for the default export" if default else ""))
    return path


def bundle_of(given: Optional[str]) -> Path:
    """The bundle a script was given (checked), else :func:`default_bundle`."""
    return checked_bundle(given) if given else default_bundle()


def arguments(doc: Optional[str], bundle: str = "") -> argparse.ArgumentParser:
    """A script's argument parser: ``--help`` prints the script's docstring ``doc`` (what it measures, how to run
    it, what it writes) and exits before any work. ``bundle="?"`` adds an optional BUNDLE positional (``"*"``:
    any number of them), the default export when left out (:func:`bundle_of`)."""
    ap = argparse.ArgumentParser(description=doc, formatter_class=argparse.RawDescriptionHelpFormatter)
    if bundle:
        ap.add_argument("bundle", nargs=bundle, default=None if bundle == "?" else [], metavar="BUNDLE",
                        help="an ascsw-export folder (default: $ASCSW_BENCH_BUNDLE, else the default export, made on "
                             "first use)")
    return ap


def command(main: Callable[[], Any]) -> None:
    """Run a script's ``main`` as its command: what it returns is the exit status, and a user error (``AscswError``:
    a folder that is not a bundle, a missing extra) is one line on stderr and status 1, not a traceback."""
    try:
        status = main()
    except AscswError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(1)
    sys.exit(status or 0)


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
