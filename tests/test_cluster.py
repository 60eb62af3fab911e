"""ascsw.cluster: the accounting around units, the head-loss watch and bad settings (fast); on one Ray node, a
folder shipped once per host, a lost worker retried and a failing function not (slow)."""
import os
import socket
import time

import pytest

from ascsw import cluster
from ascsw.errors import AscswError


def outcome(label, host, pid, submitted, started, finished, received, compute, shipped=()):
    return cluster.Outcome(item=label, label=label, ok=True, attempts=1,
                           timing={"host": host, "pid": pid, "submitted": submitted, "started": started,
                                   "finished": finished, "received": received, "compute_s": compute,
                                   "shipped": list(shipped)})


def test_summary_splits_each_unit_into_dispatch_compute_and_return():
    # one worker, two units submitted together: the second waits for the first; that wait is not overhead
    a = outcome("a", "10.0.0.1", 7, 0.0, 0.5, 2.5, 2.6, 1.8, [{"bytes": 100, "seconds": 0.1}])
    b = outcome("b", "10.0.0.1", 7, 0.0, 2.52, 4.52, 4.55, 2.0)
    c = outcome("c", "10.0.0.2", 8, 0.0, 0.3, 1.3, 1.31, 1.0)
    s = cluster.summarise([b, c, a])
    units = {u["unit"]: u for u in s["units"]}
    assert units["a"]["dispatch_s"] == pytest.approx(0.5) and units["a"]["return_s"] == pytest.approx(0.1)
    assert units["b"]["dispatch_s"] == pytest.approx(0.02) and units["b"]["return_s"] == pytest.approx(0.03)
    assert units["a"]["in_task_s"] == pytest.approx(0.2) and units["a"]["shipping_s"] == pytest.approx(0.1)
    assert s["hosts"] == {"10.0.0.1": {"units": 2, "compute_s": pytest.approx(3.8), "shipped_copies": 1,
                                       "shipped_bytes": 100},
                          "10.0.0.2": {"units": 1, "compute_s": 1.0, "shipped_copies": 0, "shipped_bytes": 0}}
    lost = cluster.Outcome(item="d", label="d", ok=False, lost=[{"host": "10.0.0.2", "error": "NodeDiedError"}])
    assert cluster.summarise([a, lost])["lost_attempts"] == [{"unit": "d", "host": "10.0.0.2", "error": "NodeDiedError"}]


def test_the_lost_host_is_read_from_rays_message():
    exc = RuntimeError("Task failed because the node it was running on is dead or unavailable. Node IP: "
                       "10.213.0.12, node ID: 0fc3")
    assert cluster._lost_host(exc) == "10.213.0.12"
    assert cluster._lost_host(RuntimeError("worker crashed")) is None


def test_a_silent_head_is_lost_only_after_the_grace_period():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens here once closed
    c = cluster.Cluster(f"127.0.0.1:{port}", head_lost_after_s=0.3)
    since = c._check_head(None)
    assert since is not None and c._check_head(since) == since  # silent, but not for long enough yet
    time.sleep(0.35)
    with pytest.raises(cluster.HeadLost, match=r"--ray 127.0.0.1:\d+: lost the cluster's head: its GCS has not "
                                                r"answered for 0 s"):
        c._check_head(since)
    with socket.socket() as listening:
        listening.bind(("127.0.0.1", 0))
        listening.listen()
        alive = cluster.Cluster(f"127.0.0.1:{listening.getsockname()[1]}", head_lost_after_s=0.3)
        assert alive._check_head(since) is None  # answering again: the clock restarts


def test_bad_head_timeout_is_one_message(monkeypatch):
    monkeypatch.setenv(cluster.HEAD_TIMEOUT_ENV, "soon")
    with pytest.raises(AscswError, match="ASCSW_RAY_HEAD_TIMEOUT_S='soon': give a positive number of seconds"):
        cluster.Cluster("127.0.0.1:1")
    monkeypatch.setenv(cluster.HEAD_TIMEOUT_ENV, "2.5")
    assert cluster.Cluster("127.0.0.1:1").head_lost_after_s == 2.5


def test_ray_goes_with_a_corpus_or_a_sweep(capsys):
    from ascsw.cli import eval as eval_cli

    assert eval_cli.main(["--ray", "127.0.0.1:1", "-q"]) == 1
    err = capsys.readouterr().err
    assert "--ray goes with --corpus SPEC ... or --sweep" in err and "Traceback" not in err


# ------------------------------------------------------------------------------------------ on one Ray node

def _size_of_shipped(item, shipped):
    path = shipped.local_path()
    return item, sum(os.path.getsize(os.path.join(d, f)) for d, _, names in os.walk(path) for f in names
                     if f != ".complete")


def _die_once(item, flag):
    if not os.path.exists(flag):
        open(flag, "w").close()
        os._exit(1)  # the worker process gone mid-task
    return item


def _raise(item):
    raise ValueError(f"bad item {item}")


def _sleep_then_mark(item, folder):
    """Item 0 returns once the other item's task runs; any other sleeps that long, then leaves a mark."""
    open(os.path.join(folder, f"{item}.pid"), "w").write(str(os.getpid()))
    if item == 0:
        while not any(n.endswith(".pid") and n != "0.pid" for n in os.listdir(folder)):
            time.sleep(0.05)
        return item
    time.sleep(item)
    open(os.path.join(folder, f"{item}.done"), "w").close()
    return item


@pytest.fixture(scope="module")
def head(tmp_path_factory):
    pytest.importorskip("ray")
    import sys

    import ray.cloudpickle

    from ascsw.testbeds.cluster import LocalHead

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # workers cannot import a test module
    with LocalHead(tmp_path_factory.mktemp("head"), cpus=2) as h:
        yield h


@pytest.mark.slow
def test_on_one_node_a_folder_is_fetched_once_and_lost_workers_are_retried(head, tmp_path, monkeypatch):
    for k, v in head.env.items():
        monkeypatch.setenv(k, v)
    with cluster.Cluster(head.address) as c:
        shipped = c.ship({"a.bin": b"x" * 1000, "sub/b.bin": b"y" * 24}, "key1")
        outs = c.map(_size_of_shipped, list(range(6)), args=(shipped,))
        assert [o.value for o in outs] == [(i, 1024) for i in range(6)] and all(o.attempts == 1 for o in outs)
        assert sum(h["shipped_copies"] for h in c.summary()["hosts"].values()) == 1  # six tasks, one fetch
        flag = str(tmp_path / "died")
        out = c.map(_die_once, ["x"], args=(flag,))[0]
        assert out.ok and out.value == "x" and out.attempts == 2 and out.lost[0]["error"] == "WorkerCrashedError"
        bad = c.map(_raise, [3])[0]
        assert not bad.ok and bad.attempts == 1 and "ValueError" in bad.error and "bad item 3" in bad.error
        with pytest.raises(AscswError, match="_raise failed on the cluster: ValueError"):
            c.run(_raise, 4)
    log = head.workdir / "tmp" / cluster.SHIPPED_DIR / "materialised.jsonl"
    assert len(log.read_text().splitlines()) == 1  # the host's own record of the fetch


@pytest.mark.slow
def test_a_run_stopped_by_the_driver_leaves_no_task_running(head, tmp_path, monkeypatch):
    """What stops the driver (here on_outcome raising, as a full disk does; Ctrl-C alike) cancels what is left."""
    for k, v in head.env.items():
        monkeypatch.setenv(k, v)

    def stop(o):
        raise OSError(28, "No space left on device")

    with cluster.Cluster(head.address) as c:
        with pytest.raises(OSError, match="No space left"):
            c.map(_sleep_then_mark, [0, 120], args=(str(tmp_path),), on_outcome=stop)
        pid = int((tmp_path / "120.pid").read_text())  # it runs: item 0 returned only once it did
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                os.kill(pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.2)
        with pytest.raises(ProcessLookupError):
            os.kill(pid, 0)
    assert not (tmp_path / "120.done").exists()


HEAD_OWNER = r"""
import sys
from pathlib import Path
from ascsw.testbeds.cluster import LocalHead
head = LocalHead(Path(sys.argv[1]), cpus=1)
print(head.proc.pid, flush=True)
import time; time.sleep(600)
"""


@pytest.mark.slow
def test_a_local_head_whose_owner_is_killed_is_stopped_by_its_guard(tmp_path):
    """SIGKILL runs no cleanup: the guard stops the head's process group (never `ray stop`)."""
    pytest.importorskip("ray")
    import signal
    import subprocess
    import sys

    owner = subprocess.Popen([sys.executable, "-c", HEAD_OWNER, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        pgid = int(owner.stdout.readline())
        os.killpg(pgid, 0)  # the head runs
    finally:
        owner.send_signal(signal.SIGKILL)
        owner.wait()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            os.killpg(pgid, 0)
        except ProcessLookupError:
            break
        time.sleep(0.2)
    with pytest.raises(ProcessLookupError):
        os.killpg(pgid, 0)
