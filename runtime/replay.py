"""Bag / folder / video replay through the pipeline into a ROS 2 mcap bag (what `ascsw-run` does).

Output: OUT/ is a ROS 2 bag (mcap) with, per colour frame, one mono8 mask and one PointCloud2 on the colour
frame's header stamp and frame id, plus summary.json and optional masks/ and overlays/ PNGs. It is staged
beside OUT and renamed into place only when the whole input has been read: a failed run leaves nothing.
Frames that fail are counted and listed, never dropped silently.
"""
from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, List, Optional

import cv2
import numpy as np

from ascsw.bench.stats import summarize_ms
from ascsw.errors import AscswError


def overlay(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    out = rgb.copy()
    on = mask > 0
    out[on] = (0.4 * out[on] + 0.6 * np.array([255, 0, 255])).astype(np.uint8)
    return out


def replay(input_path: str, pipeline, out: str, force: bool = False, require_depth: bool = False,
           save_masks: bool = False, save_overlays: bool = False, projector_options: Optional[Dict[str, Any]] = None,
           intrinsics: Optional[List[float]] = None, base_frame: Optional[str] = None, progress: bool = True,
           **source_options: Any) -> Dict[str, Any]:
    from ascsw.fsutil import check_writable
    from ascsw.progress import progress_bar
    from ascsw.runtime.io.sources import open_source
    from ascsw.runtime.projector import DepthProjector

    out_path = Path(out)
    check_writable(out_path, force)
    source = open_source(input_path, **source_options)
    notes = []
    try:
        if source.depth_topic is None:
            if require_depth:
                raise AscswError(f"{input_path}: no depth found (no aligned depth topic / depth folder) and "
                                 "--require-depth was given; name the topic with --depth-topic")
            notes.append("no depth in the input: masks only, no obstacle points")
        elif pipeline.projector is None:
            info = {"k": [intrinsics[0], 0, intrinsics[2], 0, intrinsics[1], intrinsics[3], 0, 0, 1]} if intrinsics \
                else source.camera_info()
            if info is None:
                raise AscswError(f"{input_path}: depth but no camera_info; give --intrinsics FX FY CX CY")
            pipeline.projector = DepthProjector.from_camera_info(info, **(projector_options or {}))
        stage = Path(tempfile.mkdtemp(prefix=f".{out_path.name}.", suffix=".tmp", dir=out_path.parent or Path(".")))
        try:
            summary = _run(source, pipeline, stage / out_path.name, save_masks, save_overlays, base_frame, progress,
                           progress_bar)
            summary.update(input=str(input_path), notes=notes, unpaired=source.unpaired,
                           colour_topic=getattr(source, "colour_topic", None), depth_topic=source.depth_topic)
            (stage / out_path.name / "summary.json").write_text(json.dumps(summary, indent=2))
            if out_path.exists():
                shutil.rmtree(out_path) if out_path.is_dir() else out_path.unlink()
            os.replace(stage / out_path.name, out_path)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    finally:
        source.close()
    return summary


def _run(source, pipeline, bag_dir: Path, save_masks: bool, save_overlays: bool, base_frame: Optional[str],
         progress: bool, progress_bar) -> Dict[str, Any]:
    from ascsw.runtime.bags_writer import open_writer

    writer = open_writer(bag_dir)
    extra = bag_dir.parent / "extra"
    for flag, name in ((save_masks, "masks"), (save_overlays, "overlays")):
        if flag:
            (extra / name).mkdir(parents=True, exist_ok=True)
    stages: Dict[str, List[float]] = {}
    failed: List[Dict[str, Any]] = []
    frames = points_total = with_depth = 0
    shape = None
    t_start = time.perf_counter()
    try:
        with progress_bar(source.count or 0, "replay", disable=not progress) as bar:
            for f in source.frames():
                frames += 1
                bar.update(1)
                if f.error:
                    failed.append({"index": f.index, "stamp": f.stamp, "error": f.error})
                    continue
                try:
                    if shape is not None and f.rgb.shape != shape:
                        pipeline.reset()  # a new camera mode: SW state does not carry over
                    shape = f.rgb.shape
                    r = pipeline.process(f.rgb, f.depth, f.stamp)
                except AscswError as exc:
                    failed.append({"index": f.index, "stamp": f.stamp, "error": str(exc)})
                    continue
                for k, v in r.timings.items():
                    stages.setdefault(k, []).append(v)
                frame_id = base_frame if (base_frame and pipeline.projector is not None
                                          and pipeline.projector.extrinsic is not None) else f.frame_id
                writer.write_mask(f.log_time, f.stamp_ns, f.frame_id, r.filtered_mask)
                if r.points is not None:
                    with_depth += 1
                    points_total += len(r.points)
                    writer.write_cloud(f.log_time, f.stamp_ns, frame_id, r.points)
                if save_masks:
                    cv2.imwrite(str(extra / "masks" / f"{f.index:06d}.png"), r.filtered_mask)
                if save_overlays:
                    cv2.imwrite(str(extra / "overlays" / f"{f.index:06d}.png"),
                                cv2.cvtColor(overlay(f.rgb, r.filtered_mask), cv2.COLOR_RGB2BGR))
    finally:
        writer.close()
    if extra.is_dir():
        for sub in extra.iterdir():
            os.replace(sub, bag_dir / sub.name)
        extra.rmdir()
    if frames == 0:
        raise AscswError("the input holds no colour frames")
    wall = time.perf_counter() - t_start
    total_ms = sum(stages.get("total", [0.0]))
    return {"frames": frames, "processed": frames - len(failed), "failed": len(failed), "failures": failed[:20],
            "frames_with_points": with_depth, "points": points_total, "stages_ms": {k: summarize_ms(v) for k, v in stages.items() if v},
            "pipeline_fps": (frames - len(failed)) / (total_ms / 1e3) if total_ms else 0.0,
            "wall_s": wall, "python": sys.version.split()[0],
            "segmenter": pipeline.segmenter.describe()}
