"""Shared fixtures: tiny generated models and data, so the suite stays fast on 2 cores."""
from __future__ import annotations

import os

import pytest

os.environ.setdefault("OMP_NUM_THREADS", "2")

TINY = dict(width_mult=0.25, head_channels=32)


def torch_or_skip():
    return pytest.importorskip("torch", reason="needs the [export] extra (torch)")


@pytest.fixture
def tiny_model():
    torch_or_skip()
    return make_tiny_model(sharpen=False)


@pytest.fixture
def tiny_checkpoint(tmp_path, tiny_model):
    from ascsw import checkpoint

    path = tmp_path / "tiny.safetensors"
    checkpoint.save(tiny_model, path, provenance={"data": "none", "seed": 0, "steps": 0})
    return path


def make_tiny_model(sharpen: bool = True):
    """A width-0.25 ASCNet with non-trivial BatchNorm statistics, so folding and parity see real numbers."""
    import torch

    from ascsw.models import create_model

    torch.manual_seed(0)
    model = create_model("ascnet", **TINY)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
            m.weight.data.uniform_(0.5, 1.5)
            m.bias.data.uniform_(-0.2, 0.2)
    if sharpen:  # larger logits, so thresholding is not decided by rounding noise
        model.decoder.classifier.weight.data *= 20
    return model.eval()


@pytest.fixture(scope="session")
def session_checkpoint(tmp_path_factory):
    torch_or_skip()
    from ascsw import checkpoint

    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    checkpoint.save(make_tiny_model(), path)
    return path


@pytest.fixture(scope="session")
def tiny_bundle(tmp_path_factory, session_checkpoint):
    """A host bundle of the tiny model: ONNX fp32 + int8, TorchScript, torch.export."""
    pytest.importorskip("onnx")
    from ascsw.export.build import build
    from ascsw.export.options import ExportOptions

    out = tmp_path_factory.mktemp("bundles") / "host"
    build(ExportOptions(checkpoint=str(session_checkpoint), out=str(out), calib_frames=8, quiet=True,
                        command="pytest fixture"))
    return out
