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


def make_lively_model():
    """The tiny model with its cable bias set so that about a fifth of a synthetic floor frame is cable: masks
    with structure, so that comparing two runs' masks compares something (the plain tiny model's are empty)."""
    import numpy as np
    import torch

    from ascsw.data.oblique import render_sequence

    model = make_tiny_model()
    frame = next(iter(render_sequence(7, 0, frames=1, width=320, height=240, supersample=1))).rgb
    h, w = model.config.input_size
    x = torch.from_numpy(np.ascontiguousarray(
        (np.asarray(__import__("cv2").resize(frame, (w, h)), np.float32) / 255 - np.array(model.config.mean, np.float32))
        / np.array(model.config.std, np.float32)).transpose(2, 0, 1)[None].copy())
    with torch.no_grad():
        logits = model(x)[0]
        score = (logits[1] - logits[0]).flatten()
        model.decoder.classifier.bias.data[1] -= float(torch.quantile(score, 0.8))
    return model


def _lively(tmp_path_factory, precisions):
    torch_or_skip()
    pytest.importorskip("onnx")
    from ascsw import checkpoint
    from ascsw.export.build import build
    from ascsw.export.options import ExportOptions

    root = tmp_path_factory.mktemp("lively")
    checkpoint.save(make_lively_model(), root / "lively.safetensors")
    build(ExportOptions(checkpoint=str(root / "lively.safetensors"), out=str(root / "bundle"), formats=["onnx"],
                        precisions=precisions, calib_frames=8, quiet=True, command="pytest fixture"))
    return root / "bundle"


@pytest.fixture(scope="session")
def lively_bundle(tmp_path_factory):
    """A bundle of the lively tiny model, fp32 ONNX only, so that every backend and CPU gives it the same masks.
    Its int8 artifact does not: its threshold lies where most of its scores crowd, and on x86 without VNNI (see
    int8_is_exact_here) onnxruntime's int8 gave it empty masks and OpenVINO's 89% cable, against 19% in the QDQ
    reference (onnxruntime with graph optimisations off)."""
    return _lively(tmp_path_factory, ["fp32"])


@pytest.fixture(scope="session")
def lively_int8_bundle(tmp_path_factory):
    """The lively tiny model with its int8 artifact too (fp32 + int8 ONNX); for tests of int8 itself."""
    return _lively(tmp_path_factory, ["fp32", "int8"])


def int8_is_exact_here() -> bool:
    """Whether this CPU's int8 kernels accumulate u8 x s8 products without saturating: x86 with VNNI or AMX, or not
    x86. onnxruntime's quantization guide: on AVX2 and AVX512 without VNNI, U8S8 uses VPMADDUBSW, whose 16-bit sums
    may saturate ("no such issue ... x64 with VNNI and ARM"); OpenVINO's int8 is off there too (lively_bundle)."""
    import platform
    from pathlib import Path

    if platform.machine().lower() not in ("x86_64", "amd64", "i686", "i386"):
        return True
    try:
        info = Path("/proc/cpuinfo").read_text()
    except OSError:
        return True  # not Linux: nothing to tell by
    flags = set(next((line.split(":", 1)[1].split() for line in info.splitlines() if line.startswith("flags")), []))
    return bool(flags & {"avx512_vnni", "avx_vnni", "amx_int8"})


def ros_python() -> str:
    """The Python with rospy (.venv-ros, or $ASCSW_ROS_PYTHON) for the live ROS 1 tests: skipped where ROS 1 is not
    installed, a failure instead where ASCSW_REQUIRE_ROS=1 (CI)."""
    from pathlib import Path

    from ascsw.testbeds.ros1 import ros1_available

    path = os.environ.get("ASCSW_ROS_PYTHON") or str(Path(__file__).resolve().parents[1] / ".venv-ros" / "bin" / "python")
    problem = ros1_available() or (None if Path(path).exists() else f"{path} is missing (bash scripts/ros_env.sh)")
    if problem:
        if os.environ.get("ASCSW_REQUIRE_ROS") == "1":
            pytest.fail(f"ROS 1 is required here (ASCSW_REQUIRE_ROS=1): {problem}")
        pytest.skip(problem)
    return path


def mounted_tmpfs(path, options: str):
    """A tmpfs mounted at ``path`` (a fresh folder) with mount ``options`` (``size=64k``: a real ENOSPC; ``ro``: a
    read-only file system), unmounted afterwards, also on failure; skipped where this process may not mount one
    (root with CAP_SYS_ADMIN). A context manager."""
    import contextlib
    import shutil
    import subprocess

    @contextlib.contextmanager
    def mounted():
        path.mkdir()
        if os.geteuid() != 0 or shutil.which("mount") is None:
            pytest.skip("mounting a tmpfs needs root")
        made = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)], capture_output=True)
        if made.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {made.stderr.decode().strip()}")
        try:
            yield path
        finally:
            subprocess.run(["umount", "-l", str(path)], capture_output=True)

    return mounted()
