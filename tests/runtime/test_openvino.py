"""The OpenVINO backend: same bundle, parity-checked precision, the auto rule, and agreement with onnxruntime."""
import cv2
import numpy as np
import pytest

pytest.importorskip("openvino")
from ascsw.errors import AscswError  # noqa: E402
from ascsw.runtime import Pipeline, Segmenter  # noqa: E402
from ascsw.runtime.engines import choose_backend  # noqa: E402
from tests.conftest import int8_is_exact_here  # noqa: E402


def test_auto_rule():
    cpu = ["CPUExecutionProvider"]
    assert choose_backend("auto", None, cpu) == "openvino"
    assert choose_backend("auto", None, cpu + ["CUDAExecutionProvider"]) == "onnxruntime"
    assert choose_backend("auto", ["CPUExecutionProvider"], cpu) == "onnxruntime"  # providers asked for: onnxruntime
    assert choose_backend("onnxruntime", None, cpu) == "onnxruntime"
    with pytest.raises(AscswError, match="not one of auto, onnxruntime, openvino"):
        choose_backend("tensorflow", None, cpu)


@pytest.mark.parametrize("precision", ["fp32", "int8"])
def test_openvino_agrees_with_onnxruntime_on_the_same_artifact(request, precision):
    from ascsw.data.oblique import render_sequence
    from ascsw.runtime.agreement import iou

    if precision == "int8" and not int8_is_exact_here():
        pytest.skip("x86 without VNNI: onnxruntime's int8 kernels may saturate u8 x s8 sums (its quantization guide) "
                    "and OpenVINO's int8 is off there too; the lively model's crowded threshold turns that into "
                    "different masks (a real model's int8 is judged by the bundle's parity, on the CPU it runs on)")
    lively_bundle = request.getfixturevalue("lively_bundle" if precision == "fp32" else "lively_int8_bundle")
    ov = Segmenter(lively_bundle, precision=precision, backend="openvino", threads=2)
    ort = Segmenter(lively_bundle, precision=precision, backend="onnxruntime", threads=2)
    assert ov.backend == "openvino" and "OpenVINO CPU" in ov.describe()
    assert ov.inference_precision in (("f32", "bf16") if precision == "fp32" else ("int8",))
    reference = Segmenter(lively_bundle, precision="fp32", backend="onnxruntime", threads=2)
    for f in render_sequence(43, 0, frames=4, width=320, height=240, supersample=1):
        a, b = ov.segment(f.rgb) > 0, ort.segment(f.rgb) > 0
        # masks with cable and floor (two empty masks agree on every pixel and prove nothing)
        assert 0.01 < b.mean() < 0.99
        if precision == "fp32":
            assert np.mean(a == b) > 0.99 and iou(a, b) > 0.95
        else:
            # two int8 kernels round differently: pixels near the threshold may flip; pixels the fp32 network is
            # surest of (the farther half from the threshold) may not, and there are plenty of those on both sides
            margin = np.abs(cv2.resize(reference.score(f.rgb), (320, 240), interpolation=cv2.INTER_LINEAR)
                            - reference.threshold_score)
            sure = margin > np.median(margin)
            assert (sure & b).sum() > 500 and (sure & ~b).sum() > 500
            assert np.mean(a[sure] == b[sure]) > 0.99


def test_f32_is_bit_close_and_a_failed_precision_is_refused(tiny_bundle, tmp_path):
    import json
    import shutil

    from ascsw.fsutil import sha256_file

    ov = Segmenter(tiny_bundle, precision="fp32", backend="openvino", inference_precision="f32")
    ort = Segmenter(tiny_bundle, precision="fp32", backend="onnxruntime")
    x = ort.preprocess(np.random.default_rng(1).integers(0, 256, (224, 224, 3), dtype=np.uint8))
    assert ov.inference_precision == "f32" and np.abs(ov.infer(x) - ort.infer(x)).max() < 1e-2
    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    m = json.loads((b / "manifest.json").read_text())
    art = next(a for a in m["artifacts"] if a["file"] == "model.onnx")
    art["parity"]["backends"] = {"openvino": {"passed": True, "results": [
        {"inference_precision": "bf16", "passed": False}, {"inference_precision": "f32", "passed": True}]}}
    (b / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(AscswError, match="failed its parity check on OpenVINO in bf16"):
        Segmenter(b, precision="fp32", backend="openvino", inference_precision="bf16")
    auto = Segmenter(b, precision="fp32", backend="openvino")
    assert auto.inference_precision == "f32"  # auto falls back from the failed bf16
    assert sha256_file(b / "model.onnx") == sha256_file(tiny_bundle / "model.onnx")


def test_export_and_verify_record_openvino_parity(tiny_bundle, capsys):
    from ascsw.cli import export as export_cli
    from ascsw.runtime.bundle import Bundle

    for a in Bundle(tiny_bundle).artifacts:
        if a.format == "onnx":
            rows = [r.to_dict() for r in a.parity.other_backends["openvino"].results]
            assert rows and all(r["backend"] == "openvino" for r in rows)
            assert rows[0]["inference_precision"] in (("int8",) if a.precision == "int8" else ("f32", "bf16"))
    assert export_cli.main(["--verify", str(tiny_bundle)]) == 0
    out = capsys.readouterr().out
    assert "openvino/CPU (int8)" in out and ("openvino/CPU (bf16)" in out or "openvino/CPU (f32)" in out)


def test_pipeline_from_bundle_with_openvino(tiny_bundle):
    pipe = Pipeline.from_bundle(tiny_bundle, backend="openvino", camera_info={"k": [380, 0, 320, 0, 380, 240, 0, 0, 1]})
    r = pipe.process(np.zeros((480, 640, 3), np.uint8), np.full((480, 640), 1000, np.uint16))
    assert r.filtered_mask.shape == (480, 640) and set(r.timings) >= {"inference", "sw", "total"}


@pytest.mark.parametrize("colour_order", ["rgb", "bgr"])
def test_the_folded_preprocessing_is_the_numpy_one_within_rounding(colour_order):
    """OpenVINO's pre-processing steps (uint8 NHWC -> normalised NCHW, colour order) against Preprocessor."""
    import openvino as ov

    from ascsw.runtime.engines import FrameProcessing
    from ascsw.runtime.preprocess import Preprocessor

    mean, std = (0.485, 0.456, 0.406), (0.229, 0.224, 0.225)
    fold = FrameProcessing((32, 48), mean, std, colour_order, 1, 0.0)
    request = ov.Core().compile_model(fold.identity(), "CPU").create_infer_request()
    pre = Preprocessor((32, 48), mean, std, colour_order)
    rgb = np.random.default_rng(2).integers(0, 256, (32, 48, 3), dtype=np.uint8)
    request.infer({0: pre.frame(rgb)})
    folded = request.get_output_tensor(0).data
    assert folded.shape == (1, 3, 32, 48)
    assert np.abs(folded - pre(rgb)).max() < 1e-5  # one grey level is 1 / (255 std) ~ 0.017


@pytest.mark.parametrize("precision", ["fp32", "int8"])
@pytest.mark.parametrize("colour_order", ["rgb", "bgr"])
def test_the_folded_preprocessing_gives_openvinos_own_logits(tiny_bundle, precision, colour_order):
    """The runtime's graph for the frame's preprocessing (NHWC operations, the transpose last) gives the network's
    logits exactly as OpenVINO's PrePostProcessor with the same steps does, which it replaced for speed. Compared
    through the whole compiled model, as the plugin fuses the normalisation with what follows it."""
    import openvino as ov
    from openvino.preprocess import ColorFormat, PrePostProcessor

    from ascsw.runtime.engines import FrameProcessing
    from ascsw.runtime.sessions import create_openvino

    seg = Segmenter(tiny_bundle, precision=precision, backend="openvino", inference_precision="f32")
    meta = seg.metadata
    fold = FrameProcessing(meta.input_size, meta.mean, meta.std, colour_order, meta.cable_channel, 0.0)

    def openvinos_own(graph):
        ppp = PrePostProcessor(graph)
        ppp.input(0).tensor().set_element_type(ov.Type.u8).set_layout(ov.Layout("NHWC")) \
            .set_color_format(ColorFormat.RGB)
        ppp.input(0).model().set_layout(ov.Layout("NCHW"))
        steps = ppp.input(0).preprocess().convert_element_type(ov.Type.f32)
        if colour_order == "bgr":
            steps.convert_color(ColorFormat.BGR)
        steps.mean([255 * v for v in meta.mean]).scale([255 * v for v in meta.std])
        return ppp.build()

    model, external = seg.bundle.read_artifact(seg.bundle.artifact("onnx", seg.precision))
    frames = np.random.default_rng(4).integers(0, 256, (2, 1, *meta.input_size, 3), dtype=np.uint8)
    logits = []
    for prepare in (fold.fold_input, openvinos_own):
        request = create_openvino(model, "tiny", 2, "f32", external, prepare)[0].create_infer_request()
        for frame in frames:
            request.infer({0: frame})
            logits.append(request.get_output_tensor(0).data.copy())
    assert logits[0].shape[1] == 2
    for ours, theirs in zip(logits[:2], logits[2:]):
        assert np.array_equal(ours, theirs)


@pytest.mark.parametrize("precision", ["fp32", "int8"])
@pytest.mark.parametrize("quantile", [0.5, 0.9])
def test_the_folded_mask_is_the_float32_threshold_of_the_logits(tiny_bundle, precision, quantile):
    """The mask the compiled model gives beside its logits is numpy's float32 (cable - other) > threshold score of
    those same logits, pixel for pixel. The threshold score is one of the scores themselves (a quantile of the
    first frame's), so that there are pixels on both sides and pixels exactly at it, which must not be cable."""
    from ascsw.runtime.engines import OpenVinoEngine
    from ascsw.runtime.preprocess import cable_score
    from ascsw.runtime.segmenter import frame_processing

    seg = Segmenter(tiny_bundle, precision=precision, backend="openvino", inference_precision="f32")
    rng = np.random.default_rng(6)
    rgbs = [rng.integers(0, 256, tuple(seg.preprocess.size) + (3,), dtype=np.uint8) for _ in range(3)]
    scores = cable_score(seg.engine.infer_frame(seg.frames.prepare(rgbs[0]))[0], seg.cable_channel)
    frames = frame_processing(seg.metadata)
    frames.threshold_score = float(np.sort(scores, axis=None)[int(quantile * scores.size)])
    model, external = seg.bundle.read_artifact(seg.bundle.artifact("onnx", seg.precision))
    engine = OpenVinoEngine(model, "tiny", 2, external, seg.precision, "f32", frames)
    for rgb in rgbs:
        logits, mask = engine.infer_frame(seg.frames.prepare(rgb))
        score = cable_score(logits, seg.cable_channel)
        expected = np.where(score > np.float32(frames.threshold_score), 255, 0)
        assert 0 < np.count_nonzero(mask) < mask.size
        assert np.array_equal(mask, expected.astype(np.uint8))


@pytest.mark.parametrize("precision", ["fp32", "int8"])
@pytest.mark.parametrize("frame_hw", [(224, 224), (240, 320)])
def test_the_folded_path_gives_the_tensor_paths_masks(tiny_bundle, precision, frame_hw):
    """Segmenter on OpenVINO (uint8 frame in, mask out of the compiled model) against the same artifact fed the
    numpy-preprocessed tensor and thresholded in numpy: the masks agree pixel for pixel up to rounding."""
    from ascsw.runtime.preprocess import cable_score

    seg = Segmenter(tiny_bundle, precision=precision, backend="openvino", inference_precision="f32")
    assert seg.frames.folded and seg.engine.folds_mask
    rng = np.random.default_rng(3)
    agree = []
    for _ in range(3):
        rgb = rng.integers(0, 256, frame_hw + (3,), dtype=np.uint8)
        tensor_path = seg.preprocess.mask(cable_score(seg.infer(seg.preprocess(rgb)), seg.cable_channel), frame_hw,
                                          seg.threshold_score)
        mask = seg.segment(rgb)
        assert mask.shape == frame_hw and mask.dtype == np.uint8 and set(np.unique(mask)) <= {0, 255}
        agree.append(np.mean(mask == tensor_path))
    assert min(agree) > 0.999


@pytest.mark.slow
def test_parity_checks_the_folded_path_and_catches_a_wrong_fold(tiny_bundle, monkeypatch):
    """The parity stage runs OpenVINO through the folded pre-processing: break the fold (mean/std left out) and
    the bundle's verification fails on OpenVINO while onnxruntime still passes."""
    from ascsw.export.verify import verify
    from ascsw.runtime.engines import FrameProcessing

    assert verify(str(tiny_bundle)).ok
    good = FrameProcessing.frame_input

    def without_normalisation(self, *args):
        self_copy = FrameProcessing(self.input_size, (0.0, 0.0, 0.0), (1 / 255, 1 / 255, 1 / 255),
                                    self.colour_order, self.cable_channel, self.threshold_score)
        return good(self_copy, *args)

    monkeypatch.setattr(FrameProcessing, "frame_input", without_normalisation)
    report = verify(str(tiny_bundle))
    assert not report.ok
    assert any("openvino" in p and "preprocess_max_abs" in p for p in report.problems), report.problems
    assert not any("openvino" not in p for p in report.problems), report.problems


def test_frames_at_the_networks_size_take_the_mask_only_model(tiny_bundle):
    """At the network's size the Segmenter runs the compiled model without the logits output, and its mask is the
    two-output model's mask exactly; a frame of another size goes through the logits (resize, then threshold)."""
    seg = Segmenter(tiny_bundle, precision="fp32", backend="openvino", inference_precision="f32")
    net_hw = tuple(seg.preprocess.size)
    assert seg.engine.mask_hw == net_hw
    used = []
    only_mask = seg.engine.infer_mask
    seg.engine.infer_mask = lambda frame: used.append(frame.shape) or only_mask(frame)
    rng = np.random.default_rng(5)
    for _ in range(3):
        rgb = rng.integers(0, 256, net_hw + (3,), dtype=np.uint8)
        _, both = seg.engine.infer_frame(seg.frames.prepare(rgb))
        expected = both.copy()
        assert np.array_equal(seg.segment(rgb), expected)
    assert len(used) == 3
    other = rng.integers(0, 256, (net_hw[0] + 16, net_hw[1] + 16, 3), dtype=np.uint8)
    assert seg.segment(other).shape == other.shape[:2] and len(used) == 3


@pytest.mark.slow
def test_parity_checks_the_mask_only_model(session_checkpoint, tmp_path, monkeypatch):
    """Parity runs its 640x480 frames through the mask-only model the robot uses when the network is that size:
    a wrong mask there (inverted) fails the bundle's verification on OpenVINO."""
    from ascsw.export.build import build
    from ascsw.export.options import ExportOptions
    from ascsw.export.verify import verify
    from ascsw.runtime.engines import FrameProcessing, _opset

    bundle = tmp_path / "camera-sized"
    build(ExportOptions(checkpoint=str(session_checkpoint), out=str(bundle), input_size=(480, 640), formats=["onnx"],
                        precisions=["fp32"], quiet=True, command="pytest"))
    assert verify(str(bundle)).ok

    good = FrameProcessing.mask_only

    def inverted(self, graph):
        import openvino as ov

        model = good(self, graph)
        ops = _opset()
        flipped = ops.subtract(ops.constant(np.uint8(255)), model.get_results()[0].input_value(0))
        return ov.Model([ops.result(flipped)], model.get_parameters(), "inverted")

    monkeypatch.setattr(FrameProcessing, "mask_only", inverted)
    report = verify(str(bundle))
    assert not report.ok
    assert any("openvino" in p and "mask" in p for p in report.problems), report.problems
