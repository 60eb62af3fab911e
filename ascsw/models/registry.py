"""Model registry: small named constructors over one configurable class (timm-style)."""
from __future__ import annotations

from typing import Any, Dict, List, Optional, Tuple

from ascsw.errors import AscswError

# name -> (default options, description)
_REGISTRY: Dict[str, Tuple[Dict[str, Any], str]] = {}


def register(name: str, description: str, **defaults: Any) -> None:
    _REGISTRY[name] = (defaults, description)


def list_models() -> List[str]:
    return sorted(_REGISTRY)


def describe(name: str) -> str:
    return _REGISTRY[name][1]


def default_options(name: str) -> Dict[str, Any]:
    if name not in _REGISTRY:
        raise AscswError(f"unknown model {name!r}; available: {', '.join(list_models())}")
    return dict(_REGISTRY[name][0])


def create_model(name: str, backbone_weights: Optional[str] = None, **options: Any):
    """Build a registered model (random init) in eval mode; its ``config`` says how to feed it.

    ``backbone_weights`` names a file holding a torchvision ``mobilenet_v2`` state_dict; nothing is ever
    downloaded. The load report is kept on ``model.backbone_load_report``.
    """
    from ascsw.models.config import ModelConfig
    from ascsw.models.deeplab import SegmentationModel

    opts = default_options(name)
    opts.update(options)
    try:
        model = SegmentationModel(**opts)
    except (TypeError, ValueError) as exc:
        raise AscswError(f"cannot build {name!r} with options {options}: {exc}") from None
    classes = ("background", "cable") if opts.get("num_classes", 2) == 2 else ("cable",)
    model.config = ModelConfig(architecture=name, options=opts, classes=classes,
                               cable_channel=1 if len(classes) == 2 else 0)
    if backbone_weights is not None:
        from ascsw.models.pretrained import load_backbone_weights

        model.backbone_load_report = load_backbone_weights(model.backbone, backbone_weights)
    return model.eval()


register("deeplabv3plus_mobilenetv2", "DeepLabV3+ (ASPP) on MobileNetV2, the paper's baseline", head="aspp", ca=False)
register("ascnet", "ASCNet: ASCSPP (atrous strip convs) + channel attention on MobileNetV2", head="ascspp", ca=True)
register("ascnet_noca", "ASCNet without channel attention (Table IV)", head="ascspp", ca=False)
register("ascnet_aspp", "ASCNet with its head swapped for ASPP, CA kept (Table IV)", head="aspp", ca=True)
register("ascnet_dapp", "ASCNet with its head swapped for DDRNet's DAPPM, CA kept (Table IV)", head="dappm", ca=True)
register("ascnet_spaspp", "ASCNet with its head swapped for DSNet's SPASPP, CA kept (Table IV)", head="spaspp", ca=True)
