"""Pipeline outputs before and after a runtime change, on the test sequences: identical, or within parity.

``record`` runs ``Pipeline.process`` (the bundle's SW setting, a depth projector from the sequence's intrinsics)
on frames of the default test sequences (seed 2026, as ascsw-eval renders them) for each backend and precision
and saves the raw masks, the filtered masks and the points; ``compare`` sets two recordings side by side and
exits 1 when any mask differs beyond the parity tolerance for its precision (mask agreement, as
export/parity.py sets it) or when a pair the arithmetic keeps exact differs at all.

The script imports nothing from the benchmarks package, so another checkout's interpreter can record with its
own code: copy it outside both trees and run, e.g.
  (cd /tmp && /path/to/other/.venv/bin/python check_outputs.py record BUNDLE before.npz)
  python -m benchmarks.check_outputs record BUNDLE after.npz
  python -m benchmarks.check_outputs compare before.npz after.npz [--exact openvino/int8 ...]
"""
import argparse
import json
import sys

import numpy as np

CONFIGS = ("openvino/int8", "openvino/fp32", "onnxruntime/int8", "onnxruntime/fp32")
# mask agreement floors of export/parity.py's DEFAULT_TOLERANCES (int8 is judged there by IoU, here by the
# stricter pixel agreement of fp16)
AGREEMENT = {"fp32": 0.999, "int8": 0.995, "bf16": 0.995}


def record(bundle, out, sequences=3, frames=40, configs=CONFIGS):
    from ascsw.data.oblique import render_sequence
    from ascsw.runtime import DepthProjector, Pipeline
    from ascsw.runtime.sessions import openvino_available

    seqs = []
    for i in range(sequences):
        seq = render_sequence(2026, i, frames=frames)
        seqs.append((list(seq), seq.info))  # a rendered sequence is read once: keep its frames for every config
    arrays, meta = {}, {}
    for cfg in configs:
        backend, precision = cfg.split("/")
        if backend == "openvino" and not openvino_available():
            continue
        for s, (seq, info) in enumerate(seqs):
            k = info["intrinsics"]
            pipe = Pipeline.from_bundle(bundle, precision=precision, backend=backend, threads=2,
                                        projector=DepthProjector(k["fx"], k["fy"], k["cx"], k["cy"]))
            meta[cfg] = {"inference_precision": pipe.segmenter.inference_precision,
                         "segmenter": pipe.segmenter.describe()}
            for i, f in enumerate(seq):
                r = pipe.process(f.rgb, f.depth)
                key = f"{cfg}|{s}|{i}"
                arrays[key + "|mask"] = np.packbits(r.mask > 0)
                arrays[key + "|filtered"] = np.packbits(r.filtered_mask > 0)
                arrays[key + "|points"] = r.points
            print(f"recorded {cfg} sequence {s}", flush=True)
    np.savez_compressed(out, meta=json.dumps(meta), **arrays)


def compare(before, after, exact=()):
    a, b = np.load(before), np.load(after)
    meta = json.loads(str(b["meta"]))
    failed = False
    rows = []
    for cfg in meta:
        keys = sorted({k.rsplit("|", 1)[0] for k in b.files if k.startswith(cfg + "|")})
        if not keys:
            print(f"{cfg}: no frames recorded in {after}")
            failed = True
            continue
        missing = [k for k in keys if k + "|mask" not in a.files]
        if missing:
            print(f"{cfg}: {len(missing)} frames missing from {before}")
            failed = True
            continue
        raw = [np.mean(np.unpackbits(a[k + "|mask"]) == np.unpackbits(b[k + "|mask"])) for k in keys]
        filt = [np.mean(np.unpackbits(a[k + "|filtered"]) == np.unpackbits(b[k + "|filtered"])) for k in keys]
        same_frames = sum(np.array_equal(a[k + "|mask"], b[k + "|mask"]) and
                          np.array_equal(a[k + "|filtered"], b[k + "|filtered"]) and
                          np.array_equal(a[k + "|points"], b[k + "|points"]) for k in keys)
        precision = meta[cfg]["inference_precision"]
        floor = AGREEMENT.get(precision, AGREEMENT.get(cfg.split("/")[1], 0.999))
        ok = min(raw) >= floor and min(filt) >= floor and (cfg not in exact or same_frames == len(keys))
        failed |= not ok
        rows.append(f"| {cfg} ({precision}) | {len(keys)} | {same_frames} | {100 * min(raw):.4f}% | "
                    f"{100 * min(filt):.4f}% | {'exact required' if cfg in exact else f'>= {100 * floor:g}%'} | "
                    f"{'ok' if ok else 'MISMATCH'} |")
    print("| backend/precision | frames | frames identical (masks, filtered masks, points) | lowest raw-mask "
          "agreement | lowest filtered-mask agreement | rule | verdict |")
    print("|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    return 1 if failed else 0


def main(argv=None):
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("record")
    r.add_argument("bundle")
    r.add_argument("out")
    r.add_argument("--sequences", type=int, default=3)
    r.add_argument("--frames", type=int, default=40)
    r.add_argument("--configs", nargs="+", default=list(CONFIGS))
    c = sub.add_parser("compare")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--exact", nargs="*", default=[], help="backend/precision pairs that must be identical")
    args = ap.parse_args(argv)
    if args.cmd == "record":
        record(args.bundle, args.out, args.sequences, args.frames, args.configs)
        return 0
    return compare(args.before, args.after, args.exact)


if __name__ == "__main__":
    from ascsw.errors import AscswError

    try:
        sys.exit(main())
    except AscswError as exc:  # a folder that is not a bundle: one line, not a traceback
        sys.exit(f"error: {exc}")
