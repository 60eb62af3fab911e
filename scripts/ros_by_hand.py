"""The live node checked by hand, unlike the CI test: the default bundle (not a tiny one), a bag recorded
differently (another seed and camera path, other malformed frames, an out-of-order and a duplicated stamp, a
zero-K camera_info among good ones), played at several rates; the node's outputs compared with `ascsw-run` on
the same bag, and its diagnostics with what was played.

    .venv/bin/python scripts/ros_by_hand.py [-o WORKDIR] [--rates 2 30 60]

Needs Debian's ROS 1 and .venv-ros (bash scripts/ros_env.sh). Prints one block per rate and writes
WORKDIR/by_hand.json. At the slow rate nothing may drop and the outputs must equal ascsw-run's; at every rate
received = processed + dropped + failed and the malformed frames are the failures.
"""
from __future__ import annotations

import argparse
import json
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

N = 90
# frames malformed differently from the CI test's (there: height 0, yuv422, a 10-byte buffer; depth step 3)
COLOUR_FIELDS = {7: {"width": 0}, 23: {"step": 5}, 41: {"encoding": "bayer_rggb8"}, 62: {"data": np.zeros(99, np.uint8)}}
DEPTH_FIELDS = {30: {"encoding": "mono8"}, 55: {"data": np.zeros(7, np.uint8)}}
STAMP_SHIFT = {50: -0.2}  # frame 50's stamp lies 6 frames back: out of order for the pairer


def main() -> int:
    from ascsw.bundles import default_bundle
    from ascsw.cli import run as run_cli
    from ascsw.data.oblique import render_sequence
    from ascsw.data.rosbag import write_realsense_bag
    from ascsw.testbeds.ros1 import Ros1Graph, read_log
    from tests.runtime.node.test_live_ros1 import masks_and_clouds, read_bag  # the CI test's rosbags reader

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("-o", "--out", type=Path, default=Path(tempfile.mkdtemp(prefix="ascsw-by-hand-")))
    p.add_argument("--rates", type=float, nargs="+", default=[2.0, 30.0, 60.0])
    args = p.parse_args()
    out, py = args.out, str(ROOT / ".venv-ros" / "bin" / "python")
    out.mkdir(parents=True, exist_ok=True)
    bundle = default_bundle()
    seq = render_sequence(777, 3, frames=N, width=640, height=480, supersample=1)
    bag = out / "by_hand.bag"
    write_realsense_bag(bag, list(seq), seq.info["intrinsics"], ros=1, info_every_frame=True,
                        colour_fields=COLOUR_FIELDS, depth_fields=DEPTH_FIELDS, colour_stamp_shift=STAMP_SHIFT)
    offline = out / "offline"
    rc = run_cli.main([str(bag), "--bundle", str(bundle), "-o", str(offline), "-q", "--force",
                       "--backend", "onnxruntime", "--threads", "1"])
    want_masks, want_clouds = masks_and_clouds(read_bag(offline))
    print(f"ascsw-run: exit {rc}, {len(want_masks)} masks, {len(want_clouds)} clouds")
    results = {}
    for rate in args.rates:
        summary = out / f"summary_{rate:g}.json"
        with Ros1Graph(out / f"graph_{rate:g}") as graph:
            node = graph.start("node", [py, "-m", "ascsw.cli.node", "--ros", "1", "--bundle", str(bundle),
                                        "--backend", "onnxruntime", "--threads", "1", "--summary-json", str(summary)])
            graph.wait_for("subscribers", ["/camera/color/image_raw"], proc=node)
            live = out / f"live_{rate:g}.bag"
            record = graph.start("record", ["rosbag", "record", "-O", str(live), "/ascsw/cable_mask",
                                            "/ascsw/cable_points", "/diagnostics"])
            graph.wait_for("subscribers", ["/ascsw/cable_mask"], proc=record)
            play = graph.start("play", ["rosbag", "play", "-r", f"{rate / 30.0:g}", "--quiet", str(bag)])
            assert play.wait(900) == 0, read_log(play)
            time.sleep(3.0)
            alive = node.poll() is None
            graph.stop(node, signal.SIGTERM)
            graph.stop(record, signal.SIGINT)
        s = json.loads(summary.read_text())
        masks, clouds = masks_and_clouds(read_bag(live))
        same = [k for k in masks if k in want_masks and np.array_equal(masks[k][1], want_masks[k][1])
                and masks[k][0] == want_masks[k][0]]
        same_clouds = [k for k in clouds if k in want_clouds and np.array_equal(clouds[k][1], want_clouds[k][1])]
        diag = read_bag(live).get("/diagnostics", [])
        last = {kv.key: kv.value for kv in diag[-1][2].status[0].values} if diag else {}
        r = {"rate_hz": rate, "alive_after_play": alive, "received": s["received"], "processed": s["processed"],
             "dropped": s["dropped"], "failed": s["failed"], "failed_by_reason": s["failed_by_reason"],
             "depth_failed_by_reason": s.get("depth_failed_by_reason"), "masks_published": len(masks),
             "masks_equal_to_ascsw_run": len(same), "clouds_published": len(clouds),
             "clouds_equal_to_ascsw_run": len(same_clouds), "offline_masks": len(want_masks),
             "offline_clouds": len(want_clouds), "accounted": s["received"] == s["processed"] + s["dropped"] + s["failed"],
             "diagnostics_last": {k: last.get(k) for k in ("received", "processed", "dropped", "failed")},
             "latency_stamp_ms": s.get("latency_stamp_ms")}
        results[f"{rate:g}"] = r
        print(json.dumps(r, indent=1))
    (out / "by_hand.json").write_text(json.dumps({"played": {"frames": N, "colour_malformed": sorted(COLOUR_FIELDS),
                                                            "depth_malformed": sorted(DEPTH_FIELDS),
                                                            "stamp_shift": STAMP_SHIFT}, "rates": results},
                                                 indent=2, default=str))
    print(f"wrote {out / 'by_hand.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
