"""Adam training with augmentation, validation IoU, progress bar, resumable state, provenance.

Sized for 2 CPU cores: the loop keeps one batch in flight, validates on a small held-out split, and writes a
resumable state (model, optimizer, step, RNG) every ``save_every`` steps with torch.save of plain tensors,
which ``torch.load(weights_only=True)`` reads back without unpickling code.
"""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path
from typing import Dict, List, Optional

import numpy as np
import torch
import torch.nn.functional as F

from ascsw.data.io import find_pairs, read_mask, read_rgb
from ascsw.errors import AscswError
from ascsw.runtime.documents import load_json, read_json
from ascsw.training.augment import augment


@dataclasses.dataclass
class TrainOptions:
    model: str = "ascnet"
    data: str = ""
    out: str = "checkpoint.safetensors"
    steps: int = 2000
    batch: int = 8
    lr: float = 1e-3
    size: tuple = (224, 224)
    seed: int = 0
    val_fraction: float = 0.05
    val_every: int = 200
    save_every: int = 100
    threads: int = 2
    state: str = ""  # resumable state file; defaults to OUT + ".state.pt"
    backbone_weights: Optional[str] = None
    init: Optional[str] = None  # start from this checkpoint's weights (fine-tuning)
    half: bool = False
    zoom_out: float = 1.0  # see augment(): up to this many times the image's side, for half the samples


def normalise(img: np.ndarray, mean, std) -> np.ndarray:
    return ((img - np.asarray(mean, np.float32)) / np.asarray(std, np.float32)).transpose(2, 0, 1)


def cable_loss(logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Cross-entropy plus soft Dice on the cable class: thin cables are a few % of pixels."""
    if logits.shape[1] == 1:
        prob = torch.sigmoid(logits[:, 0])
        ce = F.binary_cross_entropy_with_logits(logits[:, 0], target.float())
    else:
        prob = torch.softmax(logits, 1)[:, 1]
        ce = F.cross_entropy(logits, target.long())
    t = target.float()
    dice = 1 - (2 * (prob * t).sum() + 1) / (prob.sum() + t.sum() + 1)
    return ce + dice


def default_state_path(out: str) -> str:
    """Where a run's resumable state is kept unless TrainOptions.state says: beside its checkpoint."""
    return f"{out}.state.pt"


def load_state(path: Path) -> Dict:
    """A resumable state saved by :func:`save_state`, read without unpickling code (``weights_only``); a file that
    is empty, damaged or something else is one message naming it."""
    import pickle

    try:
        state = torch.load(str(path), map_location="cpu", weights_only=True)
    except OSError as exc:  # the file may be fine: say why it cannot be read, not to delete it
        raise AscswError(f"cannot read the training state {path}: {exc.strerror or exc}") from None
    except (EOFError, RuntimeError, ValueError, pickle.UnpicklingError) as exc:
        raise AscswError(f"{path}: not a training state ascsw can read ({type(exc).__name__}); delete it to start "
                         "afresh") from None
    if not isinstance(state, dict):
        raise AscswError(f"{path}: not a training state (a {type(state).__name__}); delete it to start afresh")
    return state


def save_state(path: Path, state: Dict) -> None:
    """The resumable state, written atomically (a kill mid-save leaves the previous one) and by Python, so that a
    full disk is an OSError (torch.save raises a RuntimeError about stream positions)."""
    import io

    from ascsw.fsutil import atomic_file

    buf = io.BytesIO()
    torch.save(state, buf)
    with atomic_file(path, force=True) as tmp:
        tmp.write_bytes(buf.getvalue())

def train(opts: TrainOptions, progress: bool = True) -> Dict[str, object]:
    from ascsw import checkpoint
    from ascsw.models import create_model
    from ascsw.progress import progress_bar

    torch.set_num_threads(opts.threads)
    torch.manual_seed(opts.seed)
    pairs = find_pairs(opts.data)
    if len(pairs) < 2:
        raise AscswError(f"{opts.data}: need at least 2 image/mask pairs to train and validate, found {len(pairs)}")
    n_val = max(1, int(len(pairs) * opts.val_fraction))
    val, train_pairs = pairs[:n_val], pairs[n_val:]
    model = create_model(opts.model, backbone_weights=opts.backbone_weights)
    init_info = None
    if opts.init:
        start = checkpoint.load(opts.init)
        if start.config.architecture != opts.model:
            raise AscswError(f"--init {opts.init} is a {start.config.architecture} checkpoint, not {opts.model}")
        model.load_state_dict(start.state_dict())
        init_info = {"checkpoint": str(opts.init), "provenance": start.metadata.get("provenance")}
    cfg = model.config
    optim = torch.optim.Adam(model.parameters(), lr=opts.lr)
    sched = torch.optim.lr_scheduler.OneCycleLR(optim, max_lr=opts.lr, total_steps=opts.steps, pct_start=0.05)
    state_path = Path(opts.state or default_state_path(opts.out))
    step, elapsed, history = 0, 0.0, []
    rng = np.random.default_rng(opts.seed)
    if state_path.is_file():
        state = load_state(state_path)
        if state.get("model_name") != opts.model or state.get("steps") != opts.steps:
            raise AscswError(f"{state_path} is the state of another run ({state.get('model_name')}, "
                             f"{state.get('steps')} steps); delete it to start afresh, or give that run's "
                             f"--model and --steps to resume it")
        try:
            model.load_state_dict(state["model"])
            optim.load_state_dict(state["optim"])
            sched.load_state_dict(state["sched"])
            step, elapsed = int(state["step"]), float(state["elapsed"])
            history = list(load_json(state["history"], f"{state_path}: its history", fix="delete it to start afresh"))
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:  # RuntimeError: tensors of another shape
            raise AscswError(f"{state_path}: not a usable training state ({type(exc).__name__}); delete it to "
                             "start afresh") from None
        rng = np.random.default_rng([opts.seed, step])
    dataset_meta = Path(opts.data) / "dataset.json"
    data_info = read_json(dataset_meta) if dataset_meta.is_file() else {}
    images = [read_rgb(p) for p, _ in train_pairs]
    masks = [read_mask(m) for _, m in train_pairs]
    val_iou = history[-1]["val_iou"] if history else float("nan")
    t_start = time.time() - elapsed
    saved = step or None  # the step the state file holds (a resumed run's, until the next save)
    try:
        with progress_bar(opts.steps, f"train {opts.model}", disable=not progress) as bar:
            bar.update(step)
            while step < opts.steps:
                model.train()
                idx = rng.integers(0, len(images), opts.batch)
                batch = [augment(rng, images[i], masks[i], opts.size, opts.zoom_out) for i in idx]
                x = torch.from_numpy(np.stack([normalise(b[0], cfg.mean, cfg.std) for b in batch]))
                y = torch.from_numpy(np.stack([b[1] for b in batch]))
                loss = cable_loss(model(x), y)
                loss_value = loss.item()
                optim.zero_grad(set_to_none=True)
                loss.backward()
                optim.step()
                sched.step()
                step += 1
                if step % opts.val_every == 0 or step == opts.steps:
                    val_iou = validate(model, val, cfg, opts.size)
                    history.append({"step": step, "loss": loss_value, "val_iou": val_iou})
                shown = "-" if math.isnan(val_iou) else f"{val_iou:.3f}"  # not "nan" before the first validation
                bar.set_postfix_str(f"loss {loss_value:.3f} val IoU {shown}")
                bar.update(1)
                if step % opts.save_every == 0 and step < opts.steps:
                    save_state(state_path, {"model_name": opts.model, "steps": opts.steps, "step": step,
                                            "elapsed": time.time() - t_start, "history": json.dumps(history),
                                            "model": model.state_dict(), "optim": optim.state_dict(),
                                            "sched": sched.state_dict()})
                    saved = step
        provenance = {
            "data": str(opts.data), "data_info": data_info, "seed": opts.seed, "steps": opts.steps,
            "batch": opts.batch, "lr": opts.lr, "optimizer": "Adam + one-cycle", "input_size": list(opts.size),
            "train_time_s": round(time.time() - t_start, 1), "threads": opts.threads, "torch": torch.__version__,
            "backbone_weights": opts.backbone_weights, "init": init_info, "zoom_out": opts.zoom_out, "history": history,
        }
        model.eval()
        checkpoint.save(model, opts.out, half=opts.half, input_size=tuple(opts.size), provenance=provenance,
                        metrics={"val_cable_iou": val_iou})
    except BaseException as stop:  # an interrupt or SIGTERM: say what is kept (ascsw.cli._common reports it)
        if saved is not None and state_path.is_file():
            stop.kept = (f"the state at step {saved} of {opts.steps} is kept in {state_path}: the same command "
                         "resumes from it (delete it to start afresh)")
        raise
    state_path.unlink(missing_ok=True)
    return provenance


@torch.no_grad()
def validate(model, pairs: List, cfg, size) -> float:
    import cv2

    model.eval()
    inter = union = 0
    for img_path, mask_path in pairs:
        img = cv2.resize(read_rgb(img_path), (size[1], size[0]), interpolation=cv2.INTER_LINEAR)
        gt = cv2.resize(read_mask(mask_path).astype(np.uint8), (size[1], size[0]), interpolation=cv2.INTER_NEAREST) > 0
        x = torch.from_numpy(normalise(img.astype(np.float32) / 255, cfg.mean, cfg.std))[None]
        logits = model(x)
        pred = (logits[0, 1] > logits[0, 0]).numpy() if logits.shape[1] == 2 else (logits[0, 0] > 0).numpy()
        inter += np.logical_and(pred, gt).sum()
        union += np.logical_or(pred, gt).sum()
    return float(inter / union) if union else 1.0
