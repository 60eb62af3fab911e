"""Measured rows: the pipeline's stages on this machine, configurations interleaved frame by frame.

Interleaving (one frame of each configuration in turn) keeps the comparison fair on a shared, noisy machine:
a burst of load hits every configuration alike. Warm-up, duration and iteration counts come from the
profile's protocol.
"""
from __future__ import annotations

import resource
import time
from typing import Any, Dict, List, Sequence, Tuple

from ascsw.runtime.stats import summarize_ms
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
            protocol: Dict[str, Any], threads: int, providers=None,
            backends: Sequence[str] = ("onnxruntime",), power: bool = False) -> List[Dict[str, Any]]:
    """Every (backend, precision, SW) pipeline of the bundle, interleaved frame by frame. With ``power`` (on a
    Jetson), each pipeline then runs alone for the protocol's duration while tegrastats is sampled: power cannot
    be told apart between interleaved pipelines."""
    configs: List[Tuple[str, bool, Pipeline, Dict[str, Any]]] = []
    for backend, p, sw in [(b, p, sw) for b in backends for p in precisions for sw in sw_modes]:
        if backend == "openvino" and p == "fp16":
            continue  # fp16 graphs are for GPUs
        proj = DepthProjector(intrinsics["fx"], intrinsics["fy"], intrinsics["cx"], intrinsics["cy"], voxel_size=0.02)
        t0 = time.perf_counter()
        pipe = Pipeline.from_bundle(bundle, precision=p, threads=threads, providers=providers, sw=sw, projector=proj,
                                    backend=backend)
        created = time.perf_counter() - t0
        t1 = time.perf_counter()
        pipe.segmenter.segment(frames[0][0])
        first = time.perf_counter() - t1
        seg = pipe.segmenter
        configs.append((p, sw, pipe, {"session_create_ms": created * 1e3, "first_inference_ms": first * 1e3,
                                      "providers": seg.providers, "file": seg.model_file, "backend": seg.backend,
                                      "inference_precision": seg.inference_precision, "engine": seg.describe(),
                                      "sw_params": pipe.sw.settings().to_dict() if pipe.sw is not None else None}))
    stats = measure_pipelines([c[2] for c in configs], frames, protocol)
    rows = []
    for (p, sw, pipe, info), st in zip(configs, stats):
        rows.append({"precision": p, "sw": sw, **st, **info, "peak_rss_mb": peak_rss_mb()})
    for row, (_, _, pipe, _) in zip(rows, configs):
        row["power"] = measure_power(pipe, frames, protocol) if power else {
            "measured": False, "note": "not measured (tegrastats is on Jetsons only)"}
    return rows


def measure_power(pipe: Pipeline, frames, protocol: Dict[str, Any]) -> Dict[str, Any]:
    from ascsw.bench.power import TegrastatsSampler, summarize

    if not TegrastatsSampler.available():
        return {"measured": False, "note": "not measured (no tegrastats on this device)"}
    with TegrastatsSampler() as sampler:
        end, n, t0 = time.perf_counter() + float(protocol.get("duration_s", 3.0)), 0, time.perf_counter()
        while time.perf_counter() < end or n < 10:
            pipe.process(*frames[n % len(frames)])
            n += 1
        fps = n / (time.perf_counter() - t0)
    return summarize(sampler.lines, fps)
