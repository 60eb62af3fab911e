"""Measured rows: the pipeline's stages on this machine, configurations interleaved frame by frame.

Interleaving (one frame of each configuration in turn) keeps the comparison fair on a shared, noisy machine:
a burst of load hits every configuration alike. Warm-up, duration and iteration counts come from the
profile's protocol.
"""
from __future__ import annotations

import resource
import time
from typing import Any, Dict, List, Sequence, Tuple

from ascsw.bench.stats import summarize_ms
from ascsw.runtime import DepthProjector, Pipeline
from ascsw.runtime.pipeline import STAGES


def synthetic_frames(count: int, width: int, height: int, seed: int = 99):
    from ascsw.data.oblique import render_sequence

    seq = render_sequence(seed, 0, frames=count, width=width, height=height)
    return [(f.rgb, f.depth) for f in seq], seq.info["intrinsics"]


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure_pipelines(pipelines: Sequence[Pipeline], frames, protocol: Dict[str, Any],
                      progress=None) -> List[Dict[str, Any]]:
    """Per-stage statistics of each pipeline, frames given to every pipeline in turn (interleaved)."""
    samples = [{k: [] for k in STAGES} for _ in pipelines]
    warm_end = time.perf_counter() + float(protocol.get("warmup_s", 0.5))
    i = 0
    while time.perf_counter() < warm_end:
        for pipe in pipelines:
            pipe.process(*frames[i % len(frames)])
        i += 1
    end = time.perf_counter() + float(protocol.get("duration_s", 3.0)) * len(pipelines)
    n, min_it = 0, int(protocol.get("min_iterations", 10))
    while n < min_it or time.perf_counter() < end:
        rgb, depth = frames[n % len(frames)]
        for c, pipe in enumerate(pipelines):
            r = pipe.process(rgb, depth)
            for k in STAGES:
                samples[c][k].append(r.timings[k])
        n += 1
        if progress:
            progress(1)
    return [{"stages_ms": {k: summarize_ms(v) for k, v in s.items()}, "iterations": n} for s in samples]


def measure(bundle: str, precisions: Sequence[str], sw_modes: Sequence[bool], frames, intrinsics: Dict[str, float],
            protocol: Dict[str, Any], threads: int, providers=None) -> List[Dict[str, Any]]:
    configs: List[Tuple[str, bool, Pipeline, Dict[str, Any]]] = []
    for p in precisions:
        for sw in sw_modes:
            proj = DepthProjector(intrinsics["fx"], intrinsics["fy"], intrinsics["cx"], intrinsics["cy"], voxel_size=0.02)
            t0 = time.perf_counter()
            pipe = Pipeline.from_bundle(bundle, precision=p, threads=threads, providers=providers, sw=sw, projector=proj)
            created = time.perf_counter() - t0
            t1 = time.perf_counter()
            pipe.segmenter.segment(frames[0][0])
            first = time.perf_counter() - t1
            seg = pipe.segmenter
            configs.append((p, sw, pipe, {"session_create_ms": created * 1e3, "first_inference_ms": first * 1e3,
                                          "providers": seg.providers, "file": seg.model_file,
                                          "sw_params": pipe.sw.settings().to_dict() if pipe.sw is not None else None}))
    stats = measure_pipelines([c[2] for c in configs], frames, protocol)
    rows = []
    for (p, sw, pipe, info), st in zip(configs, stats):
        rows.append({"precision": p, "sw": sw, **st, **info, "peak_rss_mb": peak_rss_mb()})
    return rows
