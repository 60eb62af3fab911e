"""A lighter stand-in for a bundle's network, for measuring what the pipeline adds around a network in milliseconds.

On a CPU where the bundle's network is slow (the default ASCNet's int8 takes ~250 ms at 480x640 on an x86 without
VNNI or AMX, against ~23 ms on the Sapphire Rapids CPU the 1.10x target was set on), the few milliseconds of
preprocessing, SW and projection vanish in the shared machine's noise, and any pipeline looks like 1.0x of the
bare call. The stand-in keeps everything the stages around the network see and changes only the network's cost:

* the same architecture and head at the bundle's input size, mean, std, colour order and recommended SW, exported
  through ascsw-export like any bundle (ONNX, fp32 and int8 by default), so the runtime folds the same pre- and
  post-processing into it and the frames, masks and depth are full-size;
* a width multiplier of 0.25 and a 32-channel head: ~4 GMACs where the default has ~19 (the decoder's 256-channel
  fuse convolution at a quarter of the input's resolution is most of what remains);
* random weights with non-trivial BatchNorm statistics, and the cable class's bias set so that its fp32 masks
  cover ``cover`` of the first frame; its masks are blobs where a trained model's are cables, and more of them make
  SW and the projector cost more, so a figure measured with more cover than the real model's errs high.

Its accuracy means nothing; only its timings do. Used by ``bench_overhead --lighter-network``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

WIDTH = 0.25
HEAD_CHANNELS = 32


def lighter_bundle(reference: Path, out: Path, cover: float, frame: np.ndarray,
                   precisions: Sequence[str] = ("fp32", "int8"), quiet: bool = True) -> Path:
    """Export the stand-in for ``reference``'s network into ``out`` (a new folder; ONNX in ``precisions``) and return
    its bundle. ``frame``: an RGB uint8 camera frame its cable bias is set on, so that its fp32 mask covers ``cover``
    of it."""
    import cv2
    import torch

    from ascsw import checkpoint
    from ascsw.export.build import build
    from ascsw.export.options import ExportOptions
    from ascsw.models import create_model
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.preprocess import score_threshold

    meta = Bundle(reference).manifest.metadata
    torch.manual_seed(0)
    options = {k: v for k, v in meta.options.items() if k not in ("width_mult", "head_channels")}
    model = create_model(meta.architecture, width_mult=WIDTH, head_channels=HEAD_CHANNELS, **options)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):  # as trained BatchNorm would: not the identity export folds away
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    h, w = meta.input_size
    rgb = cv2.resize(frame, (w, h), interpolation=cv2.INTER_LINEAR)
    if meta.colour_order == "bgr":
        rgb = rgb[..., ::-1]
    x = (rgb.astype(np.float32) / 255 - np.asarray(meta.mean, np.float32)) / np.asarray(meta.std, np.float32)
    with torch.no_grad():
        logits = model(torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)[None])))[0]
        c = meta.cable_channel
        score = (logits[c] - logits[1 - c] if len(logits) == 2 else logits[c]).flatten()
        # the mask is score > score_threshold(threshold), and the cable logit's bias shifts the score one for one
        shift = float(torch.quantile(score[::7], 1 - cover)) - score_threshold(meta.threshold)
        model.decoder.classifier.bias.data[c] -= shift
    out.mkdir(parents=True, exist_ok=False)
    ckpt = out / "lighter.safetensors"
    sw = meta.sw.to_dict() if meta.sw is not None else None
    checkpoint.save(model, ckpt, input_size=list(meta.input_size), mean=list(meta.mean), std=list(meta.std),
                    colour_order=meta.colour_order, threshold=meta.threshold, sw=sw,
                    provenance={"data": "none: random weights, a timing stand-in", "seed": 0, "steps": 0})
    bundle = out / "bundle"
    build(ExportOptions(checkpoint=str(ckpt), out=str(bundle), formats=["onnx"], precisions=list(precisions),
                        calib_frames=8, quiet=quiet, command="benchmarks.lighter_network"))
    return bundle
