"""The default bundle judged by what the robot needs (#23), and SW chosen by the robot objective.

1. Validation sequences (seed 2025, the ones the bundled checkpoint's SW was tuned on): SW off, the bundle's
   recommended SW (chosen by the surest mIoU gain), and the frontier's SW grid (4 kernels x windows 5/15/35 x
   tolerances 2/5/10, match 160 px), every point scored for obstacles; the host profile's [objective] chooses.
2. Test sequences (seed 2026), scored once, never used to choose: SW off, the bundle's recommended SW, and the
   robot objective's choice (when it chose one; "SW off" is a choice too). Each SW effect on each obstacle metric
   with the 95% interval of its mean per-sequence change.

Run: python -m benchmarks.eval_robot [--bundle DIR] [--workers N]
writes benchmarks/results/eval_robot.{json,md} and the pictures eval_robot_*.png.
"""
import argparse
import json
import tempfile
import time
from pathlib import Path

from benchmarks.common import RESULTS, machine, save

SWEEP_KEYS = ("near_recall", "recall_by_band", "voxel_precision", "voxel_recall", "phantom_cells_per_frame",
              "phantom_obstacles_per_frame", "phantom_frame_rate", "phantom_frame_rate_near", "phantom_events")
TARGET_METRICS = (("near_recall", "recall within 2 m"), ("phantom_frame_rate", "frames with a phantom obstacle"),
                  ("phantom_frame_rate_near", "frames with a phantom within 2 m"),
                  ("phantom_cells_per_frame", "phantom cells / frame"),
                  ("phantom_obstacles_per_frame", "phantom obstacles / frame"))


def brief_sweep(rows, off, objective):
    """The sweep rows with what the choice looked at (the full rows carry every per-sequence score)."""
    from ascsw.evaluation.objective import verdict
    from ascsw.evaluation.scoring import votes

    out = []
    for r in rows:
        v = verdict(off["obstacles"], r["obstacles"], objective)
        out.append({"kernel": r["kernel"], "window": r["window"], "tolerance": r["tolerance"],
                    "match_distance": r["match_distance"], "miou": r["miou"], "cable_iou": r["cable_iou"],
                    "votes": votes(r), "eligible": v["eligible"], "reasons": v["reasons"],
                    "near_recall_change": v["near_recall"], objective.phantom_metric + "_change": v[objective.phantom_metric],
                    "obstacles": {k: r["obstacles"][k] for k in SWEEP_KEYS}})
    return out


def evaluate(bundle, data, workers, plot_stem, sw=None, sweep=False):
    from ascsw.evaluation.job import EvalOptions, run_evaluation
    from ascsw.frontier import grid

    opts = EvalOptions(data=str(data), bundles=[str(bundle)], sw_overrides=sw or {}, workers=workers, quiet=False,
                       plot_stem=plot_stem, profile="host")
    if sweep:
        opts.sweep, opts.sweep_kernels = True, grid.SW_KERNELS
        opts.sweep_windows, opts.sweep_tolerances = grid.SW_WINDOWS, grid.SW_TOLERANCES
        opts.sweep_match_distances = grid.SW_MATCH_DISTANCES
    t0 = time.perf_counter()
    report = run_evaluation(opts)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    return report


def effect_table(effect):
    lines = ["| obstacle metric | SW off | with SW | pooled change | mean per-sequence change [95% interval] | "
             "sequences lower / higher |", "|---|---|---|---|---|---|"]
    for key, label in TARGET_METRICS:
        e = effect["obstacles"][key]
        lo, hi = e["interval_95"]
        lines.append(f"| {label} | {e['without']:.3f} | {e['with']:.3f} | {e['pooled_delta']:+.3f} | "
                     f"{e['mean_sequence_delta']:+.3f} [{lo:+.3f}, {hi:+.3f}] | {e['sequences_lower']} / "
                     f"{e['sequences_improved']} of {e['sequences']} |")
    lo, hi = effect["interval_95"]
    lines.append(f"| (2-class mIoU) | | | {effect['delta_miou']:+.4f} | {effect['mean_sequence_delta']:+.4f} "
                 f"[{lo:+.4f}, {hi:+.4f}] | {effect['sequences'] - effect['sequences_improved']} / "
                 f"{effect['sequences_improved']} of {effect['sequences']} (not lower / higher) |")
    return lines


def row_table(rows):
    bands = list(rows[0][1]["obstacles"]["recall_by_band"])
    lines = ["| test sequences | cable IoU | 2-class mIoU | " + " | ".join(f"recall {b}" for b in bands) +
             " | recall within 2 m | voxel precision | voxel recall | phantom cells / frame | phantom obstacles / frame | "
             "frames with a phantom | ... within 2 m | phantom events | median / max duration (frames) |",
             "|" + "---|" * (len(bands) + 12)]
    for label, r in rows:
        o = r["obstacles"]
        lines.append(f"| {label} | {r['cable_iou']:.4f} | {r['miou']:.4f} | " +
                     " | ".join(f"{o['recall_by_band'][b]:.3f}" for b in bands) +
                     f" | {o['near_recall']:.3f} | {o['voxel_precision']:.3f} | {o['voxel_recall']:.3f} | "
                     f"{o['phantom_cells_per_frame']:.1f} | {o['phantom_obstacles_per_frame']:.2f} | "
                     f"{o['phantom_frame_rate']:.3f} | {o['phantom_frame_rate_near']:.3f} | {o['phantom_events']} | "
                     f"{o['phantom_duration_median']:g} / {o['phantom_duration_max']} |")
    return lines


def main():
    from ascsw.bundles import default_bundle
    from ascsw.data.cache import default_oblique
    from ascsw.evaluation import robot_plots
    from ascsw.evaluation.objective import Objective
    from ascsw.evaluation.report import describe_sw
    from ascsw.frontier.run import VALIDATION_SEED
    from ascsw.profiles import load_profile

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", help="default: the default export (bundled ascnet, host operating point)")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    bundle = Path(args.bundle) if args.bundle else default_bundle()
    val, test = default_oblique(seed=VALIDATION_SEED), default_oblique()
    objective = Objective.from_profile(load_profile("host"))

    with tempfile.TemporaryDirectory() as scratch:  # the validation run's pictures are not kept
        v = evaluate(bundle, val, args.workers, Path(scratch) / "val", sweep=True)
    (name, choice), = v["sweep_choice"].items()
    off_v, rec_v = (next(r for r in v["rows"] if r["sw"] is s) for s in (False, True))
    recommended = rec_v["sw_params"]
    t_rec = evaluate(bundle, test, args.workers, RESULTS / "eval_robot_test_recommended")
    t_chosen = None
    if choice["sw"] is not None and describe_sw(choice["sw"]) != describe_sw(recommended):
        t_chosen = evaluate(bundle, test, args.workers, RESULTS / "eval_robot_test_chosen", sw=choice["sw"])

    off_t, rec_t = (next(r for r in t_rec["rows"] if r["sw"] is s) for s in (False, True))
    rows = [("SW off", off_t), (f"bundle's recommended SW {describe_sw(recommended)} (surest mIoU gain)", rec_t)]
    effects = [("the bundle's recommended SW", t_rec["sw_effect"][0])]
    if t_chosen is not None:
        ch_t = next(r for r in t_chosen["rows"] if r["sw"])
        rows.append((f"robot objective's SW {describe_sw(ch_t['sw_params'])}", ch_t))
        effects.append(("the robot objective's SW", t_chosen["sw_effect"][0]))
    pictures = [robot_plots.plot_recall_by_band([(label.split(" (")[0], r["obstacles"]) for label, r in rows],
                                                str(RESULTS / "eval_robot_recall_by_band.png"),
                                                "default bundle, test sequences: cable recall by distance band"),
                robot_plots.plot_persistence([(label.split(" (")[0], r["obstacles"]) for label, r in rows],
                                             str(RESULTS / "eval_robot_phantom_persistence.png"),
                                             "default bundle, test sequences: how long phantom obstacles last")]
    eligible = [r for r in brief_sweep(v["sweep"][name], off_v, objective) if r["eligible"]]

    md = ["# The default bundle by what the robot needs (#23)\n",
          f"Bundle {bundle} ({next(iter(v['rows']))['artifact']}); objective (host profile): {objective.describe()}.\n",
          f"Machine: {machine()['cpu']} (shared with other jobs; accuracy only, no timing recorded).\n",
          f"## Chosen on the validation sequences ({v['sequences']} x {v['frames'] // v['sequences']} frames, seed "
          f"{VALIDATION_SEED}; {choice['considered']} SW settings that vote)\n",
          f"{choice['note']}.\n",
          f"Eligible: {len(eligible)} of {choice['considered']}"
          + (": " + ", ".join(describe_sw(r) for r in eligible) if eligible else "") + ".\n",
          "The bundle's recommended SW on validation: " +
          ("meets the objective" if v["sw_effect"][0].get("meets_objective", {}).get("eligible") else
           "does not meet it: " + "; ".join(v["sw_effect"][0].get("meets_objective", {}).get("reasons", []))) + ".\n",
          f"## Test sequences ({t_rec['sequences']} x {t_rec['frames'] // t_rec['sequences']} frames, seed 2026), "
          "scored once\n"] + row_table(rows)
    for label, e in effects:
        md += [f"\nSW effect of {label} on the test sequences:\n"] + effect_table(e)
        if e.get("meets_objective") is not None:
            m = e["meets_objective"]
            md.append("\nAgainst the robot objective: " + ("meets it" if m["eligible"] else
                                                           "does not meet it: " + "; ".join(m["reasons"])))
    md += ["", f"Pictures: {', '.join(Path(p).name for p in pictures if p)}; the test run's own: "
           + ", ".join(Path(p).name for p in t_rec["plots"] + (t_chosen["plots"] if t_chosen else []) if p.endswith(".png")),
           "", "## The test run's full report (the bundle's recommended SW)\n",
           __import__("ascsw.evaluation.report", fromlist=["markdown"]).markdown(t_rec)]
    payload = {"machine": machine(), "bundle": str(bundle), "objective": objective.to_dict(),
               "validation": {k: v[k] for k in ("data", "sequences", "frames", "rows", "sw_effect", "obstacle_notes",
                                                "seconds")},
               "validation_sweep": brief_sweep(v["sweep"][name], off_v, objective),
               "choice": {k: choice[k] for k in ("sw", "note", "rule", "eligible", "considered")},
               "test_recommended": t_rec, "test_chosen": t_chosen, "pictures": [p for p in pictures if p],
               "command": "python -m benchmarks.eval_robot" + (f" --bundle {args.bundle}" if args.bundle else "")}
    json.dumps(payload)  # everything serialisable before anything is written
    save("eval_robot", payload, "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
