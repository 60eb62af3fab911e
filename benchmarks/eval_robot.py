"""The default bundle judged by what the robot needs (#23), and SW chosen by the robot objective.

1. Validation sequences (seed 2025, the ones the bundled checkpoint's SW was tuned on): SW off, the bundle's
   recommended SW (chosen by the surest mIoU gain), and the frontier's SW grid (4 kernels x windows 5/15/35 x
   tolerances 2/5/10, match 160 px) plus the erosion alone (a one-frame window) for each of those kernels that
   erodes and the wider erosions of ascsw.evaluation.scoring.EROSION_KERNELS, every point scored for obstacles;
   the host profile's [objective] chooses (the erosion alone a candidate, labelled).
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

from benchmarks.common import RESULTS, checked_bundle, command, machine

SWEEP_KEYS = ("near_recall", "recall_by_band", "voxel_precision", "voxel_recall", "phantom_cells_per_frame",
              "phantom_obstacles_per_frame", "phantom_frame_rate", "phantom_frame_rate_near", "phantom_events")
TARGET_METRICS = (("near_recall", "recall within 2 m"), ("phantom_frame_rate", "frames with a phantom obstacle"),
                  ("phantom_frame_rate_near", "frames with a phantom within 2 m"),
                  ("phantom_cells_per_frame", "phantom cells / frame"),
                  ("phantom_obstacles_per_frame", "phantom obstacles / frame"), ("voxel_precision", "voxel precision"))


def brief_sweep(rows, off, objective):
    """The sweep rows with what the choice looked at (the full rows carry every per-sequence score)."""
    from ascsw.evaluation.objective import candidates, verdict
    from ascsw.evaluation.scoring import votes

    out = []
    allowed = [id(r) for r in candidates(rows, objective)]
    for r in rows:
        v = verdict(off["obstacles"], r["obstacles"], objective)
        out.append({"kernel": r["kernel"], "window": r["window"], "tolerance": r["tolerance"],
                    "match_distance": r["match_distance"], "miou": r["miou"], "cable_iou": r["cable_iou"],
                    # the erosion alone (a vote that cannot drop anything) is a candidate of the robot objective
                    # (erosion_only), labelled so; with a (1, 1) kernel it is SW off, never a candidate
                    "votes": votes(r), "candidate": id(r) in allowed, "meets_criteria": v["eligible"],
                    "eligible": id(r) in allowed and v["eligible"],
                    "reasons": v["reasons"],
                    "near_recall_change": v["near_recall"], objective.phantom_metric + "_change": v[objective.phantom_metric],
                    "obstacles": {k: r["obstacles"][k] for k in SWEEP_KEYS}})
    return out


def evaluate(bundle, data, workers, plot_stem, sw=None, sweep=False):
    from ascsw.evaluation.job import EvalOptions, run_evaluation
    from ascsw.evaluation.scoring import EROSION_KERNELS
    from ascsw.frontier import grid

    opts = EvalOptions(data=str(data), bundles=[str(bundle)], sw_overrides=sw or {}, workers=workers, quiet=False,
                       plot_stem=plot_stem, force=True, profile="host")  # this benchmark's own record, rewritten
    if sweep:
        opts.sweep, opts.sweep_kernels = True, grid.SW_KERNELS
        opts.sweep_windows, opts.sweep_tolerances = grid.SW_WINDOWS, grid.SW_TOLERANCES
        opts.sweep_match_distances = grid.SW_MATCH_DISTANCES
        opts.sweep_erosion_kernels = tuple(grid.SW_KERNELS) + EROSION_KERNELS
    t0 = time.perf_counter()
    report = run_evaluation(opts)
    report["seconds"] = round(time.perf_counter() - t0, 1)
    return report


def _f(v, digits=3, sign=False):
    return "-" if v is None else format(v, f"{'+' if sign else ''}.{digits}f")


def effect_table(effect):
    lines = ["| obstacle metric | SW off | with SW | pooled change | mean per-sequence change [95% interval] | "
             "sequences lower / higher | the erosion alone (a 1-frame window): pooled change, mean per-sequence change's 95% interval |", "|---|---|---|---|---|---|---|"]
    for key, label in TARGET_METRICS:
        e, m = effect["obstacles"][key], effect["obstacles_morphology_only"][key]
        lo, hi = e["interval_95"]
        lines.append(f"| {label} | {_f(e['without'])} | {_f(e['with'])} | {_f(e['pooled_delta'], sign=True)} | "
                     f"{_f(e['mean_sequence_delta'], sign=True)} [{_f(lo, sign=True)}, {_f(hi, sign=True)}] | "
                     f"{e['sequences_lower']} / {e['sequences_improved']} of {e['sequences']} | "
                     f"{_f(m['pooled_delta'], sign=True)}, [{_f(m['interval_95'][0], sign=True)}, "
                     f"{_f(m['interval_95'][1], sign=True)}] |")
    lo, hi = effect["interval_95"]
    lines.append(f"\n2-class mIoU: {effect['delta_miou']:+.4f} pooled, mean per-sequence change "
                 f"{effect['mean_sequence_delta']:+.4f} [{lo:+.4f}, {hi:+.4f}], better on {effect['sequences_improved']} "
                 f"of {effect['sequences']}; the morphology alone {effect['morphology_only_delta_miou']:+.4f}.")
    return lines


def row_table(rows):
    bands = list(rows[0][1]["obstacles"]["recall_by_band"])
    lines = ["| test sequences | cable IoU | 2-class mIoU | " + " | ".join(f"recall {b} (n)" for b in bands) +
             " | recall within 2 m (n) | voxel precision | voxel recall | phantom cells / frame | phantom obstacles / frame | "
             "frames with a phantom | ... within 2 m | phantom events | median / max duration (frames) |",
             "|" + "---|" * (len(bands) + 12)]
    for label, r in rows:
        o = r["obstacles"]
        lines.append(f"| {label} | {r['cable_iou']:.4f} | {r['miou']:.4f} | " +
                     " | ".join(f"{_f(o['recall_by_band'][b])} ({o['in_view_by_band'][b]})" for b in bands) +
                     f" | {_f(o['near_recall'])} ({o['near_in_view']}) | {_f(o['voxel_precision'])} | "
                     f"{_f(o['voxel_recall'])} | {_f(o['phantom_cells_per_frame'], 1)} | "
                     f"{_f(o['phantom_obstacles_per_frame'], 2)} | {_f(o['phantom_frame_rate'])} | "
                     f"{_f(o['phantom_frame_rate_near'])} | {o['phantom_events']} | "
                     f"{_f(o['phantom_duration_median'], 0)} / {o['phantom_duration_max']} |")
    return lines


def run(args):
    """Both evaluations; the payload is written before any report is made from it."""
    from ascsw.bundles import default_bundle
    from ascsw.data.cache import default_oblique
    from ascsw.evaluation.objective import Objective
    from ascsw.evaluation.report import describe_sw
    from ascsw.frontier.run import VALIDATION_SEED
    from ascsw.fsutil import atomic_file
    from ascsw.profiles import load_profile

    bundle = checked_bundle(args.bundle, "--bundle") if args.bundle else default_bundle()
    val, test = default_oblique(seed=VALIDATION_SEED), default_oblique()
    objective = Objective.from_profile(load_profile("host"))
    with tempfile.TemporaryDirectory() as scratch:  # the validation run's pictures are not kept
        v = evaluate(bundle, val, args.workers, Path(scratch) / "val", sweep=True)
    (name, choice), = v["sweep_choice"].items()
    off_v = next(r for r in v["rows"] if not r["sw"])
    recommended = next(r for r in v["rows"] if r["sw"])["sw_params"]
    t_rec = evaluate(bundle, test, args.workers, RESULTS / "eval_robot_test_recommended")
    t_chosen = None
    if choice["sw"] is not None and describe_sw(choice["sw"]) != describe_sw(recommended):
        t_chosen = evaluate(bundle, test, args.workers, RESULTS / "eval_robot_test_chosen", sw=choice["sw"])
    payload = {"machine": machine(), "bundle": str(bundle), "objective": objective.to_dict(),
               "validation_seed": VALIDATION_SEED,
               "validation": {k: v[k] for k in ("data", "sequences", "frames", "rows", "sw_effect", "obstacle_notes",
                                                "seconds")},
               "validation_sweep": brief_sweep(v["sweep"][name], off_v, objective),
               "choice": {k: choice[k] for k in ("sw", "note", "rule", "eligible", "considered")},
               "test_recommended": t_rec, "test_chosen": t_chosen,
               "command": "python -m benchmarks.eval_robot" + (f" --bundle {args.bundle}" if args.bundle else "")}
    RESULTS.mkdir(exist_ok=True)
    with atomic_file(RESULTS / "eval_robot.json", force=True) as tmp:
        tmp.write_text(json.dumps(payload, indent=2))
    return payload


def report(payload):
    """The markdown report and the pictures comparing the settings, from the payload alone."""
    from ascsw.evaluation import robot_plots
    from ascsw.evaluation.report import describe_sw, markdown

    v, choice, t_rec, t_chosen = (payload[k] for k in ("validation", "choice", "test_recommended", "test_chosen"))
    off_t, rec_t = (next(r for r in t_rec["rows"] if r["sw"] is s) for s in (False, True))
    rows = [("SW off", off_t), (f"the bundle's recommended SW {describe_sw(rec_t['sw_params'])} (surest mIoU gain)",
                                rec_t)]
    effects = [("the bundle's recommended SW", t_rec["sw_effect"][0])]
    if t_chosen is not None:
        ch_t = next(r for r in t_chosen["rows"] if r["sw"])
        rows.append((f"the robot objective's SW {describe_sw(ch_t['sw_params'])}", ch_t))
        effects.append(("the robot objective's SW", t_chosen["sw_effect"][0]))
    short = [(label.split(" (")[0].replace("the bundle's ", "").replace("the robot objective's ", "robot "),
              r["obstacles"]) for label, r in rows]
    pictures = [robot_plots.plot_recall_by_band(short, str(RESULTS / "eval_robot_recall_by_band.png"),
                                                "default bundle, test sequences: cable recall by distance band"),
                robot_plots.plot_persistence(short, str(RESULTS / "eval_robot_phantom_persistence.png"),
                                             "default bundle, test sequences: how long phantom obstacles last")]
    eligible = [r for r in payload["validation_sweep"] if r["eligible"]]
    voting = [r for r in eligible if r["votes"]]
    erosion = [r for r in payload["validation_sweep"] if not r["votes"] and r["meets_criteria"]]
    meets = v["sw_effect"][0].get("meets_objective") or {}
    m = payload["machine"]
    md = ["# The default bundle by what the robot needs (#23)\n",
          f"`{payload['command']}`, {m['date']}; bundle {payload['bundle']} ({off_t['artifact']}). Machine: {m['cpu']}, "
          f"{m['cores']} cores, shared with other jobs (accuracy only: no timing is recorded here).\n",
          f"Objective (host profile `[objective]`): {payload['objective']['rule']}.\n",
          f"## Chosen on the validation sequences ({v['sequences']} x {v['frames'] // v['sequences']} frames, seed "
          f"{payload['validation_seed']}; {choice['considered']} candidates: the settings of the frontier's grid that "
          "vote and the erosion alone)\n",
          f"{choice['note']}.\n",
          f"Eligible: {len(eligible)} of {choice['considered']}"
          + (": " + ", ".join(describe_sw(r) for r in eligible) if eligible else "")
          + f" ({len(voting)} of them voting). The bundle's recommended SW on validation: "
          + ("meets the objective" if meets.get("eligible") else "does not meet it: " + "; ".join(meets.get("reasons", [])))
          + ".\n",
          "The erosion alone (the settings whose vote cannot drop anything, tolerance >= window - 1, give the same "
          "masks as its one-frame form) meeting the criteria: " + (", ".join(
              f"{describe_sw(r)} (recall within 2 m {r['near_recall_change']['pooled_delta']:+.4f})" for r in erosion)
              if erosion else "none") + ".\n",
          f"## Test sequences ({t_rec['sequences']} x {t_rec['frames'] // t_rec['sequences']} frames, seed 2026), "
          "scored once\n"] + row_table(rows)
    for label, e in effects:
        md += [f"\nSW effect of {label} on the test sequences:\n"] + effect_table(e)
        if e.get("meets_objective") is not None:
            mo = e["meets_objective"]
            md.append("Against the robot objective: " + ("meets it" if mo["eligible"] else
                                                          "does not meet it: " + "; ".join(mo["reasons"])) + ".")
    own = [p for p in t_rec["plots"] + (t_chosen["plots"] if t_chosen else []) if p.endswith(".png")]
    md += ["", "Pictures: " + ", ".join(Path(p).name for p in pictures + own if p), "",
           "## The test run's full report (SW off and the bundle's recommended SW)\n", markdown(t_rec)]
    (RESULTS / "eval_robot.md").write_text("\n".join(md) + "\n")
    print("\n".join(md[:40]))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", help="default: the default export (bundled ascnet, host operating point)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--report-only", action="store_true", help="remake the markdown and pictures from eval_robot.json")
    args = ap.parse_args()
    payload = json.loads((RESULTS / "eval_robot.json").read_text()) if args.report_only else run(args)
    report(payload)


if __name__ == "__main__":
    command(main)
