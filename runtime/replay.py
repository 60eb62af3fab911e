"""Replay a source through a built pipeline into a ROS 2 mcap bag (what `ascsw-run` does).

Output: OUT/ is a ROS 2 bag (metadata.yaml + mcap) with, per colour frame, one mono8 mask and one PointCloud2
on the colour frame's header stamp and frame id, plus summary.json and optional masks/ and overlays/ PNGs. It
is staged beside OUT and renamed into place only when the whole input has been read: a run that fails as a
whole leaves nothing. A frame that cannot be decoded or processed is counted and named with its reason in
the summary, and the run goes on; so is a colour frame whose depth could not be used (its mask is still
written, its cloud is not): ``depth_failed`` counts them all, ``depth_undecodable`` those whose depth could not
be decoded and ``depth_mismatched`` those whose depth decoded but does not match the colour image or the
intrinsics (points would land in the wrong place); each entry of ``depth_failures`` says its ``kind``. Where the container states how many frames it holds, the decoded count is
compared with it. A run is complete only when every frame was processed with its depth: frames without
paired depth and depth that paired with no frame make it incomplete (exit 3), each said in a note.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import cv2

from ascsw.errors import AscswError
from ascsw.runtime.io.images import write_png
from ascsw.runtime.io.ros_messages import overlay
from ascsw.runtime.stats import summarize_ms

MAX_LISTED = 20  # failures named in the summary; all are counted


def replay(source, pipeline, out: str, force: bool = False, save_masks: bool = False, save_overlays: bool = False,
           base_frame: Optional[str] = None, progress: bool = True, notes: Optional[List[str]] = None,
           inputs: Optional[List[str]] = None, follow_camera_info: bool = True,
           overlap: Optional[bool] = None) -> Dict[str, Any]:
    """Run every frame of ``source`` through ``pipeline`` (built by the caller, e.g. Pipeline.from_bundle) and
    write the output bag; returns the summary. ``inputs`` are paths the output must not overwrite.
    ``follow_camera_info``: a frame that carries its own camera_info (bags) is projected with it, the projector
    rebuilt and SW reset when it changes; False keeps the caller's projector (--intrinsics).
    ``overlap``: run each frame's network while the frame before it is finished (Pipeline.submit / finish; None:
    where ``pipeline.overlap_pays()``, a GPU or CPU threads to spare); the outputs are the same either way."""
    from ascsw.fsutil import check_writable, fsync_file, replace_with, staging
    from ascsw.progress import progress_bar

    out_path = Path(out)
    check_writable(out_path, force, inputs=[source.path] + list(inputs or []))
    with staging(out_path) as stage:
        bag_dir = stage / out_path.name
        summary = _run(source, pipeline, bag_dir, save_masks, save_overlays, base_frame, progress, progress_bar,
                       follow_camera_info, pipeline.overlap_pays() if overlap is None else overlap)
        if not summary["processed"]:  # nothing to keep: an earlier output (--force) stays, exit 1 means nothing written
            raise AscswError(_nothing_processed(source.path, summary, out_path))
        summary.update(input=str(source.path), notes=list(notes or []) + summary.pop("notes"), **source.describe())
        (bag_dir / "summary.json").write_text(json.dumps(summary, indent=2))
        for f in bag_dir.iterdir():  # the bag and summary synced: late write errors fail the run, not the reader
            if f.is_file():
                fsync_file(f)
        replace_with(bag_dir, out_path, force)  # without force, an output another run wrote meanwhile is kept
    return summary


def _nothing_processed(path, summary: Dict[str, Any], out: Path) -> str:
    """The one message of a run that processed no frame: the first failures and the run's notes (what the summary
    would have said), since no summary.json is written."""
    first = "; ".join(f"frame {f['index']}: {f['error']}" for f in summary["failures"][:3])
    kept = f"{out} left as it was" if out.exists() or out.is_symlink() else f"{out} not written"
    notes = "".join(f"; note: {n}" for n in summary.get("notes", []))
    return (f"{path}: no frame could be processed ({summary['frames']} read, {summary['failed']} failed"
            f"{': ' + first if first else ''}){notes}; {kept}")


class _CameraInfoFollower:
    """Keeps the pipeline's projector on the camera_info paired with each frame: rebuilt (SW reset) when what the
    camera_info says changes, a refused one costing only the depth of the frames paired with it."""

    def __init__(self, source, pipeline):
        self.source, self.pipeline = source, pipeline
        self.key: Optional[tuple] = None
        self.changes = 0
        self.refused: Dict[tuple, str] = {}
        self._last: Any = None  # the camera_info object last judged, and what was found: frames repeat one

    def problem(self, info) -> Optional[str]:
        if info is not self._last:
            self._last, self._last_problem = info, self._judge(info)
        return self._last_problem

    def _judge(self, info) -> Optional[str]:
        from ascsw.runtime.intrinsics import info_key

        try:
            key = info_key(info)
        except Exception as exc:  # noqa: BLE001 - a camera_info without a K of numbers
            return f"the camera_info on {self.source.info_topic} is unusable: {exc}"
        if key == self.key:
            return None
        if key in self.refused:
            return self.refused[key]
        try:
            projector = self.pipeline.projector.with_camera_info(info)
        except AscswError as exc:
            self.refused[key] = f"the camera_info on {self.source.info_topic} is refused: {exc}"
            return self.refused[key]
        if self.key is not None:
            self.changes += 1
            self.pipeline.reset()  # other intrinsics or another mode: SW state does not carry over
        self.pipeline.projector, self.key = projector, key
        return None


def _run(source, pipeline, bag_dir: Path, save_masks: bool, save_overlays: bool, base_frame: Optional[str],
         progress: bool, progress_bar, follow_camera_info: bool = True, overlap: bool = False) -> Dict[str, Any]:
    from ascsw.runtime.io.bags import McapBagWriter

    writer = McapBagWriter(bag_dir)
    extra = {name: bag_dir / name for flag, name in ((save_masks, "masks"), (save_overlays, "overlays")) if flag}
    for d in extra.values():
        d.mkdir()
    stages: Dict[str, List[float]] = {}
    failed: List[Dict[str, Any]] = []
    depth_failed: List[Dict[str, Any]] = []
    frames = points_total = with_points = 0
    shape = None
    in_base = base_frame and pipeline.projector is not None and pipeline.projector.extrinsic is not None
    follower = _CameraInfoFollower(source, pipeline) if follow_camera_info and pipeline.projector is not None else None
    camera_notes = list(pipeline.projector.notes) if pipeline.projector is not None else []
    t_start = time.perf_counter()

    def complete(f, pending) -> None:
        """Frame ``f``'s depth checked, the pipeline run on it (``pending``: its network, started one frame earlier;
        None: the whole frame here) and its outputs written; a frame that fails is counted and named."""
        nonlocal shape, points_total, with_points
        kind = "undecodable"
        if f.depth is not None and follower is not None and f.camera_info is not None:
            problem = follower.problem(f.camera_info)
            if problem is not None:
                f.depth, f.depth_error, kind = None, problem, "geometry"
            camera_notes.extend([n for n in pipeline.projector.notes if n not in camera_notes])
        if f.depth is not None and pipeline.projector is not None:
            problem = pipeline.projector.geometry_error(f.depth.shape, f.rgb.shape[:2])
            if problem is not None and follower is not None and follower.key is not None:
                problem += (f"; no camera_info on {source.info_topic} seen for a "
                            f"{f.depth.shape[1]}x{f.depth.shape[0]} image")
            if problem is not None:  # the mask is still good; points would land in the wrong place
                f.depth, f.depth_error, kind = None, problem, "geometry"
        if f.depth_error:
            depth_failed.append({"index": f.index, "stamp": f.stamp, "kind": kind, "error": f.depth_error})
        try:
            if shape is not None and f.rgb.shape != shape:
                pipeline.reset()  # a new camera mode: SW state does not carry over
            shape = f.rgb.shape
            r = pipeline.finish(pending, f.depth, f.stamp) if pending is not None else \
                pipeline.process(f.rgb, f.depth, f.stamp)
        except Exception as exc:  # one bad frame must not cost the good ones: count it, name it, go on
            reason = str(exc) if isinstance(exc, AscswError) else f"{type(exc).__name__}: {exc}"
            failed.append({"index": f.index, "stamp": f.stamp, "error": reason[:300]})
            return
        for k, v in r.timings.items():
            stages.setdefault(k, []).append(v)
        writer.write_mask(f.log_time, f.stamp_ns, f.frame_id, r.filtered_mask)
        if r.points is not None:
            with_points += 1
            points_total += len(r.points)
            writer.write_cloud(f.log_time, f.stamp_ns, base_frame if in_base else f.frame_id, r.points)
        if "masks" in extra:  # checked writes: a full disk fails the run (cv2.imwrite only returns False)
            write_png(extra["masks"] / f"{f.index:06d}.png", r.filtered_mask)
        if "overlays" in extra:
            write_png(extra["overlays"] / f"{f.index:06d}.png",
                      cv2.cvtColor(overlay(f.rgb, r.filtered_mask), cv2.COLOR_RGB2BGR))

    # With the overlap, (frame, its network under way): a bag's frames are all waiting, so the next frame's network
    # runs while SW, projection and writing work on this one.
    ahead = None
    try:
        with progress_bar(source.count or 0, "replay", disable=not progress) as bar:
            for f in source.frames():
                frames += 1
                bar.update(1)
                if f.error:
                    if ahead is not None:  # failures stay in frame order
                        done, ahead = ahead, None
                        complete(*done)
                    failed.append({"index": f.index, "stamp": f.stamp, "error": f.error})
                    continue
                if not overlap:
                    complete(f, None)
                    continue
                done, ahead = ahead, (f, pipeline.submit(f.rgb))
                if done is not None:
                    complete(*done)
            if ahead is not None:
                done, ahead = ahead, None
                complete(*done)
    finally:
        pipeline.discard_all()  # nothing left in flight, whatever ended the run (an error drops the frames)
        writer.close()
    if frames == 0:
        raise AscswError(f"{source.path}: the input holds no colour frames")
    notes = []
    miscounted = bool(source.count and frames != source.count)
    if miscounted:
        notes.append(f"the container says {source.count} frames, {frames} were decoded: "
                     f"{abs(source.count - frames)} {'missing' if frames < source.count else 'extra'}")
    notes += list(source.notes) + camera_notes
    if follower is not None and follower.changes:
        notes.append(f"the camera_info on {source.info_topic} changed {follower.changes} times (intrinsics or "
                     "resolution): the projector was rebuilt and SW reset at each")
    notes += pairing_notes(source.stats)
    over = getattr(pipeline.sw, "frames_over_bound", 0)
    if over:
        notes.append(f"{over} frames had more than {pipeline.sw.max_matched} mask components (noise, not cables): SW "
                     "matched the largest that many, the smaller started new ids (the runtime's one bound beyond SW.md: "
                     "runtime/filter.py MAX_MATCHED)")
    lost = miscounted or source.stats.get("unpaired", 0) or source.stats.get("depth_secondary_unmatched", 0) or \
        source.depth_refused
    processed = frames - len(failed)
    total_ms = sum(stages.get("total", [0.0]))
    wall_s = time.perf_counter() - t_start
    return {"frames": frames, "container_frames": source.count, "processed": processed, "failed": len(failed),
            "failures": failed[:MAX_LISTED], "depth_failed": len(depth_failed), "depth_failures": depth_failed[:MAX_LISTED],
            "depth_undecodable": sum(d["kind"] == "undecodable" for d in depth_failed),
            "depth_mismatched": sum(d["kind"] == "geometry" for d in depth_failed),
            "unpaired": source.stats.get("unpaired", 0), "depth_unmatched": source.stats.get("depth_secondary_unmatched", 0),
            "frames_with_points": with_points, "points": points_total,
            "stages_ms": {k: summarize_ms(v) for k, v in stages.items() if v},
            "pipeline_fps": processed / (total_ms / 1e3) if total_ms else 0.0,  # 1 / a frame's own mean time
            "replay_fps": processed / wall_s if wall_s > 0 else 0.0,  # end to end: decoding and writing in it
            "overlap": overlap,
            "wall_s": wall_s, "python": sys.version.split()[0],
            "segmenter": pipeline.segmenter.describe(), "notes": notes,
            "complete": not failed and not depth_failed and not lost}


def pairing_notes(stats: Dict[str, int]) -> List[str]:
    """What the pairing could not do, for the summary: frames without depth, depth no frame took, clock jumps."""
    notes = []
    if stats.get("depth_secondary_unmatched"):
        unread = stats.get("colour_unstamped", 0)
        why = (f"; {unread} colour messages could not be read for their stamp, their depth among these" if unread else
               ": another clock, or stamped in the future?")
        notes.append(f"{stats['depth_secondary_unmatched']} depth messages paired with no colour frame (their stamps "
                     f"match none within the pairing tolerance{why})")
    if stats.get("depth_undecodable"):
        notes.append(f"{stats['depth_undecodable']} depth messages could not be read for their stamp")
    jumps = max(stats.get("depth_stamp_jumps", 0), stats.get("label_stamp_jumps", 0))
    if jumps:
        notes.append(f"the colour stamps jumped by more than a second {jumps} times (clock reset, sim time, a driver "
                     "restart or merged bags); pairing went on after each jump")
    return notes
