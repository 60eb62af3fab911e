"""The SW sweep as Ray tasks (``ascsw-eval --sweep --ray ADDRESS``): consecutive points in chunks, the packed masks
put into the object store once (each host fetches them once per chunk it runs), the rows the same as the local
sweep's. Chunks rather than one task per point: a chunk unpacks the masks once for all its points, and two chunks
per cluster CPU still even out hosts of different speed."""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

from ascsw.errors import AscswError
from ascsw.evaluation import sw_sweep

SWEEP_CHUNKS_PER_CPU = 2


def _sweep_chunk(chunk: Tuple[int, List[Dict[str, Any]]], masks, truth=None) -> List[Dict[str, Any]]:
    """One Ray task: a run of consecutive sweep points over the masks (unpacked once for the chunk), scored for
    obstacles too when the ground truth on the floor came with them."""
    sw_sweep._unpack_for_sweep(masks)
    sw_sweep._SWEEP_TRUTH[:] = truth or []
    try:
        return [sw_sweep._sweep_point(sw) for sw in chunk[1]]
    finally:
        sw_sweep._SWEEP_MASKS.clear()
        sw_sweep._SWEEP_TRUTH.clear()


def sweep_on_ray(address: str, masks, points: List[Dict[str, Any]], progress=None,
                 execution: Optional[Dict[str, Any]] = None, truth=None) -> List[Dict[str, Any]]:
    """The scores of ``points`` (in their order), computed on the cluster at ``address``; ``execution`` receives
    where the chunks ran (ascsw.cluster.Cluster.summary, with the chunking)."""
    from ascsw.cluster import Cluster

    with Cluster(address) as cluster:
        n = max(1, min(len(points), SWEEP_CHUNKS_PER_CPU * int(cluster.summary()["cpus"] or 1)))
        size = -(-len(points) // n)
        chunks = [(i, points[i:i + size]) for i in range(0, len(points), size)]
        masks_ref = cluster.put(masks)
        truth_ref = cluster.put(truth) if truth is not None else None

        def done(o) -> None:
            if progress and o.ok:
                progress(len(o.item[1]))

        outcomes = cluster.map(_sweep_chunk, chunks, args=(masks_ref, truth_ref), on_outcome=done,
                               label=lambda c: f"sweep points {c[0]}-{c[0] + len(c[1]) - 1}")
        bad = [o for o in outcomes if not o.ok]
        if bad:
            raise AscswError(f"--ray {address}: {len(bad)} sweep chunk(s) failed on the cluster; first: "
                             f"{bad[0].label}: {bad[0].error}")
        if execution is not None:
            execution.update(cluster.summary(), chunks=len(chunks), points_per_chunk=size)
    return [r for o in outcomes for r in o.value]
