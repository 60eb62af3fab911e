"""Initialise the encoder from a torchvision ``mobilenet_v2`` state_dict file (nothing is downloaded)."""
from __future__ import annotations

from ascsw.weights import LoadReport, apply_state_dict, read_state_dict

# torchvision's final 1x1 conv and classifier: not part of the segmentation encoder.
TORCHVISION_UNUSED = ("features.18.", "classifier.")


def load_backbone_weights(encoder, path: str) -> LoadReport:
    """Strict load of the 306 encoder keys; `features.18.*` and `classifier.*` are skipped and reported."""
    state, _ = read_state_dict(path)
    return apply_state_dict(encoder, state, strict=True, what=f"backbone weights {path}",
                            skip_prefixes=TORCHVISION_UNUSED)
