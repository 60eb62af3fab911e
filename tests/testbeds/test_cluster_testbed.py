"""Several hosts, shown: a Ray head, two one-CPU workers and a driver, each in its own network namespace
(ascsw/testbeds/cluster.py). A corpus gives the local figures with a worker host killed mid-run (only its unit in
flight reruns), the head lost stops the driver with one message and a re-run resumes; the SW sweep and a small
frontier give the local figures too, their latency labelled with the cluster host that measured it."""
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ascsw.evaluation.scoring import EROSION_KERNELS, morphology_only_points
from ascsw.evaluation.sw_sweep import SWEEP_KERNELS
from ascsw.testbeds.cluster import NamespacedCluster, available

pytestmark = pytest.mark.slow

RECORDINGS = 8
BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def bed(tmp_path_factory):
    pytest.importorskip("ray")
    problem = available()
    if problem:
        pytest.skip(f"no namespaced hosts here: {problem}")
    with NamespacedCluster(tmp_path_factory.mktemp("bed")) as cluster:
        yield cluster


@pytest.fixture(scope="module")
def corpus(tmp_path_factory):
    """Recordings on the shared folder: labelled sequences long enough (about a second of work each) that a host
    can be killed while it works on one."""
    from ascsw.data.io import write_oblique

    root = tmp_path_factory.mktemp("shared")
    write_oblique(root / "corpus", RECORDINGS, 30, seed=61, width=320, height=240)
    return root / "corpus"


def eval_argv(corpus, bundle, out, *extra):
    return [str(BIN / "ascsw-eval"), "--corpus", f"{corpus}/seq_*", "--bundle", str(bundle), "--backend", "onnxruntime",
            "-q", "--format", "json", "-o", str(out), *extra]


@pytest.fixture(scope="module")
def local_report(corpus, lively_bundle, tmp_path_factory):
    out = tmp_path_factory.mktemp("local") / "out"
    done = subprocess.run(eval_argv(corpus, lively_bundle, out, "--workers", "1"), capture_output=True, text=True,
                          env={**os.environ, "ASCSW_CACHE": str(out.parent / "cache")})
    assert done.returncode == 0, done.stderr
    return json.loads((out / "report.json").read_text())


def in_flight(bed, host):
    mine = [e for e in bed.unit_logs() if e["ip"] == bed.addresses[host]]
    return {e["unit"] for e in mine if e["event"] == "start"} - {e["unit"] for e in mine if e["event"] == "end"}


def wait_for(proc, condition, timeout=300):
    deadline = time.monotonic() + timeout
    while proc.poll() is None:
        if condition():
            return True
        assert time.monotonic() < deadline, "the run neither finished nor reached the moment to strike"
        time.sleep(0.05)
    return False


OWNER = r"""
import json, sys, time
from pathlib import Path
from ascsw.testbeds.cluster import NamespacedCluster
bed = NamespacedCluster(Path(sys.argv[1]), start=False)
bed.popen("w1", ["sleep", "600"], Path(sys.argv[1]) / "sleep.log")  # stands for a host's Ray processes
print(json.dumps(bed.namespaces), flush=True)
time.sleep(600)
"""


def test_a_testbed_whose_owner_is_killed_is_taken_down_by_its_guard(tmp_path):
    """SIGKILL runs no cleanup: the guard, outside the owner and the test bed, takes the test bed down."""
    problem = available()
    if problem:
        pytest.skip(f"no namespaced hosts here: {problem}")
    owner = subprocess.Popen([sys.executable, "-c", OWNER, str(tmp_path / "bed")], stdout=subprocess.PIPE, text=True)
    try:
        namespaces = json.loads(owner.stdout.readline())
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        w1 = next(n for n in namespaces if n.endswith("-w1"))
        assert all(n in listed for n in namespaces)
        assert subprocess.run(["ip", "netns", "pids", w1], capture_output=True, text=True).stdout.split()
    finally:
        owner.kill()
        owner.wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        listed = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
        if not any(n in listed for n in namespaces):
            break
        time.sleep(0.2)
    assert not any(n in listed for n in namespaces), f"left behind: {namespaces}"
    assert not (tmp_path / "bed" / "testbed.json").exists()


def test_the_testbed_hosts_are_separate_and_stay_inside(bed):
    """Four hosts with their own addresses, Ray on each, none of it in the machine's own network namespace."""
    names = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    assert all(bed.netns(h) in names for h in bed.addresses)
    ours = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    assert "p-w1" not in ours and "p-head" not in ours  # the veth ends live in the test bed's switch namespace
    done = bed.run("driver", [sys.executable, "-c", f"""
import ray, os
ray.init(address="{bed.address}", _node_ip_address=os.environ["ASCSW_RAY_NODE_IP"], logging_level="ERROR")
print(sorted((n["NodeManagerAddress"], n["Resources"].get("CPU", 0)) for n in ray.nodes() if n["Alive"]))
"""], check=True)
    assert done.stdout.strip() == str(sorted([(bed.addresses["head"], 0), (bed.addresses["driver"], 0),
                                              (bed.addresses["w1"], 1.0), (bed.addresses["w2"], 1.0)]))


def test_a_corpus_across_hosts_gives_the_local_figures_and_a_lost_host_costs_only_its_unit(
        bed, corpus, lively_bundle, local_report, tmp_path):
    out = tmp_path / "ray"
    proc = bed.popen("driver", eval_argv(corpus, lively_bundle, out, "--ray", bed.address), tmp_path / "driver.log")
    # strike while w2 works on a recording after finishing one: what it finished must not run again
    w2 = bed.addresses["w2"]
    struck = wait_for(proc, lambda: in_flight(bed, "w2") and any(e["event"] == "end" and e["ip"] == w2
                                                                   for e in bed.unit_logs()))
    assert struck, "the corpus finished before w2 could be killed"
    victims = in_flight(bed, "w2")
    assert bed.kill_host("w2") > 0 and not bed.pids("w2")
    assert proc.wait(300) == 0, (tmp_path / "driver.log").read_text()[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["finished"] == RECORDINGS and not report["failed"]
    # the same figures as the local run, per recording and pooled
    assert report["pooled"] == local_report["pooled"] and report["sw_effect"] == local_report["sw_effect"]
    assert report["per_recording"] == local_report["per_recording"]
    # what was lost: exactly the unit w2 had in flight, rerun once, on w1; nothing else ran twice
    ex = report["execution"]
    assert [(x["unit"], x["host"]) for x in ex["lost_attempts"]] == [(v, bed.addresses["w2"]) for v in victims]
    events = bed.unit_logs()
    starts = {r: [e["ip"] for e in events if e["event"] == "start" and e["unit"] == r] for r in
              {e["unit"] for e in events}}
    ends = [e["unit"] for e in events if e["event"] == "end"]
    assert sorted(ends) == sorted(set(ends)) and len(ends) == RECORDINGS  # each recording finished exactly once
    assert {r for r, s in starts.items() if len(s) > 1} == victims
    for v in victims:
        assert starts[v] == [bed.addresses["w2"], bed.addresses["w1"]]
    assert sum(h["units"] for h in ex["hosts"].values()) == RECORDINGS
    # the bundle's bytes reached each worker host once (the hosts' own logs), and never the head or the driver
    from ascsw.runtime.bundle import Bundle

    shipped = bed.shipped_logs()
    size = sum(len(b) for b in Bundle(lively_bundle).snapshot().values())
    assert [len(shipped[h]) for h in ("head", "driver", "w1", "w2")] == [0, 0, 1, 1]
    assert {s["bytes"] for h in ("w1", "w2") for s in shipped[h]} == {ex["bundle_bytes"]} == {size}


def ours(log: str) -> list:
    """The driver's lines less the GCS's node notices that Ray's driver prints itself, "(raylet) The node with node
    id ... has been marked dead ..." and its tab-indented continuation: a thread ray.init starts in every driver
    (ray/_private/worker.py, listen_error_messages), which log_to_driver=False does not stop. One came in CI when
    w2's old node, killed in the corpus test, was declared dead while this driver ran."""
    kept, in_notice = [], False
    for line in log.splitlines():
        in_notice = "(raylet)" in line or (in_notice and line.startswith("\t"))
        if line.strip() and not in_notice:
            kept.append(line)
    return kept


def test_the_head_lost_stops_the_driver_with_one_message_and_a_rerun_resumes(
        bed, corpus, lively_bundle, local_report, tmp_path):
    bed.revive()  # every host back: w2, killed in the corpus test, joins again
    out = tmp_path / "ray"
    argv = eval_argv(corpus, lively_bundle, out, "--ray", bed.address)
    proc = bed.popen("driver", argv, tmp_path / "driver.log", env={"ASCSW_RAY_HEAD_TIMEOUT_S": "1"})
    stored = lambda: len(list((out / "recordings").glob("*.json")))  # noqa: E731
    assert wait_for(proc, lambda: stored() >= 1), "the corpus finished before the head could be killed"
    bed.kill_host("head")
    assert proc.wait(120) == 1
    lines = ours((tmp_path / "driver.log").read_text())
    assert len(lines) == 1 and "lost the cluster's head" in lines[0], lines
    kept = stored()
    assert 1 <= kept < RECORDINGS and f"{kept} of {RECORDINGS} recordings are stored" in lines[0]
    bed.restart()
    t_restart = time.time()
    done = bed.run("driver", argv, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    report = json.loads((out / "report.json").read_text())
    assert report["resumed"] == kept and report["finished"] == RECORDINGS
    assert report["pooled"] == local_report["pooled"]
    rerun = [e for e in bed.unit_logs() if e["event"] == "start" and e["time"] > t_restart]
    assert len(rerun) == RECORDINGS - kept  # the stored recordings were not run again


def test_sweep_and_frontier_on_the_cluster_give_the_local_figures(bed, corpus, lively_bundle, tmp_path):
    from ascsw.data.io import write_oblique

    bed.revive()
    env = {**os.environ, "ASCSW_CACHE": str(tmp_path / "local-cache")}
    sweep = [str(BIN / "ascsw-eval"), "--data", str(corpus / "seq_000"), "--bundle", str(lively_bundle), "--backend",
             "onnxruntime", "--sweep", "--sw", "off", "--format", "json", "-q"]
    local = subprocess.run(sweep + ["-o", str(tmp_path / "sweep-local.json"), "--workers", "1"], env=env,
                           capture_output=True, text=True)
    assert local.returncode == 0, local.stderr
    ray = bed.run("driver", sweep + ["-o", str(tmp_path / "sweep-ray.json"), "--ray", bed.address])
    assert ray.returncode == 0, ray.stderr
    a, b = (json.loads((tmp_path / f"sweep-{k}.json").read_text()) for k in ("local", "ray"))
    # the default grid: 112 settings, and the erosion alone (the robot objective's candidates) on its kernels and
    # the wider ones, each kernel once
    erosions = len(morphology_only_points(list(SWEEP_KERNELS) + list(EROSION_KERNELS)))
    assert a["sweep"] == b["sweep"] and len(b["sweep"]["ascnet"]) == 112 + erosions and erosions == 13
    chunks = b["sweep_execution"]["ascnet"]
    assert len(chunks["units"]) == chunks["chunks"] == 4 and set(chunks["hosts"]) <= {bed.addresses["w1"],
                                                                                       bed.addresses["w2"]}
    # a small frontier: one size, onnxruntime; exported on a worker, scored per point, measured on one host
    data = tmp_path / "shared"
    write_oblique(data / "test", 2, 8, seed=41, width=160, height=120)
    write_oblique(data / "val", 2, 8, seed=42, width=160, height=120)
    ckpt = tmp_path / "lively.safetensors"
    shutil.copy(lively_bundle.parent / "lively.safetensors", ckpt)
    frontier = [str(BIN / "ascsw-frontier"), str(ckpt), "--data", str(data / "test"), "--val-data", str(data / "val"),
                "--input-size", "48x64", "--resize", "stretch", "--duration", "0.05", "--frames", "0", "--backend",
                "onnxruntime", "--threads", "1", "-q"]
    ray = bed.run("driver", frontier + ["-o", str(tmp_path / "fr-ray"), "--ray", bed.address])
    assert ray.returncode == 0, ray.stderr
    # the local run in the driver's cache: it scores and measures on its own, on the export the cluster made
    # (one export for both: what is compared is where the work ran, and a later local run reuses the export)
    exports = bed.host_dir("driver") / "cache" / "frontier" / "exports"
    made = {p: p.stat().st_mtime_ns for p in exports.rglob("*")}
    assert made and not (bed.host_dir("driver") / "cache" / "frontier" / "masks").exists()
    local = subprocess.run(frontier + ["-o", str(tmp_path / "fr-local"), "--workers", "1"], capture_output=True,
                           text=True, env={**os.environ, "ASCSW_CACHE": str(bed.host_dir("driver") / "cache")})
    assert local.returncode == 0, local.stderr
    assert {p: p.stat().st_mtime_ns for p in exports.rglob("*")} == made  # reused, not made again
    a, b = (json.loads((tmp_path / f"fr-{k}.json").read_text()) for k in ("local", "ray"))
    timing = ("latency_ms", "device_latency_ms", "fps", "bundle", "pareto", "pareto_validation")
    # an off row per precision, and an SW row where that precision's objective chose SW: the lively model's int8
    # masks depend on the CPU's int8 kernels (tests/conftest.py lively_bundle), and with them whether SW is chosen;
    # its fp32 rows do not: off and SW
    precisions = [r["precision"] for r in b["rows"]]
    assert len(a["rows"]) == len(b["rows"]) and precisions.count("fp32") == 2 and precisions.count("int8") in (1, 2)
    assert sorted(r["precision"] for r in b["rows"] if r["sw_kind"] == "off") == ["fp32", "int8"]
    for x, y in zip(a["rows"], b["rows"]):
        assert {k: v for k, v in x.items() if k not in timing} == {k: v for k, v in y.items() if k not in timing}
        assert x["latency_ms"]["measured_on"] == "local"
        assert y["latency_ms"]["measured_on"] == b["latency_measured_on"] in (bed.addresses["w1"], bed.addresses["w2"])
    units = b["execution"]["units"]
    assert sorted(u["unit"] for u in units) == sorted(["export 48x64", "48x64-stretch onnxruntime fp32",
                                                       "48x64-stretch onnxruntime int8", "latency"])
    # the export was made once, on a worker, and kept by the driver where a local run keeps it
    assert Path(b["rows"][0]["bundle"]).is_dir() and str(bed.host_dir("driver")) in b["rows"][0]["bundle"]
