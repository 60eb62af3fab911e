import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.runtime import Pipeline, Segmenter
from ascsw.runtime.preprocess import Preprocessor, score_threshold
from ascsw.runtime.segmenter import choose_providers


def test_preprocessing_matches_the_export_reference(tiny_bundle):
    pytest.importorskip("torch")  # the reference is torch's own bilinear resize
    from ascsw.export.reference import reference_preprocess
    from ascsw.models import ModelConfig

    seg = Segmenter(tiny_bundle, precision="fp32")
    cfg = ModelConfig.from_dict({"architecture": "ascnet", **{k: getattr(seg.metadata, k) for k in
                                                               ("input_size", "mean", "std", "colour_order")}})
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    ours, ref = seg.preprocess(rgb), reference_preprocess(rgb, cfg)
    # OpenCV resizes uint8 with rounding to uint8; torch resizes floats: at most about one grey level apart
    assert np.abs(ours - ref).max() < 1.1 / 255 / min(cfg.std)
    assert np.abs(ours - ref).mean() < 0.35 / 255 / min(cfg.std)  # uniform rounding: 0.25 grey levels
    same = rgb[:224, :224].copy()  # no resize: identical up to float rounding
    np.testing.assert_allclose(seg.preprocess(same), reference_preprocess(same, cfg), atol=1e-5)


def test_bgr_metadata_swaps_channels():
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[..., 0] = 255
    x = Preprocessor((4, 4), (0, 0, 0), (1, 1, 1), colour_order="bgr")(rgb)
    assert x[0, 2].max() == 1.0 and x[0, 0].max() == 0.0


def test_segment_returns_mask_at_camera_resolution_and_names_providers(tiny_bundle):
    seg = Segmenter(tiny_bundle, threads=1, backend="onnxruntime")
    assert seg.precision == "int8" and seg.providers == ["CPUExecutionProvider"] and seg.inference_precision == "int8"
    assert "model.int8.onnx" in seg.describe()
    rgb = np.random.default_rng(1).integers(0, 256, (240, 320, 3), dtype=np.uint8)
    mask = seg.segment(rgb)
    assert mask.shape == (240, 320) and mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
    assert score_threshold(0.5) == 0.0


def test_provider_choice_prefers_tensorrt_then_cuda_then_cpu():
    avail = ["CPUExecutionProvider", "CUDAExecutionProvider", "TensorrtExecutionProvider"]
    assert choose_providers(avail) == ["TensorrtExecutionProvider", "CUDAExecutionProvider", "CPUExecutionProvider"]
    assert choose_providers(["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    with pytest.raises(AscswError, match="available: CPUExecutionProvider"):
        choose_providers(["CPUExecutionProvider"], ["OpenVINOExecutionProvider"])


def test_tampered_or_incomplete_bundle_is_refused(tiny_bundle, tmp_path):
    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    data = bytearray((b / "model.int8.onnx").read_bytes())
    data[-100] ^= 0xFF
    (b / "model.int8.onnx").write_bytes(bytes(data))
    with pytest.raises(AscswError, match="does not match its sha256"):
        Segmenter(b, precision="int8")
    (b / "model.onnx").unlink()
    with pytest.raises(AscswError, match="incomplete bundle, model.onnx is missing"):
        Segmenter(b, precision="fp32")
    (b / "manifest.json").unlink()
    with pytest.raises(AscswError, match="no manifest.json"):
        Segmenter(b)


def test_pipeline_reports_every_stage(lively_bundle):
    from ascsw.data.oblique import render_sequence
    from ascsw.runtime import DepthProjector, SlidingWindowFilter

    f = next(iter(render_sequence(44, 0, frames=1, width=320, height=240, supersample=1)))
    proj = DepthProjector(200, 200, 160, 120, voxel_size=0)
    pipe = Pipeline.from_bundle(lively_bundle, projector=proj, backend="onnxruntime", threads=1,
                                sw={"kernel": (2, 1)})  # an eroding kernel: SW's output differs from its input
    r = pipe.process(f.rgb, f.depth, stamp=3.0)
    assert set(r.timings) == {"preprocess", "inference", "resize_back", "sw", "projection", "total"}
    assert all(v >= 0 for v in r.timings.values())
    parts = sum(v for k, v in r.timings.items() if k != "total")
    assert parts <= r.timings["total"] * 1.001 + 0.05  # the stages are inside the total, not beside it
    # each stage's output is what that stage alone gives
    seg = Segmenter(lively_bundle, backend="onnxruntime", threads=1)
    raw = seg.segment(f.rgb)
    assert 0.01 < (raw > 0).mean() < 0.99
    np.testing.assert_array_equal(r.mask, raw)
    filtered = SlidingWindowFilter(**pipe.sw.settings().filter_options()).update(raw)
    assert filtered.sum() < raw.sum()
    np.testing.assert_array_equal(r.filtered_mask, filtered)
    np.testing.assert_array_equal(r.points, proj.project(r.filtered_mask, f.depth))
    assert r.points.dtype == np.float32 and len(r.points) > 0 and r.stamp == 3.0
    assert pipe.process(f.rgb).points is None
    pipe.reset()


BLOCK_TORCH = textwrap.dedent("""
    import importlib, pkgutil, sys
    class Block:
        def find_spec(self, name, path=None, target=None):
            if name == "torch" or name.startswith("torch."):
                raise ImportError("torch is blocked")
    sys.meta_path.insert(0, Block())
    import numpy as np
    import ascsw.runtime as rt
    for m in pkgutil.walk_packages(rt.__path__, "ascsw.runtime."):
        importlib.import_module(m.name)
    import ascsw.profiles, ascsw.cli.bench, ascsw.cli.run, ascsw.cli.eval, ascsw.evaluation, ascsw.export.verify
    pipe = rt.Pipeline.from_bundle(sys.argv[1], camera_info={"k": [380, 0, 320, 0, 380, 240, 0, 0, 1]})
    r = pipe.process(np.zeros((480, 640, 3), np.uint8), np.full((480, 640), 1000, np.uint16))
    assert "torch" not in sys.modules
    print("ok", r.filtered_mask.shape, r.points.shape[1])
""")


def test_runtime_imports_and_runs_with_torch_blocked(tiny_bundle):
    out = subprocess.run([sys.executable, "-c", BLOCK_TORCH, str(tiny_bundle)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.startswith("ok (480, 640) 3")


@pytest.mark.parametrize("threshold", [0.5, 0.3, 0.9])
@pytest.mark.parametrize("channels", [1, 2, 3])
def test_the_one_pass_mask_is_the_thresholded_score_exactly(threshold, channels):
    """mask_from_logits (frames at the network's size) against cable_score + mask_from_score, including exact
    ties between the two logits and values at the threshold."""
    from ascsw.runtime.preprocess import cable_score, mask_from_logits, mask_from_score, score_threshold

    rng = np.random.default_rng(channels)
    logits = rng.normal(0, 2, (1, channels, 40, 60)).astype(np.float32)
    if channels == 2:
        logits[0, 1, :5] = logits[0, 0, :5]  # ties
        logits[0, 1, 5:10] = np.nextafter(logits[0, 0, 5:10], np.float32(np.inf))  # one ulp above
    t = score_threshold(threshold)
    for cable in range(min(channels, 2)):
        want = mask_from_score(cable_score(logits, cable), (40, 60), t)
        np.testing.assert_array_equal(mask_from_logits(logits, cable, t), want)
