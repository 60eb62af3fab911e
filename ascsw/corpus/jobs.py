"""Evaluation and replay over a corpus: one unit per recording, results stored per recording, pooled at the end.

OUT/recordings/<name>.json holds each finished recording's result (written atomically, with the job's key:
bundle, precision, backend, SW, topics). A re-run with the same job skips every recording whose result is
there, so an interrupted corpus run resumes where it stopped; a failed recording is not stored and is tried
again. The driver reports recordings done / failed / left and frames per second as results arrive, then
pools: confusion counts summed over recordings (exactly what one big evaluation would count), per-recording
scores, and the SW effect with its interval over recordings. Recordings that carry depth, intrinsics and labels
(oblique sequence folders; bags with aligned depth and a camera_info) also get the obstacle metrics
(ascsw.evaluation.obstacles: what the robot's costmap gets), their counts pooled the same way beside the IoU;
each recording without them gets one note, and its IoU.

OUT is checked like every output before any work: not an existing file, not (inside, or holding) an input
recording or the bundle, and, when it exists, a corpus output (or empty) rather than some other folder that
results would be written into. One run at a time writes OUT: it holds a lock there, and a second run refuses.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

from ascsw.corpus.recordings import find_recordings, result_name
from ascsw.corpus.units import Job
from ascsw.errors import AscswError


class Progress:
    def __init__(self, total: int, quiet: bool):
        self.total, self.done, self.failed, self.frames, self.quiet = total, 0, 0, 0, quiet
        self.t0 = time.perf_counter()

    def add(self, result: Dict[str, Any]) -> None:
        self.done += 1
        self.failed += 0 if result.get("ok") else 1
        self.frames += int(result.get("frames") or 0)
        if not self.quiet:
            dt = time.perf_counter() - self.t0
            state = "ok" if result.get("ok") else f"FAILED: {result.get('error', '')[:120]}"
            print(f"corpus: {self.done}/{self.total} done, {self.failed} failed, {self.total - self.done} left, "
                  f"{self.frames / dt if dt > 0 else 0:.1f} frames/s; {Path(result['recording']).name}: {state}",
                  file=sys.stderr, flush=True)


def _load_done(results_dir: Path, key: str) -> Dict[str, Dict[str, Any]]:
    from ascsw.runtime.documents import read_json

    done = {}
    for p in results_dir.glob("*.json"):
        try:
            r = read_json(p)  # limited: a result nested 100,000 deep is damaged, not a RecursionError
        except AscswError:
            continue  # a damaged result is redone
        if isinstance(r, dict) and r.get("job_key") == key and r.get("ok"):
            done[r["recording"]] = r
    return done


CORPUS_MARKS = ("recordings", "report.json", "report.md", "bags", ".ascsw-run.lock")


def check_corpus_output(out: Path, recordings: Sequence[Path], bundle: Optional[str], option: str = "-o",
                        specs: Sequence[str] = ()) -> None:
    """OUT may be new, empty or an earlier corpus output; never a file, an input or the bundle, nor inside a folder
    the corpus was given as (its next run would meet the results there as a recording it cannot read)."""
    from ascsw.fsutil import check_not_input

    if out.exists() and not out.is_dir():
        raise AscswError(f"{option} {out} is a file; a corpus writes a folder (recordings/, report.json, ...): "
                         "choose a new or empty folder")
    check_not_input(out, list(recordings) + [bundle], option)
    for folder in (Path(s) for s in specs if Path(s).is_dir()):
        if out.resolve() == folder.resolve() or folder.resolve() in out.resolve().parents:
            raise AscswError(f"{option} {out} lies inside the corpus folder {folder}: the next run over it would "
                             "meet the results as a recording it cannot read; choose an output outside it")
    if out.is_dir():
        entries = [e.name for e in out.iterdir()]
        if entries and not any(e in CORPUS_MARKS for e in entries):
            raise AscswError(f"{option} {out} holds other files ({', '.join(sorted(entries)[:3])}) and is not a corpus "
                             "output; results would be written among them: choose a new or empty folder")


def run_corpus(specs: Sequence[str], job: Job, out: str, workers: int = 1, ray_address: Optional[str] = None,
               quiet: bool = False, timeout_s: Optional[float] = None) -> Dict[str, Any]:
    """Every recording of the corpus ``specs`` through ``job``; OUT locked while it runs (see above)."""
    from ascsw.fsutil import hold_output_lock

    recordings, skipped = find_recordings(specs)
    out_dir = Path(out)
    check_corpus_output(out_dir, recordings, job.bundle_path, specs=specs)
    made = not out_dir.exists()
    try:
        with hold_output_lock(out_dir, "-o"):
            return _run_locked(recordings, skipped, job, out_dir, workers, ray_address, quiet, timeout_s)
    except BaseException:
        if made:  # a run that failed before storing anything (no cluster there, a bundle that fails its hashes)
            _remove_if_empty(out_dir / "recordings", out_dir)  # leaves no empty folder; results are never removed
        raise


def _remove_if_empty(*folders: Path) -> None:
    """Each folder in turn, inner first, while they are empty (rmdir removes nothing else)."""
    for folder in folders:
        try:
            folder.rmdir()
        except FileNotFoundError:  # never made (a bundle failing its hashes stops the run before recordings/)
            continue
        except OSError:  # not empty: kept, and so is every folder around it
            return


def _run_locked(recordings, skipped, job: Job, out_dir: Path, workers: int, ray_address: Optional[str], quiet: bool,
                timeout_s: Optional[float]) -> Dict[str, Any]:
    from ascsw.corpus import execute
    from ascsw.fsutil import atomic_file
    from ascsw.runtime.bundle import Bundle

    bundle = Bundle(str(job.bundle_path), expect_sha256=job.manifest_sha256)
    problems = bundle.check_all()
    if problems:
        raise AscswError(problems[0])
    results_dir = out_dir / "recordings"
    results_dir.mkdir(parents=True, exist_ok=True)
    key = job.key()
    done = _load_done(results_dir, key)
    todo = [str(r) for r in recordings if str(r) not in done]
    progress = Progress(len(todo), quiet)
    failures: List[Dict[str, Any]] = []

    def keep(result: Dict[str, Any]) -> None:
        progress.add(result)
        if not result.get("ok"):
            failures.append({"recording": result["recording"], "error": result.get("error")})
            return
        result = {**result, "job_key": key}
        with atomic_file(results_dir / f"{result_name(Path(result['recording']))}.json", force=True) as tmp:
            tmp.write_text(json.dumps(result))
        done[result["recording"]] = result

    if not quiet:
        print(f"corpus: {len(recordings)} recordings ({len(recordings) - len(todo)} already done), {len(skipped)} "
              f"entries skipped; running on {'Ray ' + ray_address if ray_address else f'{workers} local process(es)'}",
              file=sys.stderr, flush=True)
    t0 = time.perf_counter()
    cluster = None
    if ray_address:
        from ascsw.cluster import HeadLost

        files = bundle.snapshot()  # checked bytes, shipped once
        try:
            cluster = execute.run_ray(ray_address, todo, job, files, keep, timeout_s=timeout_s)
        except HeadLost as exc:
            raise AscswError(f"{exc}; {len(done)} of {len(recordings)} recordings are stored in {results_dir}: run the "
                             "same command again against a running cluster to do the rest") from None
    else:
        execute.run_local(todo, job, workers, keep, timeout_s=timeout_s)
    wall = time.perf_counter() - t0
    finished = [done[str(r)] for r in recordings if str(r) in done]
    report = pooled(finished, job) if job.kind == "eval" and finished else {}
    return {"job": {"kind": job.kind, "key": key, "bundle": str(job.bundle_path), "manifest_sha256": job.manifest_sha256,
                    "precision": job.precision, "backend": job.backend},
            "recordings": len(recordings), "finished": len(finished), "failed": failures, "skipped_entries": skipped,
            "resumed": len(recordings) - len(todo), "wall_s": wall, "frames_this_run": progress.frames,
            "frames_per_s": progress.frames / wall if wall > 0 else 0.0, "execution": cluster or {"local_workers": workers},
            "per_recording": [summary_row(r, job) for r in finished], **report}


ROW_OBSTACLE_KEYS = ("near_recall", "near_in_view", "voxel_precision", "phantom_cells_per_frame",
                     "phantom_obstacles_per_frame", "phantom_frame_rate", "phantom_events", "phantom_duration_max")


def summary_row(r: Dict[str, Any], job: Job) -> Dict[str, Any]:
    row = {"recording": r["recording"], "frames": r.get("frames")}
    if job.kind == "eval":
        from ascsw import evaluation as ev
        from ascsw.corpus.units import obstacle_settings
        from ascsw.evaluation.obstacles import ObstacleCounts, counts_from_dict

        settings = obstacle_settings(job)
        for mode in ("off", "on"):
            row[mode] = {k: v for k, v in ev.scores_of([_counts(c) for c in r[mode]]).items()}
            parts = [counts_from_dict(c) for c in r.get(f"obstacles_{mode}") or [] if c is not None]
            if settings is not None and parts:
                o = ObstacleCounts.pooled(parts).scores(settings)
                row[mode]["obstacles"] = {k: o[k] for k in ROW_OBSTACLE_KEYS}
        if r.get("obstacle_notes"):
            row["obstacle_notes"] = r["obstacle_notes"]
    else:
        row.update({k: r.get(k) for k in ("processed", "failed_frames", "bag", "complete", "pipeline_fps")})
    return row


def _counts(d: Dict[str, Any]):
    from ascsw.evaluation import Counts

    return Counts(**d)


def pooled(results: List[Dict[str, Any]], job: Job) -> Dict[str, Any]:
    """Counts summed over every recording's sequences; the SW effect over recordings. With obstacle metrics: their
    counts summed over the sequences that have them, the SW effect on each with its interval over those
    sequences, and one note per recording without them."""
    from ascsw import evaluation as ev

    off = [_counts(c) for r in results for c in r["off"]]
    on = [_counts(c) for r in results for c in r["on"]]
    a, b = ev.scores_of(off, per_sequence=True), ev.scores_of(on, per_sequence=True)
    effect = ev.sw_effect(a, b) if len(off) > 1 else None
    strip = {k: v for k, v in a.items() if k != "per_sequence"}, {k: v for k, v in b.items() if k != "per_sequence"}
    out = {"pooled": {"without_sw": strip[0], "with_sw": strip[1], "sw": results[0]["sw"]}, "sw_effect": effect}
    if job.obstacles is not None:
        out.update(pooled_obstacles(results, job))
    return out


def pooled_obstacles(results: List[Dict[str, Any]], job: Job) -> Dict[str, Any]:
    from ascsw.corpus.units import obstacle_settings
    from ascsw.evaluation.obstacle_scoring import obstacle_effect, obstacle_scores_of
    from ascsw.evaluation.obstacles import counts_from_dict

    settings = obstacle_settings(job)
    parts: Dict[str, list] = {"off": [], "on": []}
    notes, measured = [], 0
    for r in results:
        have = r.get("obstacles_off") is not None
        measured += have
        for mode in parts:
            stored = r.get(f"obstacles_{mode}") if have else [None] * len(r[mode])
            parts[mode] += [None if c is None else counts_from_dict(c) for c in stored]
        if not have or any(c is None for c in r.get("obstacles_off") or []):
            why = "; ".join(r.get("obstacle_notes") or []) or "no depth and intrinsics"
            notes.append(f"{Path(r['recording']).name}: obstacle metrics skipped (IoU still reported): {why}")
    a, b = obstacle_scores_of(parts["off"], settings), obstacle_scores_of(parts["on"], settings)
    out: Dict[str, Any] = {"obstacle_notes": notes, "obstacles": None}
    if a is None:
        return out

    def strip(s):
        return {k: v for k, v in s.items() if k != "per_sequence"}

    out["obstacles"] = {"recordings": measured, "of_recordings": len(results), "settings": settings.to_dict(),
                        "without_sw": strip(a), "with_sw": strip(b),
                        "sw_effect": obstacle_effect(a, b) if a["sequences"] > 1 else None}
    return out


def markdown(report: Dict[str, Any]) -> str:
    lines = [f"# ascsw corpus {report['job']['kind']}\n",
             f"{report['recordings']} recordings: {report['finished']} finished ({report['resumed']} from an earlier run), "
             f"{len(report['failed'])} failed, {len(report['skipped_entries'])} corpus entries skipped. "
             f"{report['frames_per_s']:.1f} frames/s this run ({report['wall_s']:.0f} s).\n"]
    if "pooled" in report:
        p = report["pooled"]
        lines += ["| | cable IoU | 2-class mIoU | mean per-frame cable IoU | frames |", "|---|---|---|---|---|"]
        for label, s in (("without SW", p["without_sw"]), ("with SW", p["with_sw"])):
            lines.append(f"| {label} | {s['cable_iou']:.4f} | {s['miou']:.4f} | {s['mean_frame_cable_iou']:.4f} | {s['frames']} |")
        e = report.get("sw_effect")
        if e:
            lines.append(f"\nSW effect: mIoU {e['delta_miou']:+.4f}, better on {e['sequences_improved']} of {e['sequences']} "
                         f"recordings, 95% interval [{e['interval_95'][0]:+.4f}, {e['interval_95'][1]:+.4f}]")
    lines += obstacle_lines(report)
    for f in report["failed"]:
        lines.append(f"- failed: {f['recording']}: {f['error']}")
    for e, why in report["skipped_entries"]:
        lines.append(f"- skipped: {e}: {why}")
    return "\n".join(lines) + "\n"


def obstacle_lines(report: Dict[str, Any]) -> List[str]:
    """The pooled obstacle metrics beside the IoU table, the SW effect on them, and the recordings without them."""
    o = report.get("obstacles")
    lines: List[str] = []
    if o:
        from ascsw.evaluation.report import fmt as f

        near = o["settings"]["near_m"]

        lines += [f"\nWhat the robot gets (ascsw.evaluation.obstacles; {o['recordings']} of {o['of_recordings']} recordings "
                  "have depth, intrinsics and labels):\n",
                  f"| | recall within {near:g} m (n) | voxel precision | phantom cells / frame | phantom obstacles / frame | "
                  "frames with a phantom | phantom events | longest (frames) |", "|---|---|---|---|---|---|---|---|"]
        for label, s in (("without SW", o["without_sw"]), ("with SW", o["with_sw"])):
            lines.append(f"| {label} | {f(s['near_recall'])} ({s['near_in_view']}) | {f(s['voxel_precision'])} | "
                         f"{f(s['phantom_cells_per_frame'], 1)} | {f(s['phantom_obstacles_per_frame'], 2)} | "
                         f"{f(s['phantom_frame_rate'])} | {s['phantom_events']} | "
                         f"{s['phantom_duration_max'] if s['phantom_duration_max'] is not None else '-'} |")
        e = o.get("sw_effect")
        if e:
            parts = []
            for key, label in (("near_recall", f"recall within {near:g} m"), ("phantom_cells_per_frame", "phantom cells / frame")):
                x = e[key]
                if x["mean_sequence_delta"] is not None:
                    parts.append(f"{label} {x['mean_sequence_delta']:+.3f} [{x['interval_95'][0]:+.3f}, "
                                 f"{x['interval_95'][1]:+.3f}], lower on {x['sequences_lower']} of {x['sequences']}")
            if parts:
                lines.append("\nSW effect on obstacles (mean per-sequence change, 95% interval): " + "; ".join(parts))
    for note in report.get("obstacle_notes") or []:
        lines.append(f"- note: {note}")
    return lines
