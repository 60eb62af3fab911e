"""Per-stage latency of the torch-free pipeline at 640x480 camera frames, with baselines in the same run.

Stages: preprocess, inference (fp32, int8), resize back, SW, projection + voxel, end to end. Baselines for
the non-network stages: SW as a direct contour-per-frame transcription of the paper's pseudocode
(findContours, moments, drawContours), projection as plain per-pixel numpy back-projection + dict voxels.
Run: python -m benchmarks.bench_runtime_stages [BUNDLE]; writes benchmarks/results/runtime_stages.{json,md}.
"""
import math
import time
from collections import Counter, deque

import cv2
import numpy as np

from ascsw.data.oblique import render_sequence
from ascsw.runtime import DepthProjector, Pipeline, SlidingWindowFilter
from ascsw.runtime.segmenter import Segmenter
from benchmarks.common import arguments, bundle_of, command, machine, save, sized, stats


class PaperSW:
    """Algorithms 1-2 transcribed directly: contours per frame, centroids from moments, redraw kept contours."""

    def __init__(self, window=55, tolerance=10, dist=40.0):
        self.q, self.prev, self.next, self.w, self.k, self.d = deque(), [], 0, window, tolerance, dist

    def update(self, m):
        e = cv2.erode(m, np.ones((1, 1), np.uint8))
        contours, _ = cv2.findContours(e, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cur = []
        for c in contours:
            mo = cv2.moments(c)
            cen = (mo["m10"] / mo["m00"], mo["m01"] / mo["m00"]) if mo["m00"] else tuple(c[0, 0].astype(float))
            best = min(self.prev, key=lambda p: math.dist(p[1], cen), default=None)
            if best is not None and math.dist(best[1], cen) < self.d:
                cur.append((best[0], cen, c))
            else:
                cur.append((self.next, cen, c))
                self.next += 1
        self.q.append({i for i, _, _ in cur})
        if len(self.q) > self.w:
            self.q.popleft()
        counts = Counter(i for s in self.q for i in s)
        n = max(counts.values(), default=0)
        out = np.zeros_like(m)
        keep = [c for i, _, c in cur if n - self.k <= counts[i] <= n]
        cv2.drawContours(out, keep, -1, 255, thickness=cv2.FILLED)
        self.prev = [(i, cen) for i, cen, _ in cur]
        return out


def naive_projection(mask, depth, fx, fy, cx, cy, voxel=0.02):
    cells = {}
    for v, u in zip(*np.nonzero(mask)):
        z = depth[v, u] * 0.001
        if 0.1 <= z <= 10.0:
            p = ((u - cx) * z / fx, (v - cy) * z / fy, z)
            key = tuple(int(math.floor(c / voxel)) for c in p)
            cells.setdefault(key, []).append(p)
    return np.array([np.mean(v, axis=0) for v in cells.values()], np.float32).reshape(-1, 3)


def main():
    bundle = str(bundle_of(arguments(__doc__, bundle="?").parse_args().bundle))
    seq = render_sequence(42, 0, frames=sized(60, 3))
    frames, k = list(seq), seq.info["intrinsics"]
    segs = {p: Segmenter(bundle, precision=p, threads=2, backend="onnxruntime") for p in ("fp32", "int8")}
    from ascsw.runtime.sessions import openvino_available

    # the backend "auto" picks on a CPU when installed, measured beside onnxruntime in the same rounds
    ov = Segmenter(bundle, precision="int8", threads=2, backend="openvino") if openvino_available() else None
    masks = [segs["int8"].segment(f.rgb) for f in frames]
    proj = DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"], voxel_size=0.02)
    ours_sw, paper_sw = SlidingWindowFilter(), PaperSW()
    pipe = Pipeline(segs["int8"], SlidingWindowFilter(), proj)
    ov_pipe = Pipeline(ov, SlidingWindowFilter(), proj) if ov is not None else None
    names = ["preprocess", "inference_fp32", "inference_int8", "resize_back", "sw", "sw_paper_baseline",
             "projection_voxel", "projection_naive_baseline", "end_to_end_int8"]
    names += ["inference_int8_openvino", "end_to_end_int8_openvino"] if ov is not None else []
    t = {name: [] for name in names}
    for rnd in range(sized(6, 1)):
        for f, m in zip(frames, masks):
            s = time.perf_counter(); x = segs["int8"].preprocess(f.rgb); t["preprocess"].append(time.perf_counter() - s)
            s = time.perf_counter(); segs["fp32"].infer(x); t["inference_fp32"].append(time.perf_counter() - s)
            s = time.perf_counter(); y = segs["int8"].infer(x); t["inference_int8"].append(time.perf_counter() - s)
            from ascsw.runtime.preprocess import cable_score, mask_from_score
            s = time.perf_counter(); mask_from_score(cable_score(y, 1), (480, 640), 0.0); t["resize_back"].append(time.perf_counter() - s)
            s = time.perf_counter(); o = ours_sw.update(m); t["sw"].append(time.perf_counter() - s)
            s = time.perf_counter(); paper_sw.update(m); t["sw_paper_baseline"].append(time.perf_counter() - s)
            s = time.perf_counter(); proj.project(o, f.depth); t["projection_voxel"].append(time.perf_counter() - s)
            if rnd == 0:
                s = time.perf_counter(); naive_projection(o, f.depth, k["fx"], k["fy"], k["cx"], k["cy"]); t["projection_naive_baseline"].append(time.perf_counter() - s)
            s = time.perf_counter(); pipe.process(f.rgb, f.depth); t["end_to_end_int8"].append(time.perf_counter() - s)
            if ov is not None:
                s = time.perf_counter(); ov.infer(x); t["inference_int8_openvino"].append(time.perf_counter() - s)
                s = time.perf_counter(); ov_pipe.process(f.rgb, f.depth); t["end_to_end_int8_openvino"].append(time.perf_counter() - s)
    res = {name: stats(v) for name, v in t.items()}
    non_net = sum(res[s]["p50"] for s in ("preprocess", "resize_back", "sw", "projection_voxel"))
    payload = {"machine": machine(), "frames": "640x480 synthetic oblique, int8 masks", "stages_ms": res,
               "non_network_ms_p50": non_net, "non_network_share_of_int8_inference": non_net / res["inference_int8"]["p50"],
               "mask_fraction": float(np.mean([np.count_nonzero(m) / m.size for m in masks])),
               "end_to_end_fps_p50": 1000 / res["end_to_end_int8"]["p50"]}
    m = payload["machine"]
    h, w = segs["int8"].metadata.input_size
    payload["network_input"] = [h, w]
    lines = [f"# Runtime stages, 640x480 frames, {h}x{w} network, {m['cpu']} ({m['cores']} cores), "
             f"{m['date']}\n",
             "| stage | p50 ms | p90 ms | p99 ms |", "|---|---|---|---|"]
    lines += [f"| {n} | {v['p50']:.3f} | {v['p90']:.3f} | {v['p99']:.3f} |" for n, v in res.items()]
    lines += [f"\nNon-network stages (p50 sum): {non_net:.2f} ms = {100 * payload['non_network_share_of_int8_inference']:.0f}% "
              f"of int8 inference; end to end {payload['end_to_end_fps_p50']:.0f} FPS (p50) on onnxruntime"
              + (f", {1000 / res['end_to_end_int8_openvino']['p50']:.0f} FPS on OpenVINO." if ov is not None else ".")]
    save("runtime_stages", payload, "\n".join(lines) + "\n")


if __name__ == "__main__":
    command(main)
