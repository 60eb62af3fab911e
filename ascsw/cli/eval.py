"""ascsw-eval: cable IoU and 2-class mIoU with and without SW on labelled sequences, in temporal order.

Default data: the synthetic oblique test sequences (rendered once into the cache). Default models: the
bundled checkpoints (with torch) or the default export (without). Also prints the cross-view table (trained
top-down, tested oblique: the paper's Table III) and, with --sweep, the SW parameter sweep and its plot.
"""
from __future__ import annotations

import argparse
import json
import os
from pathlib import Path
from typing import Any, Dict, List, Optional

from ascsw.cli._common import run_cli

PAPER_TABLE3 = [("DeepLabV3+", 0.5953), ("RT-DLO", 0.1817), ("ASCNet", 0.622), ("ASC-SW", 0.7405)]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="ascsw-eval", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--bundle", action="append", default=[], help="bundle folder (repeatable)")
    p.add_argument("--precision", default="auto", help="artifact precision for --bundle (auto, fp32, int8, fp16)")
    p.add_argument("--backend", default="auto", help="inference backend for --bundle (auto, onnxruntime, openvino): "
                   "measure accuracy on the path that will run")
    p.add_argument("--checkpoint", action="append", default=[], help="checkpoint file or bundled name (repeatable)")
    p.add_argument("--data", help="labelled sequence folder(s), rgb/ + mask/ per sequence, or a bag with a label "
                   "topic (default: the synthetic oblique test sequences)")
    p.add_argument("--mask-topic", help="for a bag: the topic holding the label masks (nonzero = cable)")
    p.add_argument("--colour-topic", help="for a bag: the colour topic (default: found by RealSense naming)")
    p.add_argument("--sw", default="both", choices=("on", "off", "both"))
    p.add_argument("--sw-window", type=int, help="default: the model's recommended value, else the paper's 55")
    p.add_argument("--sw-tolerance", type=int, help="default: the model's recommended value, else the paper's 10")
    p.add_argument("--sw-kernel", type=int, nargs=2, metavar=("ROWS", "COLS"), help="default: recommended, else 1 1")
    p.add_argument("--paper-sw", action="store_true", help="use the paper's SW settings (55, 10, (1, 1))")
    p.add_argument("--sweep", action="store_true", help="also sweep SW window x tolerance x kernel, with a plot")
    p.add_argument("--sweep-match-distance", type=float, nargs="+", metavar="PX",
                   help="also sweep the SW match distance over these values, in pixels (default: the filter's "
                        "0.05 x mask diagonal only)")
    p.add_argument("--sw-match-distance", type=float, help="default: the model's recommended value, else "
                   "0.05 x the mask diagonal")
    p.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="processes for the sweep and the corpus")
    p.add_argument("--corpus", nargs="+", metavar="SPEC", help="evaluate a corpus: folders, globs or list files of bags "
                   "and labelled sequence folders (needs --bundle and -o OUTDIR; resumable)")
    p.add_argument("--ray", metavar="ADDRESS", help="with --corpus: run each recording as a Ray task on the cluster at "
                   "HOST:PORT ('auto': the one this machine joined); with --sweep: the sweep's points, in chunks; "
                   "needs the [cluster] extra")
    p.add_argument("--format", default="md", choices=("md", "json"))
    p.add_argument("-o", "--out", help="write the report here (the sweep plot goes beside it)")
    p.add_argument("--force", action="store_true")
    p.add_argument("-q", "--quiet", action="store_true")
    return p


def default_models(args) -> List[Any]:
    from ascsw import checkpoint
    from ascsw.evaluation import BundlePredictor, CheckpointPredictor

    models = [BundlePredictor(b, args.precision, backend=args.backend) for b in args.bundle]
    models += [CheckpointPredictor(c) for c in args.checkpoint]
    if models:
        return models
    try:
        import torch  # noqa: F401

        return [CheckpointPredictor(str(checkpoint.bundled(n))) for n in ("ascnet", "deeplabv3plus_mobilenetv2")
                if n in checkpoint.list_bundled()]
    except ImportError:
        from ascsw.bench.run import default_bundle

        return [BundlePredictor(str(default_bundle(args.quiet)), args.precision, backend=args.backend)]


def body(argv: Optional[List[str]]) -> int:
    from ascsw import evaluation as ev
    from ascsw.data.cache import default_oblique
    from ascsw.data.io import load_sequences
    from ascsw.errors import AscswError
    from ascsw.fsutil import atomic_file, check_writable
    from ascsw.progress import progress_bar
    from ascsw.runtime.contract import PAPER_SW

    args = build_parser().parse_args(argv)
    if args.corpus:
        return corpus_main(args)
    if args.ray and not args.sweep:
        raise AscswError("--ray goes with --corpus SPEC ... or --sweep")
    if args.out:
        check_writable(args.out, args.force)
    data = args.data or str(default_oblique(quiet=args.quiet))
    sequences = load_sequences(data, args.mask_topic, args.colour_topic)
    models = default_models(args)
    if not models:
        raise AscswError("no model to evaluate: pass --bundle or --checkpoint")
    modes = {"on": [True], "off": [False], "both": [False, True]}[args.sw]
    total = sum(len(s) for s in sequences)
    rows, effects, sweeps, raw_miou, sweep_execution = [], [], {}, {}, {}
    for m in models:
        with progress_bar(total, f"eval {m.name}", disable=args.quiet) as bar:
            masks = ev.raw_masks(m, sequences, bar.update)
        if not any(gt is not None for seq in masks for _, gt, _ in seq):
            raise AscswError(f"{data}: no frame has a label; a bag's masks must carry the colour frames' header "
                             "stamps (within 5 ms)")
        base = PAPER_SW if args.paper_sw else (m.sw or PAPER_SW)
        sw_cfg = base.replace(window=args.sw_window, tolerance=args.sw_tolerance, match_distance=args.sw_match_distance,
                              kernel=tuple(args.sw_kernel) if args.sw_kernel else None).filter_options()
        own = []
        for sw in modes:
            s = ev.score(masks, sw_cfg if sw else None, per_sequence=True)
            own.append({"model": m.name, "artifact": m.label, "sw": sw, "sw_params": sw_cfg if sw else None,
                        "training_view": m.training_view, "testing_view": "mobile robot (oblique)", **s})
        if len(own) == 2:
            effects.append({"model": m.name, "artifact": m.label,
                            **ev.sw_effect_with_morphology(masks, own[0], own[1], sw_cfg)})
        rows += own
        if args.sweep:
            raw_miou[m.name] = ev.score(masks, None)["miou"]
            distances = args.sweep_match_distance or [None]
            n = len(ev.SWEEP_KERNELS) * len(ev.SWEEP_WINDOWS) * len(ev.SWEEP_TOLERANCES) * len(distances)
            with progress_bar(n, f"SW sweep {m.name}", disable=args.quiet) as bar:
                sweep_execution[m.name] = {}
                sweeps[m.name] = ev.sweep(masks, match_distances=distances, progress=bar.update,
                                          workers=max(1, args.workers), ray_address=args.ray,
                                          execution=sweep_execution[m.name])
    plots = []
    if args.sweep:
        base = Path(args.out).with_suffix("") if args.out else Path("eval-results") / "sw_sweep"
        base.parent.mkdir(parents=True, exist_ok=True)
        for name, sw_rows in sweeps.items():
            p = ev.plot_sweep(sw_rows, raw_miou[name], f"{base}_{name}_sweep.png", f"SW sweep, {name}")
            plots.append(p or "matplotlib not installed: no plot (pip install 'ascsw[plot]')")
    report = {"data": data, "sequences": len(sequences), "frames": total, "rows": rows, "sw_effect": effects,
              "sweep": sweeps, **({"sweep_execution": sweep_execution} if args.ray else {}),
              "plots": plots, "paper_mean_iou_is_most_likely": "mean_frame_cable_iou"}
    text = json.dumps(report, indent=2) if args.format == "json" else markdown(report)
    if args.out:
        with atomic_file(args.out, force=args.force) as tmp:
            tmp.write_text(text)
    print(text)
    return 0


def corpus_main(args) -> int:
    """ascsw-eval --corpus: one unit per recording, local processes or Ray; results under -o, resumable."""
    from ascsw.corpus.jobs import markdown as corpus_md
    from ascsw.corpus.jobs import run_corpus
    from ascsw.corpus.units import Job
    from ascsw.errors import AscswError
    from ascsw.fsutil import atomic_file
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.contract import PAPER_SW

    if len(args.bundle) != 1 or not args.out:
        raise AscswError("--corpus needs one --bundle DIR and -o OUTDIR (per-recording results are kept there)")
    bundle = Bundle(args.bundle[0])
    base = PAPER_SW if args.paper_sw else bundle.manifest.metadata.sw_settings
    sw = base.replace(window=args.sw_window, tolerance=args.sw_tolerance, match_distance=args.sw_match_distance,
                      kernel=tuple(args.sw_kernel) if args.sw_kernel else None).filter_options()
    job = Job(kind="eval", manifest_sha256=bundle.manifest_sha256, bundle_path=str(Path(args.bundle[0]).resolve()),
              precision=args.precision, backend=args.backend, threads=1 if (args.workers > 1 or args.ray) else None,
              sw=sw, mask_topic=args.mask_topic, colour_topic=args.colour_topic)
    report = run_corpus(args.corpus, job, args.out, workers=max(1, args.workers), ray_address=args.ray,
                        quiet=args.quiet)
    text = json.dumps(report, indent=2, default=str) if args.format == "json" else corpus_md(report)
    for name, content in (("report.json", json.dumps(report, indent=2, default=str)), ("report.md", corpus_md(report))):
        with atomic_file(Path(args.out) / name, force=True) as tmp:
            tmp.write_text(content)
    print(text)
    return 0 if not report["failed"] else 3


def describe_sw(params: Dict[str, Any]) -> str:
    text = f"{tuple(params['kernel'])}, {params['window']}, {params['tolerance']}"
    if params.get("match_distance"):
        text += f", match {params['match_distance']:g} px"
    if params.get("morph", "erode") != "erode":
        text += f", {params['morph']}"
    return text


def markdown(report: Dict[str, Any]) -> str:
    from ascsw import evaluation as ev

    lines = [f"# ascsw-eval on {report['data']} ({report['sequences']} sequences, {report['frames']} frames)\n",
             "| model | artifact | SW (kernel, window, tolerance[, match distance]) | cable IoU | 2-class mIoU | mean per-frame cable IoU |", "|---|---|---|---|---|---|"]
    for r in report["rows"]:
        sw = f"W/ {describe_sw(r['sw_params'])}" if r["sw"] else "W/O"
        lines.append(f"| {r['model']} | {r['artifact']} | {sw} | {r['cable_iou']:.4f} | "
                     f"{r['miou']:.4f} | {r['mean_frame_cable_iou']:.4f} |")
    for e in report.get("sw_effect", []):
        lo, hi = e["interval_95"]
        lines.append(f"\nSW effect on {e['artifact']}: 2-class mIoU {e['delta_miou']:+.4f} pooled; better on "
                     f"{e['sequences_improved']} of {e['sequences']} sequences; mean per-sequence change "
                     f"{e['mean_sequence_delta']:+.4f}, 95% interval over sequences [{lo:+.4f}, {hi:+.4f}]; "
                     f"the morphology alone, without the vote: {e['morphology_only_delta_miou']:+.4f}")
    lines += ["\nThe paper's \"Mean IoU\" is most likely the mean per-frame cable IoU: its Table I has values below "
              "0.5, which a 2-class mIoU cannot reach on thin cables.\n",
              "## Cross-view (Table III): trained on the manipulator view, tested on the mobile view\n",
              "| Model | Training View | Testing View | Mean IoU (per-frame cable) | 2-class mIoU | Source |",
              "|---|---|---|---|---|---|"]
    for name, v in PAPER_TABLE3:
        lines.append(f"| {name} | Manipulator | Mobile | {v} | - | paper (real data) |")
    for r in report["rows"]:
        label = ("ASC-SW" if r["model"] == "ascnet" else r["model"] + " + SW") if r["sw"] else r["model"]
        lines.append(f"| {label} | {r['training_view']} | {r['testing_view']} | {r['mean_frame_cable_iou']:.4f} | "
                     f"{r['miou']:.4f} | ours (synthetic) |")
    for name, rows in report.get("sweep", {}).items():
        best = max(rows, key=lambda r: r["miou"])
        lines.append(f"\nSW sweep for {name}: best pooled 2-class mIoU {best['miou']:.4f} at {describe_sw(best)}")
        without = next((r for r in report["rows"] if r["model"] == name and not r["sw"]), None)
        if without is not None:
            surest = ev.most_consistent(rows, without)
            e = ev.sw_effect(without, surest)
            lo, hi = e["interval_95"]
            lines.append(f"Surest gain across sequences at {describe_sw(surest)}: mIoU {surest['miou']:.4f}, "
                         f"better on {e['sequences_improved']} of {e['sequences']}, mean change in [{lo:+.4f}, {hi:+.4f}]")
    for p in report.get("plots", []):
        lines.append(f"\nPlot: {p}")
    return "\n".join(lines) + "\n"


def main(argv: Optional[List[str]] = None) -> int:
    return run_cli("ascsw-eval", body, argv)


if __name__ == "__main__":
    raise SystemExit(main())
