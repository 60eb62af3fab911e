"""Every script in benchmarks/ runs in quick mode on the tiny bundle and writes the results it documents.

A benchmark runs once a release, so an API change under it breaks it silently (bench_threading called a removed
``Bundle.check_file``, reestimate_bench imported a module that had moved, bench_input_limits asked ascsw.bench.run
for a default bundle it no longer has). Here each script found in benchmarks/ runs as ``python -m benchmarks.NAME``
with ``ASCSW_BENCH_QUICK=1`` (a few frames and iterations) and ``ASCSW_BENCH_RESULTS`` set to a temporary folder:
it must exit 0, write each of its result files there, well formed, and leave the recorded results and the shipped
estimator files as they were. A new script fails test_every_script_is_accounted_for until it has an entry in RUNS
(how to run it quickly, what it writes) or NOT_RUN_HERE (why it cannot run here; it is still imported).

Slow (``-m slow``): bench_corpus (a local Ray head) and benchmarks/run_all.sh end to end (about 10 minutes on 2
shared cores). ``-m ros``: ros_live on a real roscore (scripts/ros_live.sh).
"""
from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np
import pytest

from tests.conftest import ros_python

REPO = Path(__file__).resolve().parents[2]
BENCHMARKS = REPO / "benchmarks"
# what a quick run must leave alone: the recorded figures, and the files make_reference_graphs and estimator_loo
# regenerate in a real run
GUARDED = [BENCHMARKS / "results", REPO / "ascsw" / "bench" / "reference_graphs.json",
           REPO / "ascsw" / "bench" / "estimator_fit.json"]
TAIL = 4000  # characters of a failed run's output shown


@dataclass
class Bench:
    """What a script's arguments may name: the tiny bundle and checkpoint, the results folder, a scratch folder."""

    bundle: Path
    checkpoint: Path
    results: Path
    work: Path


@dataclass(frozen=True)
class Run:
    """How a script runs quickly: argument lists after ``python -m benchmarks.NAME`` (run in order), the files it
    must write into the results folder, and an optional check of the runs' standard outputs."""

    commands: Callable[[Bench], List[List[str]]]
    writes: Tuple[str, ...]
    check: Optional[Callable[[Bench, List[str]], None]] = None
    marks: Tuple = ()
    python: Optional[Callable[[], str]] = None  # another interpreter (ros_live: the one that has rospy)


def relabelled_report(b: Bench) -> Path:
    """A recorded ascsw-bench report whose provenance names the tiny bundle: reestimate_bench refuses any other
    bundle (test_reestimate_bench_refuses_another_bundle), and its estimated rows are remade from this bundle's
    graph, so the recorded report's layout is what is exercised."""
    from ascsw.runtime.bundle import Bundle

    report = json.loads((BENCHMARKS / "results" / "bench_orin-nano.json").read_text())
    report["provenance"]["bundle_sha256"] = Bundle(b.bundle).files["model.onnx"].sha256
    path = b.results / "bench_orin-nano.json"
    path.write_text(json.dumps(report))
    return path


def predicted_a_latency(b: Bench, outputs: List[str]) -> None:
    row = json.loads(outputs[0])
    assert row["predicted_ms"] > 0 and row["published_ms"] == 3.0 and "error_pct" in row, row


def recordings_compared_equal(b: Bench, outputs: List[str]) -> None:
    table = outputs[1]
    assert "| onnxruntime/fp32 (fp32) | 2 | 2 |" in table and "MISMATCH" not in table, table


def measured_a_stand_in(b: Bench, outputs: List[str]) -> None:
    """The stand-in was measured, not the bundle under its name: the report says what it measured and against what."""
    report = json.loads((b.results / "overhead_lighter.json").read_text())
    network = report["network"]
    assert network["reference"] == str(b.bundle) and report["bundle"] != str(b.bundle), report["bundle"]
    assert network["cover"] == 0.05 and network["macs"] > 0, network
    assert [(r["backend"], r["precision"]) for r in report["runs"]] == [("openvino", "fp32")], report["runs"]
    assert "a lighter stand-in" in (b.results / "overhead_lighter.md").read_text()


def remade_estimated_rows(b: Bench, outputs: List[str]) -> None:
    report = json.loads((b.results / "bench_orin-nano.json").read_text())
    assert "estimated_rows_remade" in report["provenance"], "the report was not rewritten"


def stems(*names: str, kinds: Sequence[str] = (".json", ".md")) -> Tuple[str, ...]:
    return tuple(n + k for n in names for k in kinds)


RUNS: Dict[str, Run] = {
    "bench_backends": Run(lambda b: [[str(b.bundle)]], stems("backends")),
    "bench_corpus": Run(lambda b: [[]], stems("corpus"), marks=(pytest.mark.slow,)),  # the bundle: ASCSW_BENCH_BUNDLE
    "bench_inference": Run(lambda b: [[str(b.bundle)]], stems("inference")),
    "bench_input_limits": Run(lambda b: [[str(b.bundle)]], stems("input_limits")),
    "bench_compiled_stages": Run(lambda b: [[str(b.bundle)]],
                                 stems("compiled_stages", kinds=(".json", ".md", ".png"))),
    "bench_folded_graph": Run(lambda b: [[str(b.bundle)]], stems("folded_graph", kinds=(".json", ".md", ".png"))),
    "bench_mask_resize": Run(lambda b: [[str(b.bundle)]], stems("mask_resize")),
    "bench_memory": Run(lambda b: [[str(b.bundle)]], stems("memory")),
    # the stand-in run exports only what it measures (fp32), and its masks are given a cover: the tiny model's are
    # empty, which it refuses
    "bench_overhead": Run(lambda b: [[str(b.bundle)],
                                     [str(b.bundle), "--lighter-network", "--cover", "0.05", "--backends", "openvino",
                                      "--precisions", "fp32"]],
                          stems("overhead", "overhead_lighter", kinds=(".json", ".md", ".png")),
                          check=measured_a_stand_in),
    "bench_runtime_stages": Run(lambda b: [[str(b.bundle)]], stems("runtime_stages")),
    "bench_sw_noisy": Run(lambda b: [[str(b.bundle)]], stems("sw_noisy", kinds=(".json", ".md", ".png"))),
    "bench_threading": Run(lambda b: [[str(b.bundle)]], stems("threading")),
    "check_outputs": Run(lambda b: [["record", str(b.bundle), str(b.results / "outputs.npz"), "--sequences", "1",
                                     "--frames", "2", "--configs", "onnxruntime/fp32", "openvino/int8"],
                                    ["compare", str(b.results / "outputs.npz"), str(b.results / "outputs.npz"),
                                     "--exact", "onnxruntime/fp32"]],
                         ("outputs.npz",), check=recordings_compared_equal),
    "estimator_frontier": Run(lambda b: [[]], stems("estimator_frontier_orin-nano")),
    "estimator_loo": Run(lambda b: [[]], stems("estimator_loo", kinds=(".json", ".md", ".png")) + ("estimator_fit.json",)),
    "estimator_unseen": Run(lambda b: [[]], stems("estimator_unseen")),
    "make_reference_graphs": Run(lambda b: [[]], ("reference_graphs.json",)),
    "predict_point": Run(lambda b: [[str(b.bundle / "model.onnx"), "--precision", "fp16", "--published", "3.0",
                                     "--json"]], (), check=predicted_a_latency),
    "reestimate_bench": Run(lambda b: [[str(relabelled_report(b)), "--bundle", str(b.bundle)]],
                            stems("bench_orin-nano", kinds=(".json", ".md", ".csv", "_stages.svg")),
                            check=remade_estimated_rows),
    "ros_live": Run(lambda b: [["--bundle", str(b.bundle)]], stems("ros_live", kinds=(".json", ".md", ".png")),
                    marks=(pytest.mark.ros,), python=ros_python),
}
NOT_RUN_HERE: Dict[str, str] = {
    # its own tests (tests/testbeds) cover the bed it runs on
    "bench_cluster": "needs the namespaced multi-host test bed (ascsw/testbeds/cluster.py: root, network "
                     "namespaces, a Ray cluster of its own) and takes many minutes; no quick mode yet",
    # tests/evaluation covers what it calls (the obstacle metrics, the objective's choice) on small data
    "eval_robot": "scores the default bundle on the full validation and test sets (tens of CPU minutes); no quick "
                  "mode yet",
}
# scripts run_all.sh does not run, and why (the rest it must run)
TOOLS: Dict[str, str] = {
    "check_outputs": "compares the outputs of two checkouts before and after a runtime change",
    "predict_point": "predicts one published point at a time, for checking the estimator by hand",
    "reestimate_bench": "re-makes a recorded report's estimated rows; run_all.sh makes the reports afresh",
}


def modules() -> List[str]:
    return sorted(p.stem for p in BENCHMARKS.glob("*.py") if p.stem != "__init__")


def scripts() -> List[str]:
    """The modules with a ``__main__`` block: the ones meant to be run (the others are helpers they import)."""
    return [m for m in modules() if "__name__ == \"__main__\"" in (BENCHMARKS / f"{m}.py").read_text()]


def snapshot() -> Dict[str, str]:
    out = {}
    for root in GUARDED:
        for p in sorted(root.rglob("*")) if root.is_dir() else [root]:
            if p.is_file():
                out[str(p.relative_to(REPO))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def quick_env(b: Bench) -> Dict[str, str]:
    return {**os.environ, "ASCSW_BENCH_QUICK": "1", "ASCSW_BENCH_RESULTS": str(b.results),
            "ASCSW_BENCH_BUNDLE": str(b.bundle), "ASCSW_CACHE": str(b.work / "cache"), "MPLBACKEND": "Agg"}


def run_script(name: str, args: List[str], b: Bench, python: str, extra_env=None) -> subprocess.CompletedProcess:
    return subprocess.run([python, "-m", f"benchmarks.{name}", *args], cwd=REPO,
                          env={**quick_env(b), **(extra_env or {})}, capture_output=True, text=True, timeout=600)


def assert_well_formed(path: Path) -> None:
    assert path.is_file() and path.stat().st_size > 0, f"{path.name} was not written"
    if path.suffix == ".json":
        json.loads(path.read_text())
    elif path.suffix == ".png":
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", f"{path.name} is not a PNG"
    elif path.suffix == ".svg":
        assert "<svg" in path.read_text()[:500], f"{path.name} is not an SVG"
    elif path.suffix == ".npz":
        assert np.load(path).files, f"{path.name} holds nothing"


@pytest.fixture
def bench(tmp_path, tiny_bundle, session_checkpoint):
    (tmp_path / "results").mkdir()
    return Bench(tiny_bundle, session_checkpoint, tmp_path / "results", tmp_path)


def test_every_script_is_accounted_for():
    found = set(scripts())
    unlisted = sorted(found - set(RUNS) - set(NOT_RUN_HERE))
    assert not unlisted, (f"benchmarks/{unlisted[0]}.py has no entry in {Path(__file__).name}: add to RUNS how it "
                          "runs in quick mode and what it writes (or to NOT_RUN_HERE why it cannot run here)")
    assert not sorted(set(RUNS) - found), f"RUNS names scripts that are gone: {sorted(set(RUNS) - found)}"
    assert not set(RUNS) & set(NOT_RUN_HERE)


def test_run_all_runs_every_script_but_the_tools():
    code = "\n".join(line.split("#")[0] for line in (BENCHMARKS / "run_all.sh").read_text().splitlines())
    missing = [s for s in scripts() if s not in TOOLS and s not in NOT_RUN_HERE and not re.search(rf"\b{s}\b", code)]
    assert not missing, f"benchmarks/run_all.sh does not run {missing} (or list them in TOOLS with the reason)"


@pytest.mark.parametrize("name", modules())
def test_every_module_imports(name):
    importlib.import_module(f"benchmarks.{name}")


@pytest.mark.parametrize("name", scripts())
def test_every_script_answers_help_before_any_work(name, tmp_path):
    """``--help`` says how to run a script and exits 0 without working: most of them had taken it for a bundle's
    path (a traceback), and make_reference_graphs for a model's name (it rewrote its file)."""
    b = Bench(tmp_path / "no-bundle", tmp_path / "no-checkpoint", tmp_path / "results", tmp_path)
    done = subprocess.run([sys.executable, "-m", f"benchmarks.{name}", "--help"], cwd=REPO, env=quick_env(b),
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0 and done.stdout.startswith("usage:"), (done.stdout + done.stderr)[-TAIL:]
    written = sorted(p.name for p in b.results.iterdir()) if b.results.exists() else []
    assert not written, f"{name} --help wrote {written}"


# scripts not run here whose bundle check is cheap to reach
NOT_RUN_BUNDLE_ARGUMENTS: Dict[str, Callable[[Bench], List[str]]] = {"eval_robot": lambda b: ["--bundle", str(b.bundle)]}


def not_a_bundle_arguments() -> List[str]:
    """The scripts RUNS gives a bundle's path, or that take it from ``$ASCSW_BENCH_BUNDLE`` alone (bench_corpus);
    reestimate_bench's arguments are made from the bundle, and its own test checks it refuses the wrong one."""
    probe = Bench(Path("/nonexistent/bundle"), Path("/nonexistent/checkpoint"), Path("/nonexistent/results"),
                  Path("/nonexistent"))
    return sorted([n for n in RUNS if n == "bench_corpus" or (n != "reestimate_bench" and any(
        str(probe.bundle) in arg for arg in RUNS[n].commands(probe)[0]))] + list(NOT_RUN_BUNDLE_ARGUMENTS))


@pytest.mark.parametrize("name", not_a_bundle_arguments())
def test_a_bundle_that_is_not_one_ends_a_script_in_one_line(name, tmp_path):
    """A mistyped bundle path ends the script at once with one line naming it, exit status 1, no traceback, and
    no result written (eval_robot rendered its data sets for minutes before opening the bundle). Run with this
    interpreter for every script: ros_live checks its bundle before it needs ROS 1."""
    b = Bench(tmp_path / "not-a-bundle", tmp_path / "no-checkpoint", tmp_path / "results", tmp_path)
    b.bundle.mkdir()  # a folder, but no manifest.json in it
    args = NOT_RUN_BUNDLE_ARGUMENTS[name](b) if name in NOT_RUN_BUNDLE_ARGUMENTS else RUNS[name].commands(b)[0]
    done = subprocess.run([sys.executable, "-m", f"benchmarks.{name}", *args], cwd=REPO, env=quick_env(b),
                          capture_output=True, text=True, timeout=300)
    lines = done.stderr.strip().splitlines()
    assert done.returncode == 1 and len(lines) == 1 and str(b.bundle) in lines[0], (done.stdout + done.stderr)[-TAIL:]
    written = sorted(p.name for p in b.results.iterdir()) if b.results.exists() else []
    assert not written, f"{name} wrote {written} for a bundle that is not one"


@pytest.mark.parametrize("name", [pytest.param(n, marks=RUNS[n].marks) for n in sorted(RUNS)])
def test_every_script_runs_quickly_and_writes_its_results(name, bench):
    spec = RUNS[name]
    if not (BENCHMARKS / f"{name}.py").exists():
        pytest.skip(f"benchmarks/{name}.py is not in this checkout")
    python = spec.python() if spec.python else sys.executable
    before = snapshot()
    outputs = []
    for args in spec.commands(bench):
        done = run_script(name, args, bench, python)
        assert done.returncode == 0, (f"python -m benchmarks.{name} {' '.join(args)} exited {done.returncode}:\n"
                                      f"{(done.stdout + done.stderr)[-TAIL:]}")
        outputs.append(done.stdout)
    for f in spec.writes:
        assert_well_formed(bench.results / f)
    if spec.check:
        spec.check(bench, outputs)
    assert snapshot() == before, f"{name} changed the recorded results or the shipped estimator files"


def test_quick_mode_will_not_write_into_the_recorded_results(bench):
    before = snapshot()
    done = run_script("estimator_unseen", [], bench, sys.executable, {"ASCSW_BENCH_RESULTS": ""})
    assert done.returncode != 0 and "ASCSW_BENCH_RESULTS" in done.stderr, done.stderr[-TAIL:]
    assert snapshot() == before


def test_reestimate_bench_refuses_another_bundle(bench):
    report = bench.results / "bench_orin-nano.json"
    shutil.copy(BENCHMARKS / "results" / "bench_orin-nano.json", report)
    done = run_script("reestimate_bench", [str(report), "--bundle", str(bench.bundle)], bench, sys.executable)
    assert done.returncode == 1 and "is the bundle it measured" in done.stderr, done.stderr[-TAIL:]


RUN_ALL_WRITES = (stems("frontier_orin-nano", "frontier_host", kinds=(".json", ".md", ".csv", ".png"))
                  + stems("eval") + ("eval_paper_sw.json", "eval_default_bundle.json", "eval_int8.json")
                  + stems(*(f"bench_{p}" for p in ("orin-nano", "orin-nano-4gb", "tx1", "host")),
                          kinds=(".json", ".md", ".csv", "_stages.svg")))


@pytest.mark.slow
def test_run_all_completes_on_the_tiny_bundle(bench):
    before, checkpoint_dir = snapshot(), sorted(p.name for p in bench.checkpoint.parent.iterdir())
    env = {**os.environ, "ASCSW_CACHE": str(bench.work / "cache")}
    done = subprocess.run(["bash", str(BENCHMARKS / "run_all.sh"), "--quick", "--bundle", str(bench.bundle),
                           "--checkpoint", str(bench.checkpoint), "--results", str(bench.results)],
                          cwd=bench.work, env=env, capture_output=True, text=True, timeout=3600)
    assert done.returncode == 0, (done.stdout + done.stderr)[-TAIL:]
    ran = [s for s in RUNS if s not in TOOLS and s != "ros_live"]  # ros_live: skipped where ROS 1 is not installed
    expected = [f for s in ran for f in RUNS[s].writes] + list(RUN_ALL_WRITES)
    for f in expected:
        assert_well_formed(bench.results / f)
    assert "run_all: done" in done.stderr
    assert snapshot() == before, "run_all.sh --results changed the recorded results or the shipped estimator files"
    # no operating point recorded beside the checkpoint: that is for a run into benchmarks/results/
    assert sorted(p.name for p in bench.checkpoint.parent.iterdir()) == checkpoint_dir
