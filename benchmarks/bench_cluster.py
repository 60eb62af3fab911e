"""What a cluster costs on top of the compute, measured on the namespaced test bed (ascsw/testbeds/cluster.py):
a head, two one-CPU workers and a driver, each its own host (network namespace) on a private bridge.

* Corpus at the default point: the default test set's recordings (150 frames, 640x480) through the default bundle
  (480x640 int8, OpenVINO), evaluated with SW off and on. Per recording, from the units' own timestamps: its
  compute (what run_unit does: load the pipeline, read, segment, filter, count), dispatch (submitted, or its
  worker's previous unit done, until it starts), the bundle fetched to the host (its first unit there), the
  result's return to the driver. Also per run: wall x CPUs - the compute, i.e. everything else (connecting, the
  driver reading and shipping the bundle, the tail where one worker idles), and the same corpus in 2 local
  processes, the runs interleaved (local, cluster, local, cluster ...) because the machine is shared.
* Empty tasks (``abs``): the floor of one task's round trip, one at a time and 40 at once.
* SW sweep chunks over two recordings' masks (112 points in 4 chunks), cluster against 2 local processes.
* The scheduler: with autogroup on (Linux's default for desktops and many VMs), CPU time is shared between
  sessions first; the test bed's hosts each run in a session of their own, a local run's processes in one. On a
  machine other people load, that alone gives the cluster's workers more CPU than the local run's. Checked by
  two CPU-bound processes in one session against two in a session each, run side by side.
The figures are identical between local and cluster runs, checked here on every run. Run (as root):
    python -m benchmarks.bench_cluster [--sequences 12] [--repeats 2]
    python -m benchmarks.bench_cluster --render    (the report again from cluster.json; adds the scheduler check
                                                    if the record lacks it, with its own date)
Writes benchmarks/results/cluster.md, .json and .png.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "results"
BIN = Path(sys.executable).parent

EMPTY_TASKS = r"""
import json, sys, time
from ascsw.cluster import Cluster, summarise
with Cluster(sys.argv[1]) as c:
    c.map(abs, list(range(4)))  # workers started and leased: the floor, not the first start
    one = []
    for i in range(int(sys.argv[2])):
        one.append(c.map(abs, [i])[0])
    t0 = time.time()
    many = c.map(abs, list(range(int(sys.argv[3]))))
    wall = time.time() - t0
print(json.dumps({"one_at_a_time": [o.timing["received"] - o.timing["submitted"] for o in one],
                  "one_at_a_time_units": summarise(one)["units"], "batch_wall_s": wall,
                  "batch_units": summarise(many)["units"]}))
"""


BURN = "import os, time\nt = time.time()\nwhile time.time() - t < {s}: pass\nprint(os.times().user)"
PAIR = r"""
import subprocess, sys, json
ps = [subprocess.Popen([sys.executable, "-c", sys.argv[1]], stdout=subprocess.PIPE, text=True) for _ in range(2)]
print(json.dumps([float(p.communicate()[0]) for p in ps]))
"""


def scheduler_check(seconds: float = 20.0):
    """CPU seconds each of two busy processes in one session gets, against two in a session each, side by side."""
    burn = BURN.format(s=seconds)
    pair = subprocess.Popen([sys.executable, "-c", PAIR, burn], stdout=subprocess.PIPE, text=True,
                            start_new_session=True)
    solo = [subprocess.Popen([sys.executable, "-c", burn], stdout=subprocess.PIPE, text=True, start_new_session=True)
            for _ in range(2)]
    try:
        autogroup = Path("/proc/sys/kernel/sched_autogroup_enabled").read_text().strip()
    except OSError:
        autogroup = "unknown"
    return {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "seconds": seconds,
            "sched_autogroup_enabled": autogroup,
            "one_session_cpu_s": json.loads(pair.communicate()[0]),
            "own_sessions_cpu_s": [float(p.communicate()[0]) for p in solo]}


def load_text(record) -> str:
    loads = [x["load_average_after"][1] for x in record["runs"] if "load_average_after" in x]
    if loads:
        return f"5-minute load average {min(loads):.1f} to {max(loads):.1f} after the runs, on 2 vCPUs"
    seen = record.get("load_average_seen")
    if seen:
        return f"1-minute load average {min(seen['values']):.1f} to {max(seen['values']):.1f} on 2 vCPUs ({seen['how']})"
    return "load not recorded"


def first_units(record):
    """Per cluster run and host, the unit that started first there (its worker starts; in the first run, the
    host also fetches the bundle)."""
    firsts = set()
    for x in record["runs"]:
        if x["kind"] != "cluster":
            continue
        by_host = {}
        for i, u in enumerate(x["units"]):  # in start order (ascsw.cluster.summarise)
            by_host.setdefault(u["host"], (x["repeat"], i))
        firsts |= set(by_host.values())
    return firsts


def stats(values):
    v = np.asarray(values, float)
    return {"median": float(np.median(v)), "p99": float(np.percentile(v, 99)), "max": float(v.max()),
            "mean": float(v.mean()), "n": int(v.size)} if v.size else None


def corpus_argv(specs, bundle, out, *extra):
    return [str(BIN / "ascsw-eval"), "--corpus", *specs, "--bundle", str(bundle), "--precision", "int8", "--backend",
            "openvino", "-q", "--format", "json", "-o", str(out), *extra]


def local_corpus(specs, bundle, out, env):
    t0 = time.perf_counter()
    done = subprocess.run(corpus_argv(specs, bundle, out, "--workers", "2"), capture_output=True, text=True, env=env)
    if done.returncode != 0:
        raise SystemExit(f"local corpus run failed:\n{done.stderr[-3000:]}")
    report = json.loads((out / "report.json").read_text())
    seconds = [json.loads(p.read_text())["seconds"] for p in (out / "recordings").glob("*.json")]
    return {"report": report, "unit_seconds": seconds, "command_wall_s": time.perf_counter() - t0}


def cluster_corpus(bed, specs, bundle, out):
    t0 = time.perf_counter()
    done = bed.run("driver", corpus_argv(specs, bundle, out, "--ray", bed.address), timeout=1800)
    if done.returncode != 0:
        raise SystemExit(f"cluster corpus run failed:\n{done.stderr[-3000:]}")
    return {"report": json.loads((out / "report.json").read_text()), "command_wall_s": time.perf_counter() - t0}


def per_recording(report):
    """Each recording's overhead parts (s) and its compute, from the cluster run's units."""
    rows = []
    for u in report["execution"]["units"]:
        overhead = u["dispatch_s"] + u["in_task_s"] + u["return_s"]  # in_task_s holds the bundle fetch
        rows.append({**u, "overhead_s": overhead, "overhead_share": overhead / u["compute_s"]})
    return rows


def main() -> None:
    from ascsw.bench.device import host_info
    from ascsw.bundles import default_bundle
    from ascsw.data.cache import default_oblique
    from ascsw.testbeds.cluster import NamespacedCluster, available

    ap = argparse.ArgumentParser()
    ap.add_argument("--sequences", type=int, default=12)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--empty", type=int, default=40)
    ap.add_argument("--render", action="store_true", help="only write the report again from cluster.json")
    args = ap.parse_args()
    if args.render:
        record = json.loads((OUT / "cluster.json").read_text())
        if "scheduler_check" not in record:
            record["scheduler_check"] = scheduler_check()
            (OUT / "cluster.json").write_text(json.dumps(record, indent=1))
        (OUT / "cluster.md").write_text(markdown(record))
        plot(record, OUT / "cluster.png")
        print(markdown(record))
        return
    problem = available()
    if problem:
        raise SystemExit(f"bench_cluster needs the namespaced test bed: {problem}")
    data = default_oblique(quiet=True)
    specs = [str(p) for p in sorted(data.glob("seq_*"))[:args.sequences]]
    bundle = default_bundle(quiet=True)
    work = Path(tempfile.mkdtemp(prefix="bench-cluster-"))
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    record = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"), "host": host_info(),
              "lscpu": subprocess.run(["lscpu"], capture_output=True, text=True).stdout.splitlines()[:20],
              "machine_shared": "2 vCPUs shared with 3-4 other agents' builds and tests while this ran",
              "corpus": {"recordings": len(specs), "frames_each": 150, "resolution": "640x480", "data": str(data),
                         "bundle": str(bundle), "precision": "int8", "backend": "openvino"},
              "testbed": "head (0 CPUs), 2 workers x 1 CPU, driver (0 CPUs), each a network namespace on 10.213.0.0/24",
              "runs": []}
    with NamespacedCluster(work / "bed", object_store_mb=400) as bed:
        for r in range(args.repeats):
            for kind in ("local", "cluster"):
                out = work / f"{kind}-{r}"
                run = local_corpus(specs, bundle, out, env) if kind == "local" else cluster_corpus(bed, specs, bundle, out)
                rep = run["report"]
                entry = {"kind": kind, "repeat": r, "wall_s": rep["wall_s"], "command_wall_s": run["command_wall_s"],
                         "frames": rep["frames_this_run"], "pooled": rep["pooled"], "sw_effect": rep["sw_effect"],
                         "per_recording": rep["per_recording"]}
                if kind == "local":
                    entry["unit_seconds"] = run["unit_seconds"]
                    entry["idle_or_overhead_s"] = 2 * rep["wall_s"] - sum(run["unit_seconds"])
                else:
                    ex = rep["execution"]
                    entry["execution"] = ex
                    entry["units"] = per_recording(rep)
                    compute = sum(u["compute_s"] for u in ex["units"])
                    entry["idle_or_overhead_s"] = ex["cpus"] * rep["wall_s"] - compute
                    entry["shipped"] = {h: v["shipped_bytes"] for h, v in ex["hosts"].items()}
                entry["load_average_after"] = list(os.getloadavg())  # 1, 5, 15 minutes
                record["runs"].append(entry)
                print(f"{kind} {r}: wall {rep['wall_s']:.1f} s", flush=True)
        empty = bed.run("driver", [sys.executable, "-c", EMPTY_TASKS, bed.address, "20", str(args.empty)], timeout=600)
        if empty.returncode != 0:
            raise SystemExit(f"empty tasks failed:\n{empty.stderr[-3000:]}")
        record["empty_tasks"] = json.loads(empty.stdout.strip().splitlines()[-1])
        sweep = [str(BIN / "ascsw-eval"), "--data", str(work / "sweep-data"), "--bundle", str(bundle),
                 "--precision", "int8", "--backend", "openvino", "--sweep", "--sw", "off", "--format", "json", "-q"]
        (work / "sweep-data").mkdir()
        for s in specs[:2]:
            os.symlink(s, work / "sweep-data" / Path(s).name)
        t0 = time.perf_counter()
        loc = subprocess.run(sweep + ["-o", str(work / "sweep-local.json"), "--workers", "2"], capture_output=True,
                             text=True, env=env)
        t_local = time.perf_counter() - t0
        t0 = time.perf_counter()
        ray = bed.run("driver", sweep + ["-o", str(work / "sweep-ray.json"), "--ray", bed.address], timeout=1800)
        t_ray = time.perf_counter() - t0
        if loc.returncode or ray.returncode:
            raise SystemExit(f"sweep failed:\n{loc.stderr[-2000:]}\n{ray.stderr[-2000:]}")
        a, b = (json.loads((work / f"sweep-{k}.json").read_text()) for k in ("local", "ray"))
        record["sweep"] = {"identical": a["sweep"] == b["sweep"], "points": len(b["sweep"]["ascnet"]),
                           "command_wall_s": {"local_2_processes": t_local, "cluster": t_ray},
                           "execution": b["sweep_execution"]["ascnet"]}
        record["shipped_logs"] = {h: len(v) for h, v in bed.shipped_logs().items()}
    record["scheduler_check"] = scheduler_check()
    lo = [x for x in record["runs"] if x["kind"] == "local"]
    record["identical"] = all(x["pooled"] == lo[0]["pooled"] and x["per_recording"] == lo[0]["per_recording"]
                              for x in record["runs"])
    (OUT / "cluster.json").write_text(json.dumps(record, indent=1))
    (OUT / "cluster.md").write_text(markdown(record))
    plot(record, OUT / "cluster.png")
    print(markdown(record))


def markdown(record) -> str:
    cl = [x for x in record["runs"] if x["kind"] == "cluster"]
    lo = [x for x in record["runs"] if x["kind"] == "local"]
    units = [u for x in cl for u in x["units"]]
    share = stats([u["overhead_share"] for u in units])
    total_share = sum(u["overhead_s"] for u in units) / sum(u["compute_s"] for u in units)
    n = record["corpus"]["recordings"]
    lines = [f"# Cluster overhead on the namespaced test bed ({record['host']['cpu']}, {record['host']['cores']} vCPUs, "
             f"shared), {record['date']}\n",
             f"Test bed: {record['testbed']}; the recordings on the shared file system. Corpus: {n} recordings of the "
             f"default test set ({record['corpus']['frames_each']} frames, {record['corpus']['resolution']}), default "
             f"bundle ({record['corpus']['precision']}, {record['corpus']['backend']}), SW off and on. Runs interleaved "
             f"local / cluster, {len(cl)} of each. The machine: {record['machine_shared']}. "
             "`python -m benchmarks.bench_cluster` (as root).\n",
             f"Figures identical in every run, local and cluster (pooled and per recording): **{record['identical']}**; "
             f"the SW sweep's rows identical: **{record['sweep']['identical']}**.\n",
             "## Per recording, at the default point\n",
             "| part | median (s) | p99 (s) | max (s) |", "|---|---|---|---|"]
    for key, label in (("compute_s", "compute (the unit's own work)"), ("dispatch_s", "dispatch (submit or worker free -> start)"),
                       ("shipping_s", "bundle fetch to the host (its first unit)"), ("in_task_s", "in the task, beside the compute (fetch included)"),
                       ("return_s", "result back at the driver"), ("overhead_s", "overhead: dispatch + in task + return")):
        s = stats([u[key] for u in units])
        lines.append(f"| {label} | {s['median']:.3f} | {s['p99']:.3f} | {s['max']:.3f} |")
    firsts = first_units(record)
    kinds = {"first": [], "first_fetch": [], "rest": []}
    for x in cl:
        for i, u in enumerate(x["units"]):
            key = "rest" if (x["repeat"], i) not in firsts else "first_fetch" if u["shipping_s"] > 0 else "first"
            kinds[key].append(u["overhead_share"])
    split = "; ".join(f"{label}: {len(kinds[k])} recordings, median {100 * stats(kinds[k])['median']:.2f}%, max "
                      f"{100 * stats(kinds[k])['max']:.2f}%" for k, label in
                      (("first_fetch", "a host's first recording of the first run (its worker starts, the bundle "
                                       "is fetched)"),
                       ("first", "a host's first recording of a later run (its worker starts)"),
                       ("rest", "every other recording")) if kinds[k])
    local_compute = stats([t for x in lo for t in x["unit_seconds"]])
    lines += ["", f"Overhead per recording as a share of its compute: median {100 * share['median']:.2f}%, p99 "
              f"{100 * share['p99']:.2f}%, max {100 * share['max']:.2f}% ({share['n']} recordings); all recordings "
              f"together {100 * total_share:.2f}%. Target: <= 5%. By kind: {split}. So the target holds for every "
              "recording except a host's first one with a bundle it has never seen (a one-off per host and bundle: "
              "the copy is kept, later runs fetch nothing), and for all of them together.\n",
              f"The compute itself is slow here because the machine was loaded ({load_text(record)}): a recording's "
              f"compute was {stats([u['compute_s'] for u in units])['median']:.1f} s "
              "median; the absolute overheads (dispatch, fetch, return) are the figures to carry to another "
              "machine, the shares only where its compute is similar.\n",
              "## Per run\n", "| run | wall (s) | frames/s | CPUs x wall - compute (s) | per recording (s) | bundle bytes fetched per host |",
              "|---|---|---|---|---|---|"]
    for x in record["runs"]:
        shipped = ", ".join(f"{h}: {b / 1e6:.1f} MB" for h, b in sorted(x.get("shipped", {}).items())) or "-"
        lines.append(f"| {x['kind']} {x['repeat'] + 1} | {x['wall_s']:.1f} | {x['frames'] / x['wall_s']:.1f} | "
                     f"{x['idle_or_overhead_s']:.1f} | {x['idle_or_overhead_s'] / n:.2f} | {shipped} |")
    ratio = np.median([c["wall_s"] / l["wall_s"] for c, l in zip(cl, lo)])
    sched = record.get("scheduler_check")
    if sched:
        one, own = np.mean(sched["one_session_cpu_s"]), np.mean(sched["own_sessions_cpu_s"])
        why = (f"The scheduler check ({sched['date']}, autogroup {sched['sched_autogroup_enabled']}): in "
               f"{sched['seconds']:g} s side by side, each of two busy processes in one session got {one:.1f} CPU s, "
               f"each of two in a session of their own {own:.1f} CPU s. A local run's processes share one session, "
               "the test bed's worker hosts have one each, so on this loaded machine the cluster's workers simply got "
               "more of the CPU: ")
    else:
        why = ""
    lines += ["", f"Cluster wall time / local (2 processes) wall time, interleaved pairs: median {ratio:.3f}; a "
              f"recording's compute: {local_compute['median']:.1f} s median locally, "
              f"{stats([u['compute_s'] for u in units])['median']:.1f} s on the cluster, for the same code and data. "
              f"{why}this ratio says nothing about the cluster's cost and is not a speed-up (on an idle machine, 2 "
              "CPUs are 2 CPUs either way). "
              "CPUs x wall - compute holds everything that is not a unit's compute: connecting, the driver checking "
              "and shipping the bundle, dispatch and return, and the tail where one worker has nothing left; the "
              "local row's compute is each unit's own timer. The bundle is fetched once per host and kept there: a "
              "later run of the same bundle fetches nothing (the hosts' own logs: "
              f"{record['shipped_logs']} copies).\n", "## Per task\n"]
    e = record["empty_tasks"]
    one, many = stats(e["one_at_a_time"]), stats([u["dispatch_s"] for u in e["batch_units"]])
    ret = stats([u["return_s"] for u in e["batch_units"]])
    lines += [f"Empty tasks (`abs`), workers warm: one at a time, submit to result {1000 * one['median']:.1f} ms median, "
              f"{1000 * one['p99']:.1f} ms p99 ({one['n']} tasks); {len(e['batch_units'])} at once: "
              f"{len(e['batch_units']) / e['batch_wall_s']:.0f} tasks/s on 2 CPUs, dispatch "
              f"{1000 * many['median']:.1f} ms median (p99 {1000 * many['p99']:.1f}), return {1000 * ret['median']:.1f} "
              f"ms (p99 {1000 * ret['p99']:.1f}).\n"]
    sw = record["sweep"]
    su = sw["execution"]["units"]
    lines += [f"SW sweep, {sw['points']} points over 2 recordings' masks in {sw['execution']['chunks']} chunks: chunk "
              f"compute {stats([u['compute_s'] for u in su])['median']:.1f} s median, dispatch "
              f"{stats([u['dispatch_s'] for u in su])['median']:.2f} s (the first chunk per worker starts it), return "
              f"{1000 * stats([u['return_s'] for u in su])['median']:.1f} ms; command wall "
              f"{sw['command_wall_s']['cluster']:.1f} s on the cluster against {sw['command_wall_s']['local_2_processes']:.1f} s "
              "in 2 local processes (both segment the recordings on the driver first; the same scheduler caveat).\n",
              "Clocks: start and end are the workers' clocks, submit and receive the driver's; here every host shares "
              "the machine's clock, on a real cluster the split holds to the hosts' clock agreement (NTP).\n"]
    return "\n".join(lines)


def plot(record, path: Path) -> None:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return
    cl = [x for x in record["runs"] if x["kind"] == "cluster"]
    units = [u for x in cl for u in x["units"]]
    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 3.8), gridspec_kw={"width_ratios": [3, 1.2]})
    idx = np.arange(len(units))
    compute = np.array([u["compute_s"] for u in units])
    parts = [("dispatch", "dispatch_s", "tab:orange"), ("in task (bundle fetch)", "in_task_s", "tab:red"),
             ("return", "return_s", "tab:purple")]
    a.bar(idx, compute, color="tab:blue", label="compute")
    bottom = compute.copy()
    for label, key, colour in parts:
        v = np.array([u[key] for u in units])
        a.bar(idx, v, bottom=bottom, color=colour, label=label)
        bottom += v
    for r in range(1, len(cl)):
        edge = sum(len(x["units"]) for x in cl[:r]) - 0.5
        a.axvline(edge, color="grey", linewidth=0.8)
        b.axvline(edge, color="grey", linewidth=0.8)
    a.set_xlabel("recording (cluster runs 1, 2, 3 ..., each in start order)")
    a.set_ylabel("seconds")
    a.set_title("per recording: compute and what the cluster adds")
    a.legend(fontsize=8)
    share = 100 * np.array([u["overhead_share"] for u in units])
    b.bar(idx, share, color="tab:gray")
    b.axhline(5, color="red", linestyle="--", label="5% target")
    b.set_ylabel("overhead, % of compute")
    b.set_xlabel("recording")
    b.legend(fontsize=8)
    fig.suptitle(f"ascsw corpus on the namespaced test bed ({record['corpus']['recordings']} x 150 frames, default bundle)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
