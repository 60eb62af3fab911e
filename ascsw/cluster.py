"""Independent units of work as Ray tasks on a cluster of hosts, with the faults a cluster has.

What every job that runs on Ray (corpora, frontier points, SW sweep chunks) shares, so each of them stays a
plain function of its item:

* connecting: an unreachable address or a refused token is one message within seconds, never a hang;
* shipping: a folder's bytes go into the object store once; a task asks for them only through
  :meth:`Shipped.local_path`, which fetches and writes them once per host (a file lock, a log line per copy
  in ``$TMPDIR/ascsw-shipped/materialised.jsonl``), so the bytes cross the network once per host however many
  tasks run there;
* faults: a task whose worker or host is lost (killed, out of memory, the node gone) is submitted again, up
  to ``retries`` times; the driver does the retrying (Ray's own ``max_retries`` is 0) so that it knows which
  attempts were lost and where, and so that nothing finished is run again (a finished task's result is
  already with the driver: no lineage reconstruction); an exception raised by the function itself is that
  item's failure and is not retried;
* the head lost: the driver stops with one message (:class:`HeadLost`) once the head's GCS has not answered
  for ``HEAD_LOST_AFTER_S``; what the job stored so far stays stored;
* accounting: each result says which host ran it, its compute time and its wall-clock start and end, so a
  job can report where its units ran and what the cluster cost on top of the compute.

Ray is imported only here and only when a cluster is asked for (the ``[cluster]`` extra).
"""
from __future__ import annotations

import dataclasses
import json
import os
import socket
import tempfile
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

from ascsw.errors import AscswError

RETRIES = 2
CONNECT_TIMEOUT_S = 5.0
POLL_S = 0.5  # how often the driver looks at the head while it waits for results
HEAD_LOST_AFTER_S = 10.0  # Ray's own processes give up after 60 s; the driver says so well before
HEAD_TIMEOUT_ENV = "ASCSW_RAY_HEAD_TIMEOUT_S"  # overrides HEAD_LOST_AFTER_S
NODE_IP_ENV = "ASCSW_RAY_NODE_IP"  # which of this machine's Ray nodes a driver attaches to (several on one machine)
UNIT_LOG_ENV = "ASCSW_UNIT_LOG"  # a folder: every task attempt appends its start and end there (audits, tests)
SHIPPED_DIR = "ascsw-shipped"


def _positive_env(name: str, default: float) -> float:
    text = os.environ.get(name)
    if not text:
        return default
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value > 0:
        raise AscswError(f"{name}={text!r}: give a positive number of seconds")
    return value


class HeadLost(AscswError):
    """The cluster's head (its GCS) stopped answering while the driver waited for results."""


def split_address(address: str) -> tuple:
    host, _, port = address.replace("ray://", "").rpartition(":")
    return host or "127.0.0.1", int(port)


def check_reachable(address: str, option: str = "--ray") -> None:
    if address in ("auto", "local"):
        return
    try:
        socket.create_connection(split_address(address), timeout=CONNECT_TIMEOUT_S).close()
    except (OSError, ValueError) as exc:
        raise AscswError(f"{option} {address}: cannot reach a Ray cluster there ({exc}); start one with "
                         "`ray start --head` or give its HOST:PORT") from None


def ray_module():
    try:
        import ray
    except ImportError:
        raise AscswError("--ray needs the [cluster] extra: pip install 'ascsw[cluster]'") from None
    return ray


def this_host() -> Dict[str, Any]:
    """Who is running this code: the Ray node's address (distinct per host, also where hosts share a name),
    the host name and, inside a task, the node id."""
    import ray

    info: Dict[str, Any] = {"ip": ray.util.get_node_ip_address(), "hostname": socket.gethostname()}
    try:
        info["node_id"] = ray.get_runtime_context().get_node_id()
    except Exception:  # outside a task or a connected driver
        pass
    return info


# --------------------------------------------------------------------------------------------- shipping

_SHIPPED_HERE: List[Dict[str, Any]] = []  # copies this process fetched during the current task


def _install(key: str, fill: Callable[[Path], Optional[Dict[str, Any]]]) -> str:
    """This host's folder for ``key``: made once by ``fill(staging)`` under a file lock (a second task on the
    host waits for the first), then renamed into place; ``fill``'s event, if any, is logged."""
    import fcntl
    import shutil

    root = Path(tempfile.gettempdir()) / SHIPPED_DIR
    root.mkdir(parents=True, exist_ok=True)
    final = root / key
    with open(root / f"{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if (final / ".complete").is_file():
            return str(final)
        staging = Path(tempfile.mkdtemp(prefix=f".{key}.", dir=root))
        try:
            event = fill(staging)
            (staging / ".complete").write_text("")
            if final.exists():  # a copy left half-made by a task killed mid-write
                shutil.rmtree(final)
            os.replace(staging, final)
        except BaseException:
            shutil.rmtree(staging, ignore_errors=True)
            raise
        if event is not None:
            with open(root / "materialised.jsonl", "a") as log:
                log.write(json.dumps(event) + "\n")
            _SHIPPED_HERE.append(event)
    return str(final)


@dataclasses.dataclass
class Shipped:
    """A folder's files in the object store, to be rebuilt on the hosts that need it. ``key`` names its
    content (a bundle's manifest sha256): a host keeps one copy per key."""

    key: str
    ref: Any  # an ObjectRef held inside this object, so a task gets it unresolved and fetches only if it must
    nbytes: int
    files: int

    def local_path(self) -> str:
        """This host's copy, fetched and written the first time any task here asks (one fetch per host)."""
        def fetch(staging: Path) -> Dict[str, Any]:
            import ray

            from ascsw.runtime.paths import confined

            t0 = time.perf_counter()
            files: Dict[str, bytes] = ray.get(self.ref)
            for name, data in files.items():  # names from the driver's checked manifest; confined all the same
                target = confined(staging, name, "shipped file")
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            return {"key": self.key, "bytes": sum(len(d) for d in files.values()), "files": len(files),
                    "seconds": time.perf_counter() - t0, "pid": os.getpid(), "time": time.time(), **this_host()}

        return _install(self.key, fetch)


def keep_as_shipped(folder: str, key: str) -> str:
    """On a worker: a folder this host made itself (an export) registered as its copy of the shipment ``key``,
    so that the bytes are not fetched back to the host that made them (nothing is logged: nothing travelled)."""
    import shutil

    def copy(staging: Path) -> None:
        shutil.copytree(folder, staging, dirs_exist_ok=True)

    return _install(key, copy)


# --------------------------------------------------------------------------------------------- tasks

def _unit_log(event: str, label: str, host: Dict[str, Any]) -> None:
    folder = os.environ.get(UNIT_LOG_ENV)
    if not folder:
        return
    line = json.dumps({"event": event, "unit": label, "ip": host["ip"], "pid": os.getpid(), "time": time.time()})
    with open(Path(folder) / f"{host['ip']}.jsonl", "a") as f:
        f.write(line + "\n")


def _execute(fn: Callable, item: Any, label: str, *args: Any):
    """What runs on a worker: the function, timed and labelled with the host that ran it."""
    host = this_host()
    _SHIPPED_HERE.clear()
    started = time.time()
    _unit_log("start", label, host)
    t0 = time.perf_counter()
    value = fn(item, *args)
    shipping = sum(e["seconds"] for e in _SHIPPED_HERE)  # a host's first unit also fetches; counted apart
    compute = time.perf_counter() - t0 - shipping
    _unit_log("end", label, host)
    return value, {"host": host["ip"], "hostname": host["hostname"], "pid": os.getpid(), "started": started,
                   "finished": time.time(), "compute_s": compute, "shipped": list(_SHIPPED_HERE)}


@dataclasses.dataclass
class Outcome:
    """One item's end: its value, or why there is none; where it ran and how many attempts it took."""

    item: Any
    label: str
    ok: bool
    value: Any = None
    error: Optional[str] = None
    attempts: int = 0
    lost: List[Dict[str, Any]] = dataclasses.field(default_factory=list)  # attempts lost with their worker/host
    timing: Dict[str, Any] = dataclasses.field(default_factory=dict)  # the finished attempt's

    @property
    def host(self) -> Optional[str]:
        return self.timing.get("host")


def _lost_host(exc: BaseException) -> Optional[str]:
    ip = getattr(exc, "node_ip", None) or getattr(exc, "node_ip_address", None)
    if ip:
        return str(ip)
    text = str(exc)
    marker = "Node IP: "
    return text.split(marker, 1)[1].split(",", 1)[0].strip() if marker in text else None


class Cluster:
    """A connection to the Ray cluster at ``address`` for the duration of a ``with`` block."""

    def __init__(self, address: str, option: str = "--ray", head_lost_after_s: Optional[float] = None):
        if head_lost_after_s is None:
            head_lost_after_s = _positive_env(HEAD_TIMEOUT_ENV, HEAD_LOST_AFTER_S)
        self.address, self.option, self.head_lost_after_s = address, option, head_lost_after_s
        self.node_list: List[Dict[str, Any]] = []
        self.ray = None
        self.outcomes: List[Outcome] = []  # every item finished through this connection, in finishing order
        self.connect_s = 0.0

    def __enter__(self) -> "Cluster":
        check_reachable(self.address, self.option)
        ray = ray_module()
        t0 = time.perf_counter()
        extra = {"_node_ip_address": os.environ[NODE_IP_ENV]} if os.environ.get(NODE_IP_ENV) else {}
        try:
            ray.init(address=self.address, ignore_reinit_error=True, log_to_driver=False, logging_level="ERROR",
                     **extra)
        except Exception as exc:  # ConnectionError, AuthenticationError, RuntimeError... all mean: no usable cluster
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            hint = " (the cluster uses token authentication: set RAY_AUTH_TOKEN to its token)" if "uth" in first else ""
            raise AscswError(f"{self.option} {self.address}: cannot connect: {first[:200]}{hint}") from None
        self.ray = ray
        self.connect_s = time.perf_counter() - t0
        self._remote = ray.remote(max_retries=0, retry_exceptions=False)(_execute)
        # asked now, while the head answers: after the head is lost, any question to it blocks for a minute
        self.node_list = self.nodes()
        return self

    def __exit__(self, *exc) -> None:
        if self.ray is not None:
            self.ray.shutdown()
            self.ray = None

    # ----------------------------------------------------------------------------------------- inputs

    def put(self, value: Any) -> Any:
        return self.ray.put(value)

    def ship(self, files: Dict[str, bytes], key: str) -> Shipped:
        """A folder's files (name -> bytes) into the object store once, for :meth:`Shipped.local_path`."""
        return Shipped(key=key, ref=self.ray.put(files), nbytes=sum(len(d) for d in files.values()), files=len(files))

    def nodes(self) -> List[Dict[str, Any]]:
        return [{"host": n["NodeManagerAddress"], "alive": bool(n["Alive"]), "cpus": n["Resources"].get("CPU", 0)}
                for n in self.ray.nodes()]

    # ----------------------------------------------------------------------------------------- running

    def map(self, fn: Callable, items: Sequence[Any], args: Sequence[Any] = (),
            on_outcome: Optional[Callable[[Outcome], None]] = None, retries: int = RETRIES, num_cpus: float = 1,
            label: Callable[[Any], str] = str) -> List[Outcome]:
        """``fn(item, *args)`` for every item, one task each; outcomes reported as they finish and returned in
        the items' order. ObjectRefs among ``args`` reach ``fn`` resolved (Ray fetches them to the host)."""
        ray = self.ray
        task = self._remote.options(num_cpus=num_cpus)
        outcomes = [Outcome(item=it, label=label(it), ok=False) for it in items]
        pending: Dict[Any, int] = {}
        submitted: Dict[int, float] = {}

        def submit(i: int) -> None:
            outcomes[i].attempts += 1
            submitted[i] = time.time()
            pending[task.remote(fn, items[i], outcomes[i].label, *args)] = i

        for i in range(len(items)):
            submit(i)
        try:
            self._gather(outcomes, pending, submitted, submit, on_outcome, retries)
        except BaseException as exc:  # Ctrl-C, SIGTERM, a full disk reported by on_outcome: nothing left running
            if not isinstance(exc, HeadLost):  # without its head the cluster cannot cancel; its workers go with it
                for ref in pending:
                    try:
                        ray.cancel(ref, force=True)
                    except Exception:  # finished meanwhile, or the cluster is gone
                        pass
            raise
        return outcomes

    def _gather(self, outcomes: List[Outcome], pending: Dict[Any, int], submitted: Dict[int, float],
                submit: Callable[[int], None], on_outcome: Optional[Callable[[Outcome], None]], retries: int) -> None:
        ray = self.ray
        head_silent_since: Optional[float] = None
        head_checked = time.monotonic()
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_S)
            if time.monotonic() - head_checked >= POLL_S:  # also while results arrive: leased workers go on
                head_silent_since = self._check_head(head_silent_since)  # without a head, for a while
                head_checked = time.monotonic()
            if not done:
                continue
            i = pending.pop(done[0])
            o = outcomes[i]
            try:
                o.value, o.timing = ray.get(done[0])
                o.ok = True
                o.timing = {**o.timing, "submitted": submitted[i], "received": time.time()}
            except ray.exceptions.RayTaskError as exc:  # the function raised: this item's failure, not the host's
                cause = getattr(exc, "cause", None) or exc
                where = f" (on {exc.ip})" if getattr(exc, "ip", None) else ""
                o.error = f"{type(cause).__name__}{where}: {str(cause).strip()[:300]}"
            except ray.exceptions.TaskCancelledError:
                o.error = "cancelled"
            except ray.exceptions.RayError as exc:  # the worker or its host is gone: try again elsewhere
                o.lost.append({"host": _lost_host(exc), "error": type(exc).__name__, "time": time.time()})
                if o.attempts <= retries:
                    submit(i)
                    continue
                o.error = f"worker lost {o.attempts} times ({type(exc).__name__}); gave up"
            self.outcomes.append(o)
            if on_outcome is not None:
                on_outcome(o)

    def run(self, fn: Callable, item: Any, args: Sequence[Any] = (), num_cpus: float = 1,
            label: Optional[str] = None) -> Outcome:
        """One task; its failure (after the retries) is an error naming the function."""
        o = self.map(fn, [item], args, num_cpus=num_cpus, label=lambda _: label or getattr(fn, "__name__", "task"))[0]
        if not o.ok:
            raise AscswError(f"{self.option} {self.address}: {getattr(fn, '__name__', fn)} failed on the cluster: "
                             f"{o.error}")
        return o

    def _check_head(self, silent_since: Optional[float]) -> Optional[float]:
        if self.address in ("auto", "local"):
            return None
        try:
            socket.create_connection(split_address(self.address), timeout=min(1.0, self.head_lost_after_s)).close()
            return None
        except OSError as exc:
            now = time.monotonic()
            silent_since = silent_since or now
            if now - silent_since >= self.head_lost_after_s:
                raise HeadLost(f"{self.option} {self.address}: lost the cluster's head: its GCS has not answered for "
                               f"{now - silent_since:.0f} s ({exc})") from None
            return silent_since

    def summary(self) -> Dict[str, Any]:
        """Where this connection's units ran, what was lost, what was shipped, and the time around the compute."""
        alive = [n for n in self.node_list if n["alive"]]
        return {"address": self.address, "connect_s": self.connect_s, "nodes": len(alive),
                "cpus": sum(n["cpus"] for n in alive), **summarise(self.outcomes)}


def summarise(outcomes: Sequence[Outcome]) -> Dict[str, Any]:
    """Per host: units finished, copies shipped (bytes); the attempts lost; and per unit the overhead around
    its compute: dispatch (submitted, or its worker's previous unit done, until it starts), return (done until
    the driver has the result). Start and end are the worker's clock, submit and receive the driver's: the
    figures hold where the clocks agree (one machine, or hosts kept in sync by NTP to well under a millisecond)."""
    hosts: Dict[str, Dict[str, Any]] = {}
    per_unit = []
    last_end: Dict[tuple, float] = {}
    for o in sorted((o for o in outcomes if o.ok), key=lambda o: o.timing["started"]):
        t = o.timing
        h = hosts.setdefault(t["host"], {"units": 0, "compute_s": 0.0, "shipped_copies": 0, "shipped_bytes": 0})
        h["units"] += 1
        h["compute_s"] += t["compute_s"]
        for s in t.get("shipped", []):
            h["shipped_copies"] += 1
            h["shipped_bytes"] += s["bytes"]
        worker = (t["host"], t["pid"])
        ready = max(t["submitted"], last_end.get(worker, t["submitted"]))
        last_end[worker] = t["finished"]
        wall = t["finished"] - t["started"]
        per_unit.append({"unit": o.label, "host": t["host"], "compute_s": t["compute_s"],
                         "in_task_s": wall - t["compute_s"], "dispatch_s": max(0.0, t["started"] - ready),
                         "return_s": max(0.0, t["received"] - t["finished"]),
                         "shipping_s": sum(s["seconds"] for s in t.get("shipped", [])), "attempts": o.attempts})
        # in_task_s: the task's own wall time beyond the compute (shipping included)
    lost = [{"unit": o.label, **lost} for o in outcomes for lost in o.lost]
    return {"hosts": hosts, "lost_attempts": lost, "units": per_unit}
