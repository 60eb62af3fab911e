"""The estimator on published points it was never fitted on, against the band it prints for each.

These points are deliberately not in ascsw/bench/published_points.json: found while collecting the evidence and
kept apart, so that the band the project quotes can be checked on networks the fit never saw (the issue's "how
it will be checked"). Each is predicted as benchmarks/predict_point.py predicts it (the fit of all published
points, the point's device, clock, bandwidth and timing) from the shipped reference graphs.
Run: python -m benchmarks.estimator_unseen   (writes benchmarks/results/estimator_unseen.md and .json)
"""
import datetime
import json

from ascsw.bench import estimate
from ascsw.profiles import load_profile
from benchmarks.common import arguments, results_dir

EFFICIENTVIT_SEG = ("github mit-han-lab/efficientvit applications/efficientvit_seg/README.md, EfficientViT B series "
                    "tables, 'Jetson Orin (bs1)': 'measured on NVIDIA Jetson AGX Orin with TensorRT, fp16. Data "
                    "transfer time is included.' Power mode, JetPack and TensorRT not stated (assumed MAXN, 1.3 GHz)")
QENGINEERING = ("github Qengineering/YoloV8-TensorRT-Jetson_Nano README: FP16 on 'Orin Nano', whole FPS, 'the numbers "
                "reflect only the inference timing'; power mode, JetPack and resolution not stated (read as 15 W on "
                "pre-Super firmware, 68 GB/s, 640x640, timed on the host); n and s (100 FPS, a cap) not used")
UNSEEN = [
    {"model": "efficientvit_seg_b0_cityscapes", "published_ms": 9.9, "device": "agx-orin-devkit", "source": EFFICIENTVIT_SEG},
    {"model": "efficientvit_seg_b1_cityscapes", "published_ms": 24.3, "device": "agx-orin-devkit", "source": EFFICIENTVIT_SEG},
    {"model": "efficientvit_seg_b2_cityscapes", "published_ms": 46.5, "device": "agx-orin-devkit", "source": EFFICIENTVIT_SEG},
    {"model": "efficientvit_seg_b3_cityscapes", "published_ms": 81.8, "device": "agx-orin-devkit", "source": EFFICIENTVIT_SEG},
    {"model": "efficientvit_seg_b1_ade20k", "published_ms": 4.0, "device": "agx-orin-devkit", "source": EFFICIENTVIT_SEG},
    {"model": "efficientvit_seg_b2_ade20k", "published_ms": 7.3, "device": "agx-orin-devkit", "source": EFFICIENTVIT_SEG},
    {"model": "efficientvit_seg_b3_ade20k", "published_ms": 12.5, "device": "agx-orin-devkit", "source": EFFICIENTVIT_SEG},
    {"model": "yolov8m", "published_ms": 1000 / 40, "device": "orin-nano-8gb", "gpu_clock_mhz": 625,
     "bandwidth_gbs": 68, "source": QENGINEERING, "published_as": "40 FPS"},
    {"model": "yolov8l", "published_ms": 1000 / 20, "device": "orin-nano-8gb", "gpu_clock_mhz": 625,
     "bandwidth_gbs": 68, "source": QENGINEERING, "published_as": "20 FPS"},
    {"model": "yolov8x", "published_ms": 1000 / 17, "device": "orin-nano-8gb", "gpu_clock_mhz": 625,
     "bandwidth_gbs": 68, "source": QENGINEERING, "published_as": "17 FPS"},
]


def main():
    arguments(__doc__).parse_args()  # it takes none: --help says what it does
    profile = load_profile("orin-nano")
    est = estimate.calibrated(profile)
    graphs = estimate.reference_graphs()
    devices = estimate.published()["devices"]
    listed = {p["model"] for p in estimate.published_points()}
    rows = []
    for u in UNSEEN:
        dev = devices[u["device"]]
        g = graphs[u["model"]]
        clock = u.get("gpu_clock_mhz", dev.get("max_gpu_clock_mhz"))
        bandwidth = u.get("bandwidth_gbs", dev.get("memory_bandwidth_gbs"))
        pred = est.predict_at(g["nodes"], "fp16", clock, bandwidth, g["io_bytes"], host=True, sms=dev["sm_count"])
        band = est.band_for(g["nodes"], "fp16")
        err = 100 * (pred - u["published_ms"]) / u["published_ms"]
        rows.append({**u, "resolution": g["resolution"], "listed_model": u["model"] in listed, "gpu_clock_mhz": clock,
                     "bandwidth_gbs": bandwidth, "predicted_ms": pred, "error_pct": err, "band": band,
                     "inside_band": bool(band.get("points")) and abs(err) <= band["max_abs_pct"]})
    date = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    out = results_dir()
    (out / "estimator_unseen.json").write_text(json.dumps({"date": date, "rows": rows}, indent=1))
    lines = ["# The estimator on published points it was not fitted on\n",
             f"{date}. `python -m benchmarks.estimator_unseen` (each as `python -m benchmarks.predict_point --model M "
             "--size HxW --precision fp16 --device D --timed host --published MS` predicts it): the fit of all of "
             "ascsw/bench/published_points.json, the band each prints (held-out errors of its family at fp16).\n",
             "| model | input | device | published (ms) | predicted (ms) | error | family (depthwise share) | band it "
             "prints | inside the band's max |", "|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        b = r["band"]
        band = (f"median {b['median_abs_pct']:.0f}%, max {b['max_abs_pct']:.0f}% ({b['points']} pts)"
                if b.get("points") else "unchecked")
        lines.append(f"| {r['model']}{' (model listed, at another point)' if r['listed_model'] else ''} | "
                     f"{r['resolution']} | {r['device']} | {r['published_ms']:.1f}"
                     f"{' (' + r['published_as'] + ')' if r.get('published_as') else ''} | {r['predicted_ms']:.2f} | "
                     f"{r['error_pct']:+.1f}% | {b['family']} ({b['likeness']['depthwise_share']:.0%}) | {band} | "
                     f"{'yes' if r['inside_band'] else 'NO'} |")
    inside = sum(r["inside_band"] for r in rows)
    lines.append(f"\n{inside} of {len(rows)} inside the max of the band printed for them.\n")
    lines.append("Sources:\n")
    for src in dict.fromkeys(r["source"] for r in rows):
        lines.append(f"- {src}")
    (out / "estimator_unseen.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
