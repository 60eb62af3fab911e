"""A Ray cluster of several hosts on one machine: each host a network namespace with its own address on a private
bridge, a Ray head in one, workers in others (one CPU each by default), a driver host in its own; for the
cluster tests, the benchmark and checks by hand (scripts/cluster_testbed.py).

The hosts are joined by veth links to a bridge that lives in a namespace of its own, on 10.213.0.0/24: every
link and address is made inside namespaces this test bed creates, so the machine's own network (its root
namespace, its interfaces, its routes) is never touched, and nothing inside can reach outside. Each host has its
own temporary folder, Ray session folder and ascsw cache (nothing a task writes is seen by another host unless
it is put on the shared folder); the file system itself is shared, as a cluster's shared storage would be:
recordings, bundles and outputs on it are readable on every host. Processes are not isolated: Ray finds a
machine's raylets from the process table, so a driver is told its own host's node address (ASCSW_RAY_NODE_IP).

Everything started is stopped when the test bed closes, also when the caller fails: every process in each of its
namespaces (found by namespace, not by name) gets SIGTERM, then SIGKILL; then the namespaces are deleted, which
removes the veth links with them. A state file (WORKDIR/testbed.json) lists what was created, so that a test bed
left by a killed process can still be taken down (:func:`teardown`). And since a killed process runs no cleanup
(SIGKILL, a CI job's timeout, the OOM killer), a guard watches it from outside: a small process in a session of
its own, holding the read end of a pipe only the owner writes to; the owner gone without saying it closed the test
bed, the guard takes the test bed down (the same for :class:`LocalHead`: its process group). Needs root and
iproute2 (``ip netns``).
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional, Sequence

from ascsw.errors import AscswError

SUBNET = "10.213.0"  # private (RFC 1918), and only ever inside this test bed's own namespaces
HEAD_IP = f"{SUBNET}.1"
DRIVER_IP = f"{SUBNET}.100"
GCS_PORT = 6379
STATE_FILE = "testbed.json"


def available() -> Optional[str]:
    """None when namespaced hosts can be made here; else why not."""
    if shutil.which("ip") is None:
        return "iproute2's `ip` is not installed (apt-get install iproute2)"
    if os.geteuid() != 0:
        return "network namespaces need root (`ip netns add`)"
    name = f"ascswprobe{secrets.token_hex(3)}"
    made = subprocess.run(["ip", "netns", "add", name], capture_output=True, text=True)
    if made.returncode != 0:
        return f"`ip netns add` fails here: {made.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", name], capture_output=True)
    return None


def _short_dir() -> str:
    import tempfile

    return tempfile.mkdtemp(prefix="ascsw-ray-", dir="/tmp")


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    done = subprocess.run(["ip", *args], capture_output=True, text=True)
    if check and done.returncode != 0:
        raise AscswError(f"ip {' '.join(args)}: {done.stderr.strip()}")
    return done


def _pids(netns: str) -> List[int]:
    done = _ip("netns", "pids", netns, check=False)
    return [int(p) for p in done.stdout.split()] if done.returncode == 0 else []


def _kill_namespace(netns: str, grace_s: float = 5.0) -> int:
    """Every process in the namespace: SIGTERM, then SIGKILL for what is left. Returns how many there were."""
    pids = _pids(netns)
    for sig, wait in ((signal.SIGTERM, grace_s), (signal.SIGKILL, 5.0)):
        for pid in _pids(netns):
            try:
                os.kill(pid, sig)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + wait
        while _pids(netns) and time.monotonic() < deadline:
            time.sleep(0.1)
        if not _pids(netns):
            break
    return len(pids)


def teardown(workdir: Path) -> List[str]:
    """Take down the test bed recorded in WORKDIR (processes, namespaces); the namespaces it removed."""
    state = Path(workdir) / STATE_FILE
    if not state.is_file():
        return []
    recorded = json.loads(state.read_text())
    names = recorded["namespaces"]
    hosts = [n for n in names if not n.endswith("-sw")]
    for n in hosts:
        _kill_namespace(n, grace_s=1.0)  # Ray's processes hold no state the test bed needs: no long grace
    removed = []
    for n in hosts + [n for n in names if n.endswith("-sw")]:
        if _ip("netns", "del", n, check=False).returncode == 0:
            removed.append(n)
    state.unlink()
    if recorded.get("ray_root", "").startswith("/tmp/ascsw-ray-"):
        shutil.rmtree(recorded["ray_root"], ignore_errors=True)
    return removed


_CLOSED = b"closed"  # what an owner writes to its guard when it has taken down what it started


class Guard:
    """A watcher of this process (see the module's docstring): ``what`` is run by the guard, as
    ``python -m ascsw.testbeds.cluster guard WHAT...``, if this process ends without :meth:`release`."""

    def __init__(self, *what: str):
        read, self._write = os.pipe()  # not inheritable: the owner's other children do not keep it open
        try:
            self.proc = subprocess.Popen([sys.executable, "-m", "ascsw.testbeds.cluster", "guard", *what], stdin=read,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
        finally:
            os.close(read)

    def release(self) -> None:
        """Everything was stopped by its owner: the guard leaves without doing anything."""
        if self._write is None:
            return
        try:
            os.write(self._write, _CLOSED)
        except OSError:  # the guard is gone already
            pass
        os.close(self._write)
        self._write = None
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def _guard_main(what: Sequence[str]) -> int:
    """The guard: wait until the owner closes the pipe; unless it said it closed everything, take it down."""
    said = b""
    while True:
        chunk = os.read(0, 64)
        if not chunk:
            break
        said += chunk
    if said == _CLOSED:
        return 0
    if what[0] == "teardown":
        teardown(Path(what[1]))
    elif what[0] == "killpg":
        _kill_group(int(what[1]))
        shutil.rmtree(what[2], ignore_errors=True)
    return 0


def _kill_group(pgid: int, grace_s: float = 3.0) -> None:
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            return
        deadline = time.monotonic() + grace_s
        while time.monotonic() < deadline:
            try:
                os.killpg(pgid, 0)
            except ProcessLookupError:
                return
            time.sleep(0.1)


class NamespacedCluster:
    """``head``, ``w1`` ... ``wN`` and ``driver`` as hosts; Ray started on each (the driver's with no CPUs, as a
    submitting machine joins a cluster), all with one random RAY_AUTH_TOKEN."""

    def __init__(self, workdir: Path, workers: int = 2, cpus_per_worker: int = 1, object_store_mb: int = 128,
                 env: Optional[Dict[str, str]] = None, start: bool = True, guard: bool = True):
        problem = available()
        if problem:
            raise AscswError(f"namespaced test bed: {problem}")
        self.workdir = Path(workdir).resolve()
        self.workdir.mkdir(parents=True, exist_ok=True)
        if (self.workdir / STATE_FILE).exists():
            teardown(self.workdir)  # the one a killed run left here
        shutil.rmtree(self.workdir / "hosts", ignore_errors=True)  # each host starts with empty folders
        self.prefix = f"asc{secrets.token_hex(3)}"
        self.token = secrets.token_hex(16)
        self.cpus_per_worker, self.object_store_mb = cpus_per_worker, object_store_mb
        self.workers = [f"w{i + 1}" for i in range(workers)]
        self.addresses = {"head": HEAD_IP, "driver": DRIVER_IP,
                          **{w: f"{SUBNET}.{11 + i}" for i, w in enumerate(self.workers)}}
        self.extra_env = dict(env or {})
        self.bin = Path(sys.executable).parent
        self.namespaces: List[str] = []
        self.ray_root = Path(_short_dir())  # Ray's socket paths must stay under 108 bytes
        # left running on purpose (scripts/cluster_testbed.py up): no guard, `down` takes it down
        self.guard = Guard("teardown", str(self.workdir)) if guard else None
        try:
            self._build_network()
            if start:
                self.start_all()
        except BaseException:
            self.close()
            raise

    # ----------------------------------------------------------------------------------------- network

    def netns(self, host: str) -> str:
        return f"{self.prefix}-{host}"

    def _record(self) -> None:
        state = self.workdir / STATE_FILE
        state.touch(mode=0o600)  # it holds the test bed's token, for `attach`
        state.write_text(json.dumps({"namespaces": self.namespaces, "prefix": self.prefix, "addresses": self.addresses,
                                     "ray_root": str(self.ray_root), "workers": self.workers, "token": self.token,
                                     "cpus_per_worker": self.cpus_per_worker, "object_store_mb": self.object_store_mb,
                                     "env": self.extra_env}, indent=1))

    @classmethod
    def attach(cls, workdir: Path) -> "NamespacedCluster":
        """The test bed another process built in WORKDIR and left running (scripts/cluster_testbed.py up)."""
        state = Path(workdir).resolve() / STATE_FILE
        if not state.is_file():
            raise AscswError(f"{workdir}: no test bed here ({STATE_FILE} missing); build one with "
                             "`scripts/cluster_testbed.py up WORKDIR`")
        s = json.loads(state.read_text())
        bed = cls.__new__(cls)
        bed.workdir, bed.prefix, bed.token = state.parent, s["prefix"], s["token"]
        bed.addresses, bed.workers, bed.namespaces = s["addresses"], s["workers"], s["namespaces"]
        bed.cpus_per_worker, bed.object_store_mb, bed.extra_env = s["cpus_per_worker"], s["object_store_mb"], s["env"]
        bed.ray_root, bed.bin, bed.guard = Path(s["ray_root"]), Path(sys.executable).parent, None
        return bed

    def _add_namespace(self, name: str) -> None:
        _ip("netns", "add", name)
        self.namespaces.append(name)
        self._record()
        _ip("-n", name, "link", "set", "lo", "up")

    def _build_network(self) -> None:
        switch = f"{self.prefix}-sw"
        self._add_namespace(switch)
        _ip("-n", switch, "link", "add", "br0", "type", "bridge")
        _ip("-n", switch, "link", "set", "br0", "up")
        for host, addr in self.addresses.items():
            ns = self.netns(host)
            self._add_namespace(ns)
            # both ends are made inside the switch's namespace and one is moved into the host's: no link ever
            # appears in the machine's own namespace
            port = f"p-{host}"
            _ip("-n", switch, "link", "add", port, "type", "veth", "peer", "name", "eth0", "netns", ns)
            _ip("-n", switch, "link", "set", port, "master", "br0", "up")
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", "eth0")
            _ip("-n", ns, "link", "set", "eth0", "up")

    # ----------------------------------------------------------------------------------------- hosts

    @property
    def address(self) -> str:
        return f"{HEAD_IP}:{GCS_PORT}"

    def host_dir(self, host: str) -> Path:
        return self.workdir / "hosts" / host

    def env(self, host: str) -> Dict[str, str]:
        """The environment of anything run on ``host``: the cluster's token, the host's own temporary folder
        and ascsw cache, the node address a driver there attaches to."""
        d = self.host_dir(host)
        for sub in ("tmp", "cache", "units"):
            (d / sub).mkdir(parents=True, exist_ok=True)
        return {**os.environ, "PATH": f"{self.bin}{os.pathsep}{os.environ.get('PATH', '')}",
                "RAY_AUTH_TOKEN": self.token, "RAY_USAGE_STATS_ENABLED": "0", "TMPDIR": str(d / "tmp"),
                "ASCSW_CACHE": str(d / "cache"), "ASCSW_RAY_NODE_IP": self.addresses[host],
                "ASCSW_UNIT_LOG": str(d / "units"),
                "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1", **self.extra_env}

    def run(self, host: str, argv: Sequence[str], env: Optional[Dict[str, str]] = None, timeout: float = 600,
            check: bool = False) -> subprocess.CompletedProcess:
        """A command on ``host``, waited for, its output captured."""
        done = subprocess.run(["ip", "netns", "exec", self.netns(host), *argv], env={**self.env(host), **(env or {})},
                              capture_output=True, text=True, timeout=timeout, start_new_session=True)
        if check and done.returncode != 0:
            raise AscswError(f"{host}: {' '.join(argv)} exited {done.returncode}:\n{done.stdout[-2000:]}"
                             f"{done.stderr[-2000:]}")
        return done

    def popen(self, host: str, argv: Sequence[str], log: Path, env: Optional[Dict[str, str]] = None) -> subprocess.Popen:
        """A command on ``host`` left running, its output in ``log``; stopped with the host or the test bed."""
        out = open(log, "wb")
        return subprocess.Popen(["ip", "netns", "exec", self.netns(host), *argv], env={**self.env(host), **(env or {})},
                                stdout=out, stderr=subprocess.STDOUT, start_new_session=True)

    def start(self, host: str) -> None:
        """Ray on ``host``: the head (GCS, no CPUs: units run on the workers), a worker, or the driver's node."""
        self.host_dir(host)  # made before Ray writes into it
        common = [str(self.bin / "ray"), "start", f"--node-ip-address={self.addresses[host]}",
                  f"--object-store-memory={self.object_store_mb * 1024 * 1024}", "--disable-usage-stats",
                  f"--temp-dir={self.ray_root / host}"]
        if host == "head":
            argv = common + ["--head", f"--port={GCS_PORT}", "--num-cpus=0", "--include-dashboard=false"]
        else:
            cpus = self.cpus_per_worker if host in self.workers else 0
            argv = common + [f"--address={self.address}", f"--num-cpus={cpus}"]
        self.run(host, argv, timeout=180, check=True)

    def start_all(self) -> None:
        for host in ["head"] + self.workers + ["driver"]:
            self.start(host)

    def pids(self, host: str) -> List[int]:
        return _pids(self.netns(host))

    def kill_host(self, host: str) -> int:
        """The host lost: every process in its namespace killed at once (SIGKILL: no goodbye to the cluster)."""
        pids = self.pids(host)
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + 10
        while self.pids(host) and time.monotonic() < deadline:
            time.sleep(0.05)
        return len(pids)

    def stop_all(self) -> None:
        for host in self.addresses:
            if self.netns(host) in self.namespaces:
                _kill_namespace(self.netns(host), grace_s=2.0)

    def revive(self) -> None:
        """Every lost host back: the head lost, a fresh cluster (its nodes cannot rejoin another head); else each
        lost worker or driver host joins again. Nothing is restarted that still runs."""
        if not self.pids("head"):
            self.restart()
            return
        for host in self.workers + ["driver"]:
            if not self.pids(host):
                self.start(host)

    def restart(self) -> None:
        """A fresh cluster on the same hosts (after the head was lost: its nodes cannot rejoin another head)."""
        self.stop_all()
        self.start_all()

    def unit_logs(self) -> List[Dict[str, object]]:
        """Every unit attempt's start and end as the hosts logged them (ascsw.cluster, ASCSW_UNIT_LOG)."""
        events = []
        for host in self.addresses:
            for f in (self.host_dir(host) / "units").glob("*.jsonl"):
                events += [json.loads(line) for line in f.read_text().splitlines() if line.strip()]
        return sorted(events, key=lambda e: e["time"])

    def shipped_logs(self) -> Dict[str, List[Dict[str, object]]]:
        """Per host, the shipped folders it wrote (ascsw.cluster.Shipped), from the host's own temporary folder."""
        out = {}
        for host in self.addresses:
            f = self.host_dir(host) / "tmp" / "ascsw-shipped" / "materialised.jsonl"
            out[host] = [json.loads(line) for line in f.read_text().splitlines()] if f.is_file() else []
        return out

    def close(self) -> None:
        try:
            self.stop_all()
        finally:
            for ns in [n for n in self.namespaces if not n.endswith("-sw")] + \
                      [n for n in self.namespaces if n.endswith("-sw")]:
                _ip("netns", "del", ns, check=False)
            self.namespaces = []
            (self.workdir / STATE_FILE).unlink(missing_ok=True)
            shutil.rmtree(self.ray_root, ignore_errors=True)
            if self.guard is not None:
                self.guard.release()

    def __enter__(self) -> "NamespacedCluster":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class LocalHead:
    """One Ray node (a head with CPUs) on 127.0.0.1, for checks that need a cluster but not several hosts. It runs
    in a process group of its own (``ray start --block``) and is stopped by that group: never `ray stop`, which
    stops every Ray node on the machine, other people's included."""

    def __init__(self, workdir: Path, cpus: int = 2, start_timeout: float = 120.0,
                 env: Optional[Dict[str, str]] = None):
        from ascsw.testbeds.ros1 import free_port

        self.workdir = Path(workdir).resolve()
        (self.workdir / "tmp").mkdir(parents=True, exist_ok=True)
        self.port = free_port()
        self.address = f"127.0.0.1:{self.port}"
        self.env = {**os.environ, "RAY_AUTH_TOKEN": secrets.token_hex(16), "RAY_USAGE_STATS_ENABLED": "0",
                    "TMPDIR": str(self.workdir / "tmp"), **(env or {})}  # the node's, so its workers' too
        self.log = self.workdir / "ray-head.log"
        self.ray_root = Path(_short_dir())  # Ray's socket paths must stay under 108 bytes
        argv = [str(Path(sys.executable).parent / "ray"), "start", "--head", "--block", "--node-ip-address=127.0.0.1",
                f"--port={self.port}", f"--num-cpus={cpus}", "--include-dashboard=false", "--disable-usage-stats",
                f"--temp-dir={self.ray_root}", "--object-store-memory=100000000"]
        self.proc = subprocess.Popen(argv, env=self.env, stdout=open(self.log, "wb"), stderr=subprocess.STDOUT,
                                     start_new_session=True)
        self.guard = Guard("killpg", str(self.proc.pid), str(self.ray_root))
        deadline = time.monotonic() + start_timeout
        while b"Ray runtime started" not in self.log.read_bytes():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.close()
                raise AscswError(f"the Ray head did not start; see {self.log}")
            time.sleep(0.2)

    def close(self) -> None:
        try:
            self._stop()
        finally:
            shutil.rmtree(self.ray_root, ignore_errors=True)
            self.guard.release()

    def _stop(self) -> None:
        for sig, wait in ((signal.SIGTERM, 3), (signal.SIGKILL, 10)):
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                return
            try:
                self.proc.wait(wait)
                os.killpg(self.proc.pid, signal.SIGKILL)  # what the group's leader leaves behind
            except subprocess.TimeoutExpired:
                continue
            except ProcessLookupError:
                pass
            return

    def __enter__(self) -> "LocalHead":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


if __name__ == "__main__":
    if sys.argv[1:2] == ["guard"] and len(sys.argv) > 3:
        raise SystemExit(_guard_main(sys.argv[2:]))
    raise SystemExit("usage: python -m ascsw.testbeds.cluster guard teardown WORKDIR | killpg PGID RAY_ROOT "
                     "(started by the test bed itself)")
