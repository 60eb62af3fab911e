"""Pictures of the obstacle metrics for the eval report: recall by distance band with and without SW, a
phantom-persistence histogram, and a few frames with the missed cables and the phantoms marked.
matplotlib is optional ([plot]); without it each picture is a line saying so."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from ascsw.evaluation.obstacles import ObstacleSettings, duration_histogram
from ascsw.fsutil import save_figure

NO_MATPLOTLIB = "matplotlib not installed: no plot (pip install 'ascsw[plot]')"
PICTURES = ("recall_by_band", "phantom_persistence", "frames")  # one model's pictures, STEM_NAME_KIND.png


def picture_path(stem: Path, name: str, kind: str) -> str:
    return f"{stem}_{name}_{kind}.png"


def _pyplot():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    return plt


def plot_recall_by_band(rows: Sequence[Tuple[str, Dict[str, Any]]], path: str, title: str,
                        near_label: str = "within 2 m", force: bool = False) -> Optional[str]:
    """Grouped bars: pooled recall per distance band (and within near_m), one bar per (label, obstacle scores)."""
    plt = _pyplot()
    if plt is None:
        return None
    bands = list(rows[0][1]["recall_by_band"]) + [near_label]
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    width = 0.8 / len(rows)
    for k, (label, o) in enumerate(rows):
        values = [o["recall_by_band"].get(b) for b in bands[:-1]] + [o["near_recall"]]
        xs = np.arange(len(bands)) + (k - (len(rows) - 1) / 2) * width
        ax.bar(xs, [np.nan if v is None else v for v in values], width, label=label)
        for x, v in zip(xs, values):
            ax.text(x, 0.02 if v is None else v + 0.01, "n/a" if v is None else f"{v:.3f}", ha="center",
                    fontsize=7, rotation=90 if len(rows) > 2 else 0)
    counts = [rows[0][1]["in_view_by_band"].get(b, 0) for b in bands[:-1]] + [rows[0][1]["near_in_view"]]
    ax.set_xticks(np.arange(len(bands)), [f"{b}\n({n} cable-frames)" for b, n in zip(bands, counts)], fontsize=8)
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("cable recall (cable, frame) pairs")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8, loc="lower left")
    fig.tight_layout()
    save_figure(fig, path, dpi=110, force=force)
    plt.close(fig)
    return path


def plot_persistence(rows: Sequence[Tuple[str, Dict[str, Any]]], path: str, title: str,
                     force: bool = False) -> Optional[str]:
    """Phantom events per duration bin (frames), one bar per (label, obstacle scores); log count axis."""
    plt = _pyplot()
    if plt is None:
        return None
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    bins = list(duration_histogram([]))
    width = 0.8 / len(rows)
    for k, (label, o) in enumerate(rows):
        hist = o["phantom_duration_histogram"]
        xs = np.arange(len(bins)) + (k - (len(rows) - 1) / 2) * width
        ax.bar(xs, [hist[b] for b in bins], width,
               label=f"{label}: {o['phantom_events']} events, {o['phantom_obstacles_per_frame']:.2f} phantom "
                     f"obstacles/frame")
        for x, b in zip(xs, bins):
            if hist[b]:
                ax.text(x, hist[b] * 1.05, str(hist[b]), ha="center", fontsize=7)
    if any(o["phantom_events"] for _, o in rows):  # a log axis needs something to show
        ax.set_yscale("log")
    ax.set_xticks(np.arange(len(bins)), bins)
    ax.set_xlabel("phantom event duration (consecutive frames)")
    ax.set_ylabel("phantom events")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=110, force=force)
    plt.close(fig)
    return path


def pick_frames(logs: Dict[str, List[Tuple[int, int, int, int]]], count: int = 4) -> List[Tuple[int, int]]:
    """(sequence, frame) pairs worth looking at: where SW on misses the most cables within near_m, where SW off
    misses most, and where SW off has the most phantom obstacles; distinct sequences first."""
    picked: List[Tuple[int, int]] = []
    for mode, k in (("on", 2), ("off", 2), ("phantoms", count)):
        log = logs.get("off" if mode == "phantoms" else mode, [])
        key = (lambda r: (r[3], r[2])) if mode == "phantoms" else (lambda r: (r[2], r[3]))
        ranked = sorted((r for r in log if (r[3] if mode == "phantoms" else r[2]) > 0), key=key, reverse=True)
        seen = {s for s, _ in picked}
        ranked = [r for r in ranked if r[0] not in seen] + [r for r in ranked if r[0] in seen]
        for r in ranked[:k]:
            if (r[0], r[1]) not in picked and len(picked) < count:
                picked.append((r[0], r[1]))
    return picked[:count]


def _frame_image(sequence, index: int) -> Optional[np.ndarray]:
    from ascsw.data.io import read_rgb

    seq = getattr(sequence, "sequence", sequence)
    pairs = getattr(seq, "pairs", None)
    return read_rgb(pairs[index][0]) if pairs else None


def _to_pixels(points: np.ndarray, truth, index: int) -> np.ndarray:
    g = truth.geometry
    ext = g.extrinsic(index)
    p = np.asarray(points, np.float64)
    if ext is not None and len(p):
        p = (p - ext[:3, 3]) @ ext[:3, :3]  # base -> optical: the inverse rotation, applied on the right
    z = np.where(p[:, 2] > 1e-6, p[:, 2], np.nan) if len(p) else np.zeros(0)
    return np.stack([g.fx * p[:, 0] / z + g.cx, g.fy * p[:, 1] / z + g.cy], 1) if len(p) else np.zeros((0, 2))


def overlay(rgb: np.ndarray, cables: Dict[int, np.ndarray], match, kept: np.ndarray, phantom_px: np.ndarray) -> np.ndarray:
    """The frame dimmed; detections faint yellow; each cable green where detected, red where missed while in
    view, grey where not in view (beyond the bands or too little of it); phantom points as magenta dots."""
    import cv2

    img = (rgb.astype(np.float32) * 0.55).astype(np.uint8)
    img[kept] = (0.5 * img[kept] + 0.5 * np.array([255, 230, 60])).astype(np.uint8)
    for cable, m in cables.items():
        colour = (40, 220, 60) if cable in match.any_detected else ((255, 40, 40) if cable in match.any_in_view
                                                                    else (150, 150, 150))
        img[m] = colour
    for u, v in phantom_px:
        if np.isfinite(u) and np.isfinite(v):
            cv2.circle(img, (int(round(u)), int(round(v))), 2, (255, 0, 255), -1)
    return img


def plot_frames(examples: List[Dict[str, Any]], path: str, title: str, force: bool = False) -> Optional[str]:
    plt = _pyplot()
    if plt is None:
        return None
    fig, axes = plt.subplots(len(examples), 2, figsize=(9, 3.4 * len(examples)), squeeze=False)
    for row, ex in zip(axes, examples):
        for ax, (label, img, caption) in zip(row, ex["panels"]):
            ax.imshow(img)
            ax.set_title(f"{ex['name']} frame {ex['frame']}, {label}\n{caption}", fontsize=8)
            ax.axis("off")
    fig.suptitle(title + "\ngreen: cable detected; red: cable in view, missed; grey: cable not in view (beyond 5 m); "
                 "yellow: detections; magenta: phantom obstacle points", fontsize=8)
    fig.tight_layout()
    save_figure(fig, path, dpi=100, force=force)
    plt.close(fig)
    return path


def eval_pictures(stem: Path, name: str, off: Dict[str, Any], on: Dict[str, Any], masks, truths, sequences,
                  sw_cfg: Dict[str, Any], settings: ObstacleSettings,
                  logs: Optional[Dict[str, list]] = None, force: bool = False) -> List[str]:
    """The three pictures for one model's rows with and without SW; returns their paths (or why not)."""
    from ascsw.evaluation.ground_truth import instance_masks
    from ascsw.evaluation.obstacle_scoring import count_with_obstacles

    stem.parent.mkdir(parents=True, exist_ok=True)
    pairs = [("SW off", off["obstacles"]), ("SW on", on["obstacles"])]
    out = [plot_recall_by_band(pairs, picture_path(stem, name, "recall_by_band"),
                               f"{name}: cable recall by distance band (tolerance {settings.tolerance_m:g} m)",
                               settings.near_label, force=force),
           plot_persistence(pairs, picture_path(stem, name, "phantom_persistence"),
                            f"{name}: how long phantom obstacles last", force=force)]
    if out[0] is None:
        return [NO_MATPLOTLIB]
    if logs is None:
        logs = {}
        for mode, cfg in (("off", None), ("on", sw_cfg)):
            logs[mode] = []
            count_with_obstacles(masks, truths, cfg, settings, log=logs[mode])
    chosen = pick_frames(logs)
    if not chosen:
        return [p for p in out if p]
    captures = {}
    for mode, cfg in (("off", None), ("on", sw_cfg)):
        wanted = sorted({s for s, _ in chosen})
        cap = {(wanted.index(s), i): None for s, i in chosen}
        count_with_obstacles([masks[s] for s in wanted], [truths[s] for s in wanted], cfg, settings, capture=cap)
        captures[mode] = {(wanted[s], i): v for (s, i), v in cap.items()}
    examples = []
    for s, i in chosen:
        rgb = _frame_image(sequences[s], i)
        if rgb is None:
            continue
        seq = getattr(sequences[s], "sequence", sequences[s])
        from ascsw.data.io import read_mask

        label = read_mask(seq.pairs[i][1])
        cables, _ = instance_masks(seq.instances(i) if hasattr(seq, "instances") else None, label)
        panels = []
        for mode, text in (("off", "SW off"), ("on", "SW on")):
            c = captures[mode][(s, i)]
            m = c["match"]
            near = settings.near_label
            missed = len(m.in_view[near]) - len(m.detected[near])
            panels.append((text, overlay(rgb, cables, m, c["kept"], _to_pixels(m.phantoms, truths[s], i)),
                           f"{missed} cable(s) missed within {settings.near_m:g} m, {len(m.phantoms)} phantom points"))
        examples.append({"name": Path(str(getattr(seq, "root", s))).name, "frame": i, "panels": panels})
    if examples:
        out.append(plot_frames(examples, picture_path(stem, name, "frames"),
                               f"{name}: frames with missed cables and phantoms", force=force))
    return [p for p in out if p]
