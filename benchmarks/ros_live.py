"""ascsw-node measured the way robotics teams measure nodes (ros2_benchmark's method) on a real ROS 1 graph.

A player in this process publishes 640x480 colour, aligned depth and camera_info at fixed rates (15, 30, 60 Hz)
and as fast as it can ("peak"), each message stamped when it is published (as ros2_benchmark's playback node
does, so that stamp -> publish latency is the node's end-to-end latency, transport included). For each rate a
fresh node runs the bundle; the node's own statistics (its summary and /diagnostics) give the dropped frames,
latency from stamp and from arrival to publication (p50/p90/p99) and CPU; a subscriber here counts what came out.
Beside every rate, in the same run, the offline pipeline (Pipeline.process on the same frames, this process) is
timed, so the two are compared on the same machine state.

Run with a Python that has rospy (scripts/ros_env.sh makes .venv-ros):

    source scripts/ros_env.sh
    .venv-ros/bin/python -m benchmarks.ros_live --bundle out/bundle -o benchmarks/results/ros_live
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List

import numpy as np

from ascsw.errors import AscswError
from benchmarks.common import checked_bundle, command, results_dir, sized

RATES = ("15", "30", "60", "peak")


def cpu_model() -> str:
    for line in open("/proc/cpuinfo"):
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def frames_for(n: int, seed: int):
    from ascsw.data.oblique import render_sequence

    seq = render_sequence(seed, 0, frames=n, width=640, height=480, supersample=1)
    return list(seq), seq.info["intrinsics"]


def offline(bundle: str, frames, k, threads) -> Dict[str, float]:
    """The pipeline alone on the same frames: p50 / p99 per frame and the rate it sustains."""
    from ascsw.runtime import Pipeline

    pipe = Pipeline.from_bundle(bundle, threads=threads,
                                camera_info={"k": [k["fx"], 0, k["cx"], 0, k["fy"], k["cy"], 0, 0, 1],
                                             "width": k["width"], "height": k["height"]})
    for f in frames[:5]:
        pipe.process(f.rgb, f.depth)  # warm-up
    times = []
    for f in frames:
        t0 = time.perf_counter()
        pipe.process(f.rgb, f.depth)
        times.append((time.perf_counter() - t0) * 1e3)
    times.sort()
    p = lambda q: times[min(len(times) - 1, int(round(q / 100 * (len(times) - 1))))]  # noqa: E731
    return {"p50_ms": p(50), "p90_ms": p(90), "p99_ms": p(99), "sustained_hz": 1000.0 / float(np.mean(times)),
            "segmenter": pipe.segmenter.describe()}


class Player:
    """Publishes pre-built messages at a rate, re-stamped at publication; counts the node's outputs."""

    def __init__(self, frames, k):
        import rospy
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import CameraInfo, Image

        from ascsw.runtime.io.ros_messages import image_fields

        self.rospy = rospy
        self.pubs = {"colour": rospy.Publisher("/camera/color/image_raw", Image, queue_size=1),
                     "depth": rospy.Publisher("/camera/aligned_depth_to_color/image_raw", Image, queue_size=1),
                     "info": rospy.Publisher("/camera/aligned_depth_to_color/camera_info", CameraInfo, queue_size=1)}
        self.msgs = []
        for f in frames:
            pair = []
            for arr in (f.rgb, f.depth):
                h, w, enc, step, data = image_fields(arr)
                m = Image(height=h, width=w, encoding=enc, is_bigendian=0, step=step, data=data)
                m.header.frame_id = "camera_color_optical_frame"
                pair.append(m)
            self.msgs.append(pair)
        self.info = CameraInfo(height=k["height"], width=k["width"], distortion_model="plumb_bob",
                               K=[k["fx"], 0, k["cx"], 0, k["fy"], k["cy"], 0, 0, 1])
        self.info.header.frame_id = "camera_color_optical_frame"
        self.outputs: List[float] = []
        self.diagnostics: List[Dict[str, str]] = []
        rospy.Subscriber("/ascsw/cable_mask", Image, lambda m: self.outputs.append(time.monotonic()), queue_size=100,
                         buff_size=1 << 25)
        rospy.Subscriber("/diagnostics", DiagnosticArray, self._diag, queue_size=100)

    def _diag(self, msg) -> None:
        for status in msg.status:
            self.diagnostics.append({kv.key: kv.value for kv in status.values})

    def play(self, rate: str, seconds: float) -> Dict[str, float]:
        rospy = self.rospy
        period = None if rate == "peak" else 1.0 / float(rate)
        self.outputs.clear()
        self.diagnostics.clear()
        sent, t0 = 0, time.monotonic()
        next_t = t0
        while time.monotonic() - t0 < seconds:
            colour, depth = self.msgs[sent % len(self.msgs)]
            stamp = rospy.Time.now()
            self.info.header.stamp = colour.header.stamp = stamp
            depth.header.stamp = stamp + rospy.Duration(0, 3_000_000)
            self.pubs["info"].publish(self.info)
            self.pubs["colour"].publish(colour)
            self.pubs["depth"].publish(depth)
            sent += 1
            if period is not None:
                next_t += period
                time.sleep(max(0.0, next_t - time.monotonic()))
        elapsed = time.monotonic() - t0
        time.sleep(1.5)  # the last outputs and one more diagnostics period
        outs = [t for t in self.outputs if t <= t0 + elapsed + 0.5]
        return {"sent": sent, "seconds": elapsed, "input_hz": sent / elapsed, "output_hz": len(outs) / elapsed}


def run_rate(graph, player: Player, bundle: str, rate: str, seconds: float, threads, work: Path) -> Dict[str, Any]:
    from ascsw.testbeds.ros1 import read_log

    summary = work / f"summary_{rate}.json"
    cmd = [sys.executable, "-m", "ascsw.cli.node", "--ros", "1", "--bundle", bundle, "--summary-json", str(summary)]
    if threads:
        cmd += ["--threads", str(threads)]
    node = graph.start(f"node_{rate}", cmd)
    graph.wait_for("subscribers", ["/camera/color/image_raw", "/camera/aligned_depth_to_color/image_raw"], proc=node)
    time.sleep(1.0)  # connections to the player made
    played = player.play(rate, seconds)
    if graph.stop(node, signal.SIGTERM) != 0:
        raise RuntimeError(f"the node failed at {rate}:\n{read_log(node)}")
    s = json.loads(summary.read_text())
    cpu = [float(d["CPU (% of one core)"]) for d in player.diagnostics if float(d.get("input rate (Hz)", 0)) > 0]
    return {"rate": rate, **played, "received": s["received"], "received_hz": s["received"] / played["seconds"], "processed": s["processed"], "dropped": s["dropped"],
            "failed": s["failed"], "dropped_percent": 100.0 * s["dropped"] / max(1, s["received"]),
            "latency_stamp_ms": s["latency_stamp_ms"], "latency_arrival_ms": s["latency_arrival_ms"],
            "stages_ms": s["stages_ms"], "cpu_percent": float(np.median(cpu)) if cpu else None,
            "accounted": s["received"] == s["processed"] + s["dropped"] + s["failed"]}


def markdown(result: Dict[str, Any]) -> str:
    lines = [f"# ascsw-node live on ROS 1 ({result['ros']})", "",
             f"Machine: {result['cpu']}, {result['cores']} cores (shared); Python {result['python']}; "
             f"{result['segmenter']}; bundle {result['bundle']}; {result['seconds']:.0f} s per rate, 640x480 "
             "colour + aligned 16UC1 depth + camera_info, stamped at publication. Command: "
             f"`{result['command']}`.", "",
             "| input | sent / received (Hz) | out (Hz) | dropped | failed | latency stamp->publish p50 / p90 / p99 (ms) | "
             "arrival->publish p50 / p99 (ms) | node CPU (% of a core) | offline p50 / p99 (ms), sustains (Hz) | "
             "p50 vs offline | accounted |", "|" + "---|" * 11, ]
    for r in result["rates"]:
        ls, la, off = r["latency_stamp_ms"], r["latency_arrival_ms"], r["offline"]
        lines.append(f"| {r['rate']} | {r['input_hz']:.1f} / {r['received_hz']:.1f} | {r['output_hz']:.1f} | {r['dropped']} "
                     f"({r['dropped_percent']:.0f}%) | {r['failed']} | {ls['p50']:.1f} / {ls['p90']:.1f} / {ls['p99']:.1f} "
                     f"| {la['p50']:.1f} / {la['p99']:.1f} | "
                     f"{r['cpu_percent']:.0f} | {off['p50_ms']:.1f} / {off['p99_ms']:.1f}, {off['sustained_hz']:.1f} | "
                     f"{ls['p50'] / off['p50_ms']:.2f}x | {'yes' if r['accounted'] else 'NO'} |")
    lines += ["", "Targets (issue 20): at 30 Hz, latency p50 within 1.3x of the offline p50, p99 under two frame "
              "periods, output rate >= 90% of what the offline pipeline sustains (or of the input rate, when lower); "
              "above what the machine sustains, p99 under two periods plus one pipeline time, drops counted.", ""]
    for r in result["rates"]:
        if r["rate"] == "peak":
            continue
        hz = float(r["rate"])
        period = 1000.0 / hz
        off = r["offline"]
        capacity = min(hz, off["sustained_hz"])
        bound = 2 * period + (off["p50_ms"] if hz > off["sustained_hz"] else 0)
        lines.append(f"- {r['rate']} Hz: p50 {r['latency_stamp_ms']['p50'] / off['p50_ms']:.2f}x offline; p99 "
                     f"{r['latency_stamp_ms']['p99']:.1f} ms against {bound:.1f} ms; output {r['output_hz']:.1f} Hz "
                     f"= {100 * r['output_hz'] / capacity:.0f}% of {capacity:.1f} Hz")
    return "\n".join(lines) + "\n"


def plot(result: Dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rates = result["rates"]
    x = [r["received_hz"] for r in rates]  # what reached the node (a publisher with a queue of 1 drops the rest)
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for q, style in (("p50", "o-"), ("p90", "s--"), ("p99", "^:")):
        a.plot(x, [r["latency_stamp_ms"][q] for r in rates], style, label=f"node stamp->publish {q}")
    a.plot(x, [r["offline"]["p50_ms"] for r in rates], "k.-", label="offline pipeline p50")
    a.plot(x, [2000.0 / h for h in x], color="grey", lw=0.8, label="two frame periods")
    a.set_xlabel("input rate (Hz)")
    a.set_ylabel("latency (ms)")
    a.set_yscale("log")
    a.legend(fontsize=7)
    b.plot(x, [r["output_hz"] for r in rates], "o-", label="output")
    b.plot(x, x, color="grey", lw=0.8, label="input")
    b.plot(x, [r["offline"]["sustained_hz"] for r in rates], "k.--", label="offline sustains")
    b.set_xlabel("input rate (Hz)")
    b.set_ylabel("rate (Hz)")
    b.legend(fontsize=7)
    fig.suptitle(f"ascsw-node on ROS 1, {result['cpu']}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--bundle", required=True)
    p.add_argument("--rates", nargs="+", default=sized(list(RATES), ["30"]), choices=RATES)
    p.add_argument("--seconds", type=float, default=sized(20.0, 2.0))
    p.add_argument("--frames", type=int, default=sized(60, 3), help="distinct frames, played in a loop")
    p.add_argument("--threads", type=int, help="inference threads (default: the backend's)")
    p.add_argument("-o", "--out", default=None, help="results stem (default: ros_live in the results folder)")
    args = p.parse_args(argv)
    checked_bundle(args.bundle, "--bundle", default="")
    try:
        import rospy
    except ImportError:
        raise AscswError("ros_live needs ROS 1's rospy: run it with .venv-ros/bin/python (made by "
                         "`bash scripts/ros_env.sh`, which installs ROS 1 from Debian's packages)") from None

    from ascsw.testbeds.ros1 import Ros1Graph

    frames, k = frames_for(args.frames, seed=53)
    work = Path(tempfile.mkdtemp(prefix="ascsw-ros-live-"))
    rows = []
    with Ros1Graph(work) as graph:
        os.environ.update({key: graph.env[key] for key in ("ROS_MASTER_URI", "ROS_IP", "ROS_HOSTNAME", "ROS_HOME")})
        rospy.init_node("ascsw_benchmark_player", disable_signals=True)
        player = Player(frames, k)
        for rate in args.rates:
            off = offline(args.bundle, frames, k, args.threads)
            print(f"offline pipeline: p50 {off['p50_ms']:.1f} ms ({off['sustained_hz']:.1f} Hz)", flush=True)
            row = run_rate(graph, player, args.bundle, rate, args.seconds, args.threads, work)
            row["offline"] = off
            rows.append(row)
            print(f"{rate}: {row['input_hz']:.1f} Hz in, {row['output_hz']:.1f} Hz out, dropped {row['dropped']}, "
                  f"p50 {row['latency_stamp_ms']['p50']:.1f} ms, p99 {row['latency_stamp_ms']['p99']:.1f} ms", flush=True)
        rospy.signal_shutdown("done")
    result = {"ros": f"rospy {subprocess.run(['dpkg-query', '-W', '-f=${Version}', 'python3-rospy'], capture_output=True, text=True).stdout}",
              "cpu": cpu_model(), "cores": os.cpu_count(), "python": platform.python_version(),
              "segmenter": rows[0]["offline"]["segmenter"], "bundle": args.bundle, "seconds": args.seconds,
              "command": "python -m benchmarks.ros_live " + " ".join(argv if argv is not None else sys.argv[1:]),
              "date": time.strftime("%Y-%m-%d %H:%M"), "rates": rows}
    out = Path(args.out) if args.out else results_dir() / "ros_live"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(result, indent=2))
    out.with_suffix(".md").write_text(markdown(result))
    try:
        plot(result, out.with_suffix(".png"))
    except ImportError:
        print("matplotlib not installed: no plot", file=sys.stderr)
    print(markdown(result))
    return 0


if __name__ == "__main__":
    command(main)
