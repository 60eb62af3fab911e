import json
import shutil

import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")
import onnxruntime as ort  # noqa: E402
from onnx import numpy_helper  # noqa: E402

from ascsw.cli import export as export_cli  # noqa: E402
from ascsw.export.verify import verify  # noqa: E402
from ascsw.fsutil import sha256_file  # noqa: E402
from ascsw.runtime.bundle import Bundle  # noqa: E402


def copy_bundle(src, tmp_path):
    dst = tmp_path / "bundle"
    shutil.copytree(src, dst)
    return dst


def rehash(bundle, name):
    """Update the manifest so its hash matches a file we changed (a tamperer who knows the format)."""
    mf = bundle / "manifest.json"
    m = json.loads(mf.read_text())
    m["files"][name] = {"sha256": sha256_file(bundle / name), "size": (bundle / name).stat().st_size}
    mf.write_text(json.dumps(m))


def test_bundle_is_complete_hashed_checked_and_loadable(tiny_bundle):
    b = Bundle(tiny_bundle)
    assert not b.check_all()
    assert {a.file for a in b.artifacts} == {"model.onnx", "model.int8.onnx", "model.ts", "model.pt2"}
    for a in b.artifacts:
        assert a.file in b.files and a.parity.passed and a.parity.result.backend in ("onnxruntime", "torch")
    for name in ("model.onnx", "model.int8.onnx"):
        onnx.checker.check_model(str(tiny_bundle / name), full_check=True)
        s = ort.InferenceSession(str(tiny_bundle / name), providers=["CPUExecutionProvider"])
        meta = json.loads(s.get_modelmeta().custom_metadata_map["ascsw"])
        assert meta["input_size"] == [224, 224] and meta["colour_order"] == "rgb" and meta["cable_channel"] == 1
        assert meta["source_checkpoint"]["sha256"] == b.manifest.source_checkpoint["sha256"]
        assert {"torch", "onnx", "onnxruntime", "ascsw"} <= set(meta["toolchain"])
    fp32 = b.artifact("onnx", "fp32").details
    assert fp32["opset"] == 18 and fp32["inputs"][0]["shape"] == [1, 3, 224, 224]
    assert "BatchNormalization" not in fp32["nodes"]["ops"]
    assert b.manifest.extra["command"] == "pytest fixture" and b.manifest.parity.passed
    assert b.manifest.format_version == (2, 0) and b.manifest.metadata.format_version == (2, 0)
    assert len(b.manifest.graph_cost) == len(onnx.load(
        str(tiny_bundle / "model.onnx")).graph.node)
    assert (tiny_bundle / "README.md").is_file() and (tiny_bundle / "parity" / "parity.md").is_file()
    table = [line for line in (tiny_bundle / "parity" / "parity.md").read_text().splitlines() if line.startswith("|")]
    assert len({line.count("|") for line in table}) == 1, "every row of the parity table has the header's columns"


def test_independent_onnxruntime_run_agrees_with_the_report(tiny_bundle):
    ref = np.load(tiny_bundle / "parity" / "reference.npz")
    s = ort.InferenceSession(str(tiny_bundle / "model.onnx"), providers=["CPUExecutionProvider"])
    got = np.concatenate([s.run(None, {"input": ref["x"][i:i + 1]})[0] for i in range(len(ref["x"]))])
    err = float(np.abs(got - ref["logits"]).max())
    report = json.loads((tiny_bundle / "parity" / "parity.json").read_text())
    recorded = next(r for r in report["results"] if r["file"] == "model.onnx")["measures"]["logits_max_abs"]
    assert err == pytest.approx(recorded, rel=1e-3, abs=1e-7)
    assert len(ref["x"]) >= 16


def test_int8_graph_runs_every_conv_as_an_int8_kernel(tiny_bundle):
    s = Bundle(tiny_bundle).artifact("onnx", "int8").details["cpu_structure"]
    assert s["fp32_convs"] == 0 and s["int8_convs"] == 67
    assert s["inner_quantize"] == 0 and s["inner_dequantize"] == 0
    q = onnx.load(str(tiny_bundle / "model.int8.onnx"))
    ops = [n.op_type for n in q.graph.node]
    assert ops.count("QuantizeLinear") > 50 and ops.count("DequantizeLinear") > 50


def test_torchscript_and_torch_export_give_the_same_output(tiny_bundle, session_checkpoint):
    from ascsw import checkpoint
    from ascsw.export.torch_artifacts import load_torch_export, load_torchscript

    model = checkpoint.load(session_checkpoint)
    x = torch.randn(1, 3, 224, 224)
    with torch.no_grad():
        want = model(x)
        for loader, name in ((load_torchscript, "model.ts"), (load_torch_export, "model.pt2")):
            module, meta = loader(tiny_bundle / name)
            torch.testing.assert_close(module(x), want, rtol=1e-4, atol=1e-4)
            assert meta["architecture"] == "ascnet"


def test_verify_passes_on_the_untouched_bundle(tiny_bundle, capsys):
    assert export_cli.main(["--verify", str(tiny_bundle)]) == 0
    assert "verify: passed" in capsys.readouterr().out


def test_verify_catches_a_changed_weight_even_with_the_hash_updated(tiny_bundle, tmp_path, capsys):
    b = copy_bundle(tiny_bundle, tmp_path)
    m = onnx.load(str(b / "model.onnx"))
    conv = next(n for n in m.graph.node if n.op_type == "Conv")
    init = next(i for i in m.graph.initializer if i.name == conv.input[1])
    w = numpy_helper.to_array(init).copy()
    w.flat[0] += 0.5
    init.CopyFrom(numpy_helper.from_array(w, init.name))
    onnx.save(m, str(b / "model.onnx"))
    assert verify(str(b)).ok is False  # with only the hash check the manifest would now refuse it...
    rehash(b, "model.onnx")  # ...so make the hash agree: parity must still catch it
    assert export_cli.main(["--verify", str(b)]) == 1
    err = capsys.readouterr().err
    assert "model.onnx (fp32): logits_max_abs" in err and "off by" in err


@pytest.mark.parametrize("change, measure", [
    (lambda meta: meta.update(mean=[0.5, 0.5, 0.5]), "preprocess_max_abs"),
    (lambda meta: meta.update(std=[0.3, 0.3, 0.3]), "preprocess_max_abs"),
    (lambda meta: meta.update(colour_order="bgr"), "preprocess_max_abs"),
])
def test_verify_catches_wrong_preprocessing_metadata(tiny_bundle, tmp_path, change, measure, capsys, monkeypatch):
    b = copy_bundle(tiny_bundle, tmp_path)
    m = onnx.load(str(b / "model.int8.onnx"))
    prop = next(p for p in m.metadata_props if p.key == "ascsw")
    meta = json.loads(prop.value)
    change(meta)
    prop.value = json.dumps(meta)
    onnx.save(m, str(b / "model.int8.onnx"))
    rehash(b, "model.int8.onnx")
    assert export_cli.main(["--verify", str(b)]) == 1
    assert "model.int8.onnx: its embedded metadata has" in capsys.readouterr().err  # not the manifest's
    # and were the manifest (and every other artifact) edited to match, parity catches it on its own
    monkeypatch.setattr("ascsw.export.verify.metadata_disagreements", lambda bundle: [])
    assert export_cli.main(["--verify", str(b)]) == 1
    assert f"model.int8.onnx (int8): {measure}" in capsys.readouterr().err


SW_EDITED = {"kernel": [3, 3], "window": 9, "tolerance": 2, "match_distance": 5.0}


@pytest.mark.parametrize("field, value", [("input_size", [480, 640]), ("threshold", 0.9), ("sw", SW_EDITED)])
def test_verify_refuses_a_manifest_whose_metadata_is_not_its_artifacts(tiny_bundle, tmp_path, field, value, capsys):
    """The runtime reads each artifact's own metadata, a reader of manifest.json (and the corpus jobs' SW) the
    manifest's: an edit of one passed every hash and parity check before."""
    b = copy_bundle(tiny_bundle, tmp_path)
    m = json.loads((b / "manifest.json").read_text())
    assert m["metadata"][field] != value
    m["metadata"][field] = value
    (b / "manifest.json").write_text(json.dumps(m))
    assert export_cli.main(["--verify", str(b)]) == 1
    err = capsys.readouterr().err
    assert f"model.onnx: its embedded metadata has {field}" in err and "re-export the bundle" in err, err
    assert "Traceback" not in err


def test_verify_refuses_missing_and_tampered_files(tiny_bundle, tmp_path):
    b = copy_bundle(tiny_bundle, tmp_path)
    data = bytearray((b / "model.int8.onnx").read_bytes())
    data[len(data) // 2] ^= 0x01  # one flipped bit in the weights, manifest untouched
    (b / "model.int8.onnx").write_bytes(bytes(data))
    report = verify(str(b))
    assert not report.ok and any("model.int8.onnx does not match its sha256" in m for m in report.problems)
    (b / "model.ts").unlink()
    report = verify(str(b))
    assert not report.ok and any("model.ts is missing" in m for m in report.problems)


def test_fold_batchnorm_is_numerically_exact(tiny_model):
    from ascsw.export.fuse import check_folding, count_batchnorm, fold_batchnorm

    fused = fold_batchnorm(tiny_model)
    assert count_batchnorm(fused) == 0 and count_batchnorm(tiny_model) > 50
    assert check_folding(tiny_model, fused, torch.randn(2, 3, 96, 96)) < 1e-4


@pytest.mark.parametrize("artifact", ["model.ts", "model.pt2"])
def test_verify_refuses_a_torch_artifact_whose_metadata_is_not_the_manifests(tiny_bundle, tmp_path, artifact, capsys):
    """The check reads a TorchScript or torch.export archive's own extra/ascsw.json as well as ONNX metadata."""
    from tests.export.crafted import rewritten

    def change(records):
        meta = json.loads(records["extra/ascsw.json"])
        assert meta["threshold"] != 0.9
        meta["threshold"] = 0.9
        records["extra/ascsw.json"] = json.dumps(meta).encode()

    b = copy_bundle(tiny_bundle, tmp_path)
    (b / artifact).write_bytes(rewritten((b / artifact).read_bytes(), change, tmp_path / artifact))
    rehash(b, artifact)
    assert export_cli.main(["--verify", str(b)]) == 1
    err = capsys.readouterr().err
    assert f"{artifact}: its embedded metadata has threshold 0.9 but manifest.json has" in err, err
