"""What a model variant needs besides its weights: input size, normalisation, classes, output meaning.

Plain data (no torch), shared by checkpoints, export metadata and the runtime, so that a model carries the
preprocessing it was trained with instead of every consumer guessing it.
"""
from __future__ import annotations

import dataclasses
from typing import Any, Dict, Optional, Tuple

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


@dataclasses.dataclass
class ModelConfig:
    architecture: str
    options: Dict[str, Any] = dataclasses.field(default_factory=dict)
    input_size: Tuple[int, int] = (224, 224)  # (height, width) the network was trained at
    mean: Tuple[float, float, float] = IMAGENET_MEAN  # on [0, 1] pixel values, in colour_order
    std: Tuple[float, float, float] = IMAGENET_STD
    colour_order: str = "rgb"
    resize: str = "stretch"  # the whole frame is resized to input_size (bilinear), aspect ratio not kept
    classes: Tuple[str, ...] = ("background", "cable")
    output: str = "logits"  # 2 channels: softmax logits; 1 channel: sigmoid logit
    cable_channel: int = 1
    threshold: float = 0.5  # on the cable probability
    # recommended SW filter parameters (kernel, window, tolerance), tuned on validation sequences; None: the paper's
    sw: Optional[Dict[str, Any]] = None

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        for key in ("input_size", "mean", "std", "classes"):
            d[key] = list(d[key])
        return d

    @classmethod
    def from_dict(cls, d: Dict[str, Any], where: str = "model config") -> "ModelConfig":
        """Checked like a bundle's metadata (ascsw.runtime.contract): a checkpoint with std 0 or a cable channel
        beyond its classes is refused here, not discovered as an all-background mask on the robot."""
        from ascsw.errors import AscswError
        from ascsw.runtime.contract import SWSettings, check_preprocessing

        if not isinstance(d, dict) or not isinstance(d.get("architecture"), str):
            raise AscswError(f"{where}: needs an object with `architecture` (a registered model name)")
        defaults = cls(architecture=d["architecture"]).to_dict()
        merged = {**defaults, **d}
        checked = check_preprocessing(merged, where)
        if merged.get("sw") is not None:
            merged["sw"] = SWSettings.from_dict(merged["sw"], f"{where}.sw").to_dict()
        if not isinstance(merged.get("options", {}), dict):
            raise AscswError(f"{where}: `options` must be an object")
        known = {f.name for f in dataclasses.fields(cls)}
        kw = {k: v for k, v in merged.items() if k in known}
        kw.update(checked)
        return cls(**kw)
