#!/usr/bin/env python3
"""A Ray cluster of namespaced hosts on this machine, for checks by hand (as root; ascsw/testbeds/cluster.py).

    .venv/bin/python scripts/cluster_testbed.py up WORKDIR [--workers 2]    build it and leave it running
    .venv/bin/python scripts/cluster_testbed.py run WORKDIR HOST -- CMD...  run CMD on HOST (driver, head, w1 ...)
    .venv/bin/python scripts/cluster_testbed.py kill WORKDIR HOST           lose HOST: every process in it killed
    .venv/bin/python scripts/cluster_testbed.py restart WORKDIR             a fresh cluster on the same hosts
    .venv/bin/python scripts/cluster_testbed.py down WORKDIR                stop everything, delete the namespaces
    .venv/bin/python scripts/cluster_testbed.py check                       the test bed's tests (what CI runs)

A command run on a host gets the cluster's RAY_AUTH_TOKEN, the host's own TMPDIR and ASCSW_CACHE, and
ASCSW_RAY_NODE_IP; the address to give --ray is printed by `up`. Example, a corpus with w2 lost mid-run:
    scripts/cluster_testbed.py run /tmp/bed driver -- ascsw-eval --corpus DATA/seq_* --bundle B -o OUT --ray 10.213.0.1:6379 &
    scripts/cluster_testbed.py kill /tmp/bed w2
"""
import argparse
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from ascsw.errors import AscswError  # noqa: E402
from ascsw.testbeds.cluster import NamespacedCluster, teardown  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="what", required=True)
    up = sub.add_parser("up")
    up.add_argument("workdir")
    up.add_argument("--workers", type=int, default=2)
    up.add_argument("--cpus-per-worker", type=int, default=1)
    up.add_argument("--object-store-mb", type=int, default=128)
    run = sub.add_parser("run")
    run.add_argument("workdir")
    run.add_argument("host")
    run.add_argument("cmd", nargs=argparse.REMAINDER)
    for name in ("kill", "restart", "down"):
        p = sub.add_parser(name)
        p.add_argument("workdir")
        if name == "kill":
            p.add_argument("host")
    sub.add_parser("check")
    args = ap.parse_args(argv)
    try:
        if args.what == "up":
            bed = NamespacedCluster(Path(args.workdir), workers=args.workers, cpus_per_worker=args.cpus_per_worker,
                                    object_store_mb=args.object_store_mb, guard=False)  # left up until `down`
            print(f"test bed up in {bed.workdir}: hosts {bed.addresses}; --ray {bed.address}")
            return 0
        if args.what == "check":
            root = Path(__file__).resolve().parent.parent
            return subprocess.call([sys.executable, "-m", "pytest", "-m", "slow", "-v",
                                    str(root / "tests" / "testbeds"), str(root / "tests" / "test_cluster.py")], cwd=root)
        if args.what == "down":
            print(f"removed {', '.join(teardown(Path(args.workdir))) or 'nothing'}")
            return 0
        bed = NamespacedCluster.attach(Path(args.workdir))
        if args.what == "run":
            cmd = args.cmd[1:] if args.cmd[:1] == ["--"] else args.cmd
            if args.host not in bed.addresses or not cmd:
                raise AscswError(f"run HOST -- CMD: HOST is one of {', '.join(bed.addresses)}")
            return subprocess.call(["ip", "netns", "exec", bed.netns(args.host), *cmd], env=bed.env(args.host))
        if args.what == "kill":
            if args.host not in bed.addresses:
                raise AscswError(f"kill HOST: HOST is one of {', '.join(bed.addresses)}")
            print(f"{args.host}: {bed.kill_host(args.host)} processes killed")
        elif args.what == "restart":
            bed.restart()
            print(f"restarted: --ray {bed.address}")
        return 0
    except AscswError as exc:
        print(f"cluster_testbed: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    raise SystemExit(main())
