"""What the input limits cost on the paths that run every time: the limited JSON parser against json.loads (a
bundle's manifest, a long recording's sequence.json) and header-sized image decoding against cv2.imdecode
(640x480 PNG and JPEG, the folder and CompressedImage paths).

Each pair is measured interleaved in one process (A, B, A, B, ...), so a burst of load on a shared machine hits
both alike; the result is the ratio of medians, with p99s. Run: python -m benchmarks.bench_input_limits [BUNDLE]
(default: the default export); writes benchmarks/results/input_limits.{json,md}.
"""
import json
import time

import cv2
import numpy as np

from benchmarks.common import arguments, bundle_of, command, machine, save, sized, stats

ROUNDS = sized(200, 3)
LONG_RECORDING = sized(20000, 300)  # frames in the long recording's sequence.json


def interleaved(a, b, rounds=ROUNDS):
    ta, tb = [], []
    for _ in range(rounds):
        t0 = time.perf_counter()
        a()
        t1 = time.perf_counter()
        b()
        t2 = time.perf_counter()
        ta.append(t1 - t0)
        tb.append(t2 - t1)
    return stats(ta), stats(tb)


def sequence_json(frames: int) -> str:
    """A sequence.json as ascsw-data writes it (stamp and 4x4 pose per frame), ``frames`` long."""
    rng = np.random.default_rng(0)
    records = [{"file": f"{i:06d}.png", "stamp": i / 30, "pose": rng.random((4, 4)).round(6).tolist()}
               for i in range(frames)]
    return json.dumps({"kind": "oblique", "fps": 30, "intrinsics": {"fx": 380.0, "fy": 380.0, "cx": 320.0,
                                                                     "cy": 240.0}, "frames": records}, indent=1)


def main():
    from ascsw.runtime.documents import load_json
    from ascsw.runtime.io.images import decode_encoded

    bundle = bundle_of(arguments(__doc__, bundle="?").parse_args().bundle)
    manifest = (bundle / "manifest.json").read_bytes()
    docs = {"manifest.json ({:.0f} kB)".format(len(manifest) / 1e3): manifest,
            "sequence.json, 150 frames": sequence_json(150).encode(),
            f"sequence.json, {LONG_RECORDING:,} frames": sequence_json(LONG_RECORDING).encode()}
    rows = []
    for name, data in docs.items():
        rounds = min(20, ROUNDS) if len(data) > 1e6 else ROUNDS
        plain, limited = interleaved(lambda: json.loads(data), lambda: load_json(data, name, max_bytes=1 << 30),
                                     rounds)
        rows.append({"input": name, "bytes": len(data), "baseline": "json.loads", "baseline_ms": plain,
                     "limited_ms": limited, "ratio_p50": round(limited["p50"] / plain["p50"], 3)})
    rgb = np.random.default_rng(1).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    rgb = cv2.GaussianBlur(rgb, (0, 0), 3)  # camera-like, not noise
    for ext in (".png", ".jpg"):
        buf = cv2.imencode(ext, rgb)[1]
        plain, limited = interleaved(lambda: cv2.imdecode(buf, cv2.IMREAD_COLOR),
                                     lambda: decode_encoded(buf, "x", cv2.IMREAD_COLOR))
        rows.append({"input": f"640x480 {ext[1:].upper()} ({buf.size / 1e3:.0f} kB)", "bytes": int(buf.size),
                     "baseline": "cv2.imdecode", "baseline_ms": plain, "limited_ms": limited,
                     "ratio_p50": round(limited["p50"] / plain["p50"], 3)})
    info = machine()
    lines = ["# Cost of the input limits (ascsw.runtime.documents, ascsw.runtime.io.images)\n",
             f"{info.get('cpu')} ({info.get('cores')} cores), Python {info['python']}, load average "
             f"{info['load_average']}; the machine was shared with other jobs. Interleaved pairs in one process; "
             "times in ms.\n",
             "| input | baseline | baseline p50 / p99 | limited p50 / p99 | ratio of p50s |", "|---|---|---|---|---|"]
    for r in rows:
        b, m = r["baseline_ms"], r["limited_ms"]
        lines.append(f"| {r['input']} | {r['baseline']} | {b['p50']:.3f} / {b['p99']:.3f} | {m['p50']:.3f} / "
                     f"{m['p99']:.3f} | {r['ratio_p50']:.2f} |")
    save("input_limits", {"machine": info, "rows": rows}, "\n".join(lines) + "\n")


if __name__ == "__main__":
    command(main)
