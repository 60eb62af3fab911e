"""What turns a frame into a raw cable mask for evaluation: an exported bundle through the runtime, or a PyTorch
checkpoint with its reference preprocessing; and the raw masks of whole sequences, bit-packed."""
from __future__ import annotations

from typing import List, Optional, Tuple

import numpy as np

from ascsw.errors import AscswError


class BundlePredictor:
    """An exported ONNX artifact through the torch-free runtime."""

    def __init__(self, bundle: str, precision: str = "auto", threads: Optional[int] = None, backend: str = "auto",
                 expect_sha256: Optional[str] = None):
        from ascsw.runtime.pipeline import Pipeline

        # SW runs here per setting over the stored raw masks (the sweep re-runs it hundreds of times), so the
        # pipeline is built without it
        self.seg = Pipeline.from_bundle(bundle, precision=precision, threads=threads, backend=backend, sw=False,
                                        expect_sha256=expect_sha256).segmenter
        meta = self.seg.metadata
        self.sw = meta.sw
        self.name = meta.architecture
        self.label = f"{self.name} ({self.seg.model_file}, {self.seg.precision}, {self.seg.backend})"
        self.training_view = "manipulator (synthetic top-down)" if meta.source_checkpoint.get("name") in (
            "ascnet", "deeplabv3plus_mobilenetv2") else "unknown"

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return self.seg.segment(rgb) > 0


class CheckpointPredictor:
    """A PyTorch checkpoint with its own (reference) preprocessing; needs torch."""

    def __init__(self, path: str):
        from ascsw import checkpoint

        from ascsw.runtime.contract import SWSettings

        self.model = checkpoint.load(path)
        self.name = self.model.config.architecture
        sw = self.model.config.sw
        self.sw = None if sw is None else SWSettings.from_dict(sw, f"{path}: sw")
        self.label = f"{self.name} (PyTorch, {path})"
        prov = self.model.metadata.get("provenance", {})
        view = prov.get("data_info", {}).get("view")
        self.training_view = f"{view} ({prov.get('data_info', {}).get('kind', '')})" if view else "unknown"

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        import torch

        from ascsw.export.reference import reference_preprocess
        from ascsw.runtime.preprocess import Preprocessor, cable_score, score_threshold

        with torch.no_grad():
            logits = self.model(torch.from_numpy(reference_preprocess(rgb, self.model.config))).numpy()
        cfg = self.model.config
        post = Preprocessor(cfg.input_size, cfg.mean, cfg.std, cfg.colour_order, cfg.resize)
        return post.mask(cable_score(logits, cfg.cable_channel), rgb.shape[:2], score_threshold(cfg.threshold)) > 0


def raw_masks(predictor, sequences, progress=None) -> List[List[Tuple[np.ndarray, np.ndarray, tuple]]]:
    """Per sequence, per frame: (packed raw mask, packed ground truth or None when unlabelled, shape)."""
    out = []
    for seq in sequences:
        frames = []
        for i, (rgb, gt, _) in enumerate(seq.frames()):
            pred = predictor(rgb)
            if gt is not None and gt.shape != pred.shape:
                # packed masks carry one shape: a label of another size would be scored against the wrong pixels
                raise AscswError(f"{seq.root}: the label of frame {i} is {gt.shape[1]}x{gt.shape[0]}, its image "
                                 f"{pred.shape[1]}x{pred.shape[0]}; labels must match their images pixel for pixel")
            frames.append((np.packbits(pred), None if gt is None else np.packbits(gt), pred.shape))
            if progress:
                progress(1)
        out.append(frames)
    return out

