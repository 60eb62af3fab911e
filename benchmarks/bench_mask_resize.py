"""Where the network's resolution is not the camera's: resize the score bilinearly then threshold (what the runtime
does), or threshold at the network's resolution and resize the uint8 mask with nearest (cheaper)?

On the default test sequences (seed 2026) at 640x480, with a bundle whose network input is smaller: both masks
per frame from the same logits, their pixel agreement and IoU (judged by the parity tolerances of
export/parity.py, fp32: agreement >= 0.999), each one's cable IoU against the ground truth, and the time of
each. Run: python -m benchmarks.bench_mask_resize BUNDLE; writes benchmarks/results/mask_resize.{json,md}.
"""
import time

import cv2
import numpy as np

from benchmarks.common import arguments, checked_bundle, command, machine, save, sized, stats


def main():
    from ascsw.data.oblique import render_sequence
    from ascsw.export.parity import DEFAULT_TOLERANCES
    from ascsw.runtime import Segmenter
    from ascsw.runtime.agreement import iou
    from ascsw.runtime.preprocess import cable_score, mask_from_score

    ap = arguments(__doc__)
    ap.add_argument("bundle", metavar="BUNDLE",
                    help="an ascsw-export folder whose network input is smaller than 640x480")
    bundle = str(checked_bundle(ap.parse_args().bundle, default=""))
    seg = Segmenter(bundle, precision="fp32", backend="onnxruntime", threads=2)
    h, w = seg.metadata.input_size
    agree, ious, t_bil, t_near, bil_all, near_all, gts = [], [], [], [], [], [], []
    for s in range(sized(3, 1)):
        for f in render_sequence(2026, s, frames=sized(30, 2)):
            score = cable_score(seg.infer(seg.preprocess(f.rgb)), seg.cable_channel)
            hw = f.rgb.shape[:2]
            t0 = time.perf_counter()
            bil = mask_from_score(score, hw, seg.threshold_score)
            t1 = time.perf_counter()
            small = np.multiply(score > seg.threshold_score, np.uint8(255), dtype=np.uint8)
            near = cv2.resize(small, (hw[1], hw[0]), interpolation=cv2.INTER_NEAREST)
            t2 = time.perf_counter()
            t_bil.append(t1 - t0)
            t_near.append(t2 - t1)
            agree.append(float(np.mean(bil == near)))
            ious.append(iou(near > 0, bil > 0))
            bil_all.append(bil > 0)
            near_all.append(near > 0)
            gts.append(f.mask)
    floor = DEFAULT_TOLERANCES["fp32"]["mask_agreement_min"]
    gt = np.stack(gts)
    payload = {"machine": machine(), "shared_machine": True, "bundle": bundle, "network_input": [h, w],
               "frames": len(agree), "camera": [480, 640],
               "agreement_min": min(agree), "agreement_mean": float(np.mean(agree)), "iou_min": min(ious),
               "cable_iou_bilinear": iou(np.stack(bil_all), gt), "cable_iou_nearest": iou(np.stack(near_all), gt),
               "bilinear_ms": stats(t_bil), "nearest_ms": stats(t_near), "tolerance_agreement_min": floor,
               "within_tolerance": min(agree) >= floor}
    p = payload
    verdict = ("within the fp32 parity tolerance: nearest could replace bilinear" if p["within_tolerance"] else
               "beyond the fp32 parity tolerance: the runtime keeps the bilinear score resize")
    lines = [f"# Score resize vs mask resize, {h}x{w} network, 640x480 frames, {p['machine']['cpu']} (shared), "
             f"{p['machine']['date']}\n",
             f"{p['frames']} frames of the test sequences (seed 2026, sequences 0-2), fp32 on onnxruntime; both masks "
             "from the same logits. `python -m benchmarks.bench_mask_resize BUNDLE`.\n",
             "| | bilinear score, then threshold (runtime) | threshold, then nearest uint8 mask |", "|---|---|---|",
             f"| time p50 / p99 ms | {p['bilinear_ms']['p50']:.3f} / {p['bilinear_ms']['p99']:.3f} | "
             f"{p['nearest_ms']['p50']:.3f} / {p['nearest_ms']['p99']:.3f} |",
             f"| cable IoU vs ground truth | {p['cable_iou_bilinear']:.4f} | {p['cable_iou_nearest']:.4f} |",
             "", f"Agreement of the two masks: lowest {100 * p['agreement_min']:.3f}% of pixels (mean "
             f"{100 * p['agreement_mean']:.3f}%), lowest IoU {p['iou_min']:.4f}; parity's fp32 floor is "
             f"{100 * floor:g}%: {verdict}."]
    save("mask_resize", payload, "\n".join(lines) + "\n")


if __name__ == "__main__":
    command(main)
