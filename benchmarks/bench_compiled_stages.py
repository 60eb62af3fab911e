"""SW and the projector with and without the ``fast-sw`` extra's compiled paths, interleaved in one process.

The default model's own masks (fp32, so the same on every CPU) of the synthetic test sequence, 640x480, with the
bundle's SW setting and a depth projector (2 cm voxels): per frame, SW then the projector on the numpy/OpenCV
path (``ASCSW_SW_COMPILED=0``), on the compiled one (runtime/components_compiled.py, greedy_compiled.py,
projection_compiled.py), and on the compiled one with SW's erosion taken by OpenCV on the foreground's box before
the compiled labelling (as before the erosion was taken on the runs), their order rotating frame by frame. Before
each call a 64 MB buffer is touched, so that the caches are as cold as they are after the network has run (SW and
the projector run right after inference in the pipeline, where they cost about twice what they cost hot). Every
frame's mask, kept pixels and points are checked identical between the three. Medians and p99 per path, and the
ratios of the medians.
Run: python -m benchmarks.bench_compiled_stages [BUNDLE]; writes benchmarks/results/compiled_stages.{json,md,png}.
"""
import time

import numpy as np

from benchmarks.common import arguments, bundle_of, command, compiled_paths, machine, results_dir, save, sized, stats

FLUSH_BYTES = 64 << 20


def masks_of(bundle, frames):
    from ascsw.runtime import Segmenter
    from ascsw.runtime.sessions import openvino_available

    seg = Segmenter(bundle, precision="fp32", threads=2, backend="openvino" if openvino_available() else "onnxruntime")
    return [seg.segment(f.rgb) for f in frames]


def paths(bundle, k):
    """(plain, compiled): each an SW filter with the bundle's setting and a projector."""
    from ascsw.runtime import DepthProjector, Pipeline

    made = {}
    for name, on in (("plain", False), ("compiled", True)):
        with compiled_paths(on):
            pipe = Pipeline.from_bundle(bundle, precision="fp32", backend="onnxruntime", threads=1,
                                        projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"], voxel_size=0.02))
        made[name] = (pipe.sw, pipe.projector)
    with compiled_paths(True):
        pipe = Pipeline.from_bundle(bundle, precision="fp32", backend="onnxruntime", threads=1,
                                    projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"], voxel_size=0.02))
    pipe.sw._erode_on_runs = False  # OpenCV's erosion of the box, then the compiled labelling of it
    made["compiled_box"] = (pipe.sw, pipe.projector)
    if not made["compiled"][0]._erode_on_runs:
        raise SystemExit(f"SW's setting {made['compiled'][0].settings().to_dict()} is not an erosion: nothing to "
                         "compare the box path with")
    if made["compiled"][0]._components is None or made["compiled"][1]._compiled is None:
        raise SystemExit("the compiled paths did not load: install the fast-sw extra (numba)")
    return made


def main():
    from ascsw.data.oblique import render_sequence

    bundle = bundle_of(arguments(__doc__, bundle="?").parse_args().bundle)
    seq = render_sequence(42, 0, frames=sized(60, 3))
    frames, k = list(seq), seq.info["intrinsics"]
    masks = masks_of(bundle, frames)
    made = paths(bundle, k)
    junk = np.ones(FLUSH_BYTES, np.uint8)
    times = {f"{name}_{stage}": [] for name in made for stage in ("sw", "projection")}
    components, pixels = [], []
    for r in range(sized(8, 1)):
        for sw, _ in made.values():
            sw.reset()
        for i, (f, m) in enumerate(zip(frames, masks)):
            got = {}
            names = list(made)
            for name in names[(i + r) % 3:] + names[:(i + r) % 3]:
                sw, projector = made[name]
                junk[::64] += 1
                t0 = time.perf_counter()
                out = sw.update(m)
                t1 = time.perf_counter()
                junk[::64] += 1
                t2 = time.perf_counter()
                pts = projector.project(out, f.depth, pixels=sw.kept_pixels)
                t3 = time.perf_counter()
                times[f"{name}_sw"].append(t1 - t0)
                times[f"{name}_projection"].append(t3 - t2)
                got[name] = (out, sw.kept_pixels, pts)
            for other in ("compiled", "compiled_box"):
                (a, ka, pa), (b, kb, pb) = got["plain"], got[other]
                if not (np.array_equal(a, b) and np.array_equal(ka, kb) and np.array_equal(pa, pb)):
                    raise SystemExit(f"frame {i}: the {other} path's mask, pixels or points differ from numpy's")
            components.append(len(made["plain"][0]._prev_ids))
            pixels.append(len(ka))
    res = {name: stats(t) for name, t in times.items()}
    both = {name: stats(np.add(times[f"{name}_sw"], times[f"{name}_projection"])) for name in made}
    payload = {"machine": machine(), "bundle": str(bundle), "frames": len(frames), "rounds": sized(8, 1),
               "sw": made["plain"][0].settings().to_dict(), "stages_ms": res, "sw_plus_projection_ms": both,
               "components_p50": float(np.median(components)), "kept_pixels_p50": float(np.median(pixels)),
               "identical": True,
               "ratio_sw": res["compiled_sw"]["p50"] / res["plain_sw"]["p50"],
               "ratio_projection": res["compiled_projection"]["p50"] / res["plain_projection"]["p50"],
               "saved_ms_p50": both["plain"]["p50"] - both["compiled"]["p50"],
               "erosion_on_runs_saved_ms_p50": res["compiled_box_sw"]["p50"] - res["compiled_sw"]["p50"]}
    plot(payload, times, results_dir() / "compiled_stages.png")
    m, p = payload["machine"], payload
    sw_text = ", ".join(f"{key} {value}" for key, value in p["sw"].items())
    lines = [f"# SW and projection, numpy/OpenCV against compiled (fast-sw), {m['cpu']} ({m['cores']} cores, shared), "
             f"{m['date']}\n",
             f"The default bundle's fp32 masks of the synthetic sequence (seed 42), 640x480, {p['frames']} frames x "
             f"{p['rounds']} rounds, interleaved frame by frame; caches made cold (64 MB touched) before each call, as "
             f"after inference. SW {sw_text}; projector with 2 cm voxels. p50 {p['components_p50']:.0f} components "
             f"and {p['kept_pixels_p50']:.0f} kept pixels a frame. Every frame's mask, kept pixels and points "
             "identical. `python -m benchmarks.bench_compiled_stages`.\n",
             "| stage | numpy/OpenCV p50 / p99 ms | compiled p50 / p99 ms | compiled / numpy |", "|---|---|---|---|"]
    for stage in ("sw", "projection"):
        a, b = res[f"plain_{stage}"], res[f"compiled_{stage}"]
        lines.append(f"| {stage} | {a['p50']:.3f} / {a['p99']:.3f} | {b['p50']:.3f} / {b['p99']:.3f} | "
                     f"{b['p50'] / a['p50']:.2f}x |")
    a, b = both["plain"], both["compiled"]
    lines.append(f"| both | {a['p50']:.3f} / {a['p99']:.3f} | {b['p50']:.3f} / {b['p99']:.3f} | "
                 f"{b['p50'] / a['p50']:.2f}x |")
    lines.append(f"\nSaved per frame (p50 of both): {p['saved_ms_p50']:.3f} ms.")
    a, b = res["compiled_box_sw"], res["compiled_sw"]
    lines.append(f"\nSW's erosion on the foreground's runs (runtime/components_compiled.py label_eroded) against "
                 "OpenCV's erosion of the foreground's box then the compiled labelling, in the same loop: SW p50 / p99 "
                 f"{b['p50']:.3f} / {b['p99']:.3f} against {a['p50']:.3f} / {a['p99']:.3f} ms "
                 f"({b['p50'] / a['p50']:.2f}x, {p['erosion_on_runs_saved_ms_p50']:.3f} ms saved); the same masks, "
                 "pixels and points.")
    save("compiled_stages", payload, "\n".join(lines) + "\n")


def plot(payload, times, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    names = ["plain_sw", "compiled_box_sw", "compiled_sw", "plain_projection", "compiled_projection"]
    ax.boxplot([np.asarray(times[n]) * 1e3 for n in names], showfliers=False)
    ax.set_xticks(range(1, 6), ["SW\nnumpy/OpenCV", "SW compiled,\nbox eroded", "SW\ncompiled", "projection\nnumpy",
                                "projection\ncompiled"], fontsize=8)
    ax.set_ylabel("ms per frame (caches cold)")
    ax.set_title(f"SW and projection, default-model masks, {payload['machine']['cpu']}", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    command(main)
