import numpy as np
import pytest

torch = pytest.importorskip("torch")
onnx = pytest.importorskip("onnx")

from ascsw.cli import export as export_cli  # noqa: E402
from ascsw.data.io import write_png  # noqa: E402


def run(args, capsys):
    rc = export_cli.main(args)
    captured = capsys.readouterr()
    return rc, captured.out, captured.err


def test_tx1_gives_opset_13_fp16_and_torchscript(session_checkpoint, tmp_path, capsys):
    out = tmp_path / "tx1"
    rc, _, err = run([str(session_checkpoint), "-o", str(out), "--profile", "tx1", "--archive", "-q"], capsys)
    assert rc == 0, err
    import tarfile

    with tarfile.open(tmp_path / "tx1.tar.gz") as tar:
        assert "tx1/manifest.json" in tar.getnames()
    files = {p.name for p in out.iterdir()}
    assert {"model.onnx", "model.fp16.onnx", "model.ts"} <= files and "model.int8.onnx" not in files
    for name in ("model.onnx", "model.fp16.onnx"):
        m = onnx.load(str(out / name))
        assert max(o.version for o in m.opset_import if o.domain in ("", "ai.onnx")) <= 13
    half = onnx.load(str(out / "model.fp16.onnx"))
    assert half.graph.input[0].type.tensor_type.elem_type == onnx.TensorProto.FLOAT  # io stays fp32
    assert any(i.data_type == onnx.TensorProto.FLOAT16 for i in half.graph.initializer)


@pytest.mark.parametrize("args, message", [
    (["--profile", "tx1", "--precision", "int8"], "refused for profile tx1: TensorRT has no int8"),
    (["--profile", "tx1", "--opset", "17"], "--opset 17 is above what profile tx1 can parse"),
    (["--profile", "orin-nan0"], "unknown profile 'orin-nan0'; available: host, orin-nano"),
    (["--formats", "tflite"], "--formats tflite is not a format; valid: onnx, torchscript, torch_export"),
    (["--precision", "int4"], "--precision int4 is not a precision"),
    (["--calib-method", "kl"], "--calib-method kl is not one of minmax, entropy, percentile"),
    (["--input-size", "100x100"], "multiples of 16"),
    (["--tol", "int8.speed=3"], "--tol 'int8.speed=3'"),
    (["--tol", "int8.mask_iou_min=-0.5"], "a tolerance is at least 0 (a minimum of 0 already accepts any value)"),
    (["--tol", "int8.cable_iou_drop_max=-0.5"], "a tolerance is at least 0 (a maximum is a bound >= 0)"),
    # options only int8 reads had been ignored without a word
    (["--precision", "fp32", "--calib", "nosuch"], "--calib is read only when int8 is exported"),
    (["--precision", "fp32", "--keep-fp32", "node_conv2d"], "--keep-fp32 is read only when int8 is exported"),
    (["--profile", "tx1", "--calib", "nosuch"], "--calib is read only when int8 is exported, and profile tx1"),
])
def test_bad_options_fail_before_work_and_leave_nothing(session_checkpoint, tmp_path, args, message, capsys):
    out = tmp_path / "never"
    rc, _, err = run([str(session_checkpoint), "-o", str(out), "-q"] + args, capsys)
    assert rc == 1 and message in err and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob(".never*"))


def test_bad_checkpoints_and_sources(tmp_path, capsys, session_checkpoint):
    out = tmp_path / "never"
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"\x80\x04garbage")
    rc, _, err = run([str(bad), "-o", str(out), "-q"], capsys)
    assert rc == 1 and str(bad) in err
    rc, _, err = run([str(tmp_path / "nope.safetensors"), "-o", str(out), "-q"], capsys)
    assert rc == 1 and "does not exist" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, _, err = run([str(session_checkpoint), "-o", str(out), "--calib", str(empty), "-q"], capsys)
    assert rc == 1 and "--calib" in err and "no images" in err
    mixed = tmp_path / "mixed"
    mixed.mkdir()
    write_png(mixed / "a.png", np.zeros((480, 640, 3), np.uint8), rgb=True)
    write_png(mixed / "b.png", np.zeros((240, 320, 3), np.uint8), rgb=True)
    rc, _, err = run([str(session_checkpoint), "-o", str(out), "--calib", str(mixed), "-q"], capsys)
    assert rc == 1 and "different sizes" in err
    few = tmp_path / "few"
    few.mkdir()
    for i in range(3):
        write_png(few / f"{i}.png", np.zeros((48, 64, 3), np.uint8), rgb=True)
    rc, _, err = run([str(session_checkpoint), "-o", str(out), "--parity-data", str(few), "-q"], capsys)
    assert rc == 1 and "3 frames, at least 16 needed" in err
    assert not out.exists()


def test_existing_output_needs_force_and_unwritable_output_is_reported(session_checkpoint, tmp_path, capsys):
    out = tmp_path / "exists"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    rc, _, err = run([str(session_checkpoint), "-o", str(out), "-q"], capsys)
    assert rc == 1 and "--force" in err and (out / "keep.txt").read_text() == "mine"
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        import os

        if os.access(locked, os.W_OK):  # running as root: permissions do not bind
            pytest.skip("permissions are not enforced for this user")
        rc, _, err = run([str(session_checkpoint), "-o", str(locked / "b"), "-q"], capsys)
        assert rc == 1 and "cannot write" in err
    finally:
        locked.chmod(0o700)


def test_int8_outside_tolerance_falls_back_then_names_nodes(session_checkpoint, tmp_path, capsys):
    import json

    out = tmp_path / "strict"
    rc, _, err = run([str(session_checkpoint), "-o", str(out), "--formats", "onnx", "--calib-frames", "4", "-q",
                      "--tol", "int8.mask_iou_min=1.01"], capsys)
    assert rc == 1 and "model.int8.onnx (int8): mask_iou" in err and "--keep-fp32" in err
    m = json.loads((out / "manifest.json").read_text())
    int8 = next(a for a in m["artifacts"] if a["precision"] == "int8")
    assert int8["fallback"]["tries"] == 4 and not int8["fallback"]["passed"]
    # the fallback kept the nodes the sensitivity report ranked first, and the report is in the bundle
    report = json.loads((out / "parity" / "int8_sensitivity.json").read_text())
    assert int8["fallback"]["kept_fp32"] == [r["node"] for r in report["ranked"][:4]]
    assert int8["fallback"]["order"] == "int8 sensitivity report" and (out / "parity" / "int8_sensitivity.md").is_file()
    counts = int8["fallback"]["int8_convs_on_cpu"]  # before the first try, then after each: the last is what runs
    assert len(counts) == 5 and counts[-1] == int8["cpu_structure"]["int8_convs"] and counts[0] >= counts[-1]
    assert int8["cpu_structure"]["fp32_convs"] >= 1 and int8["cpu_structure"]["int8_convs"] < 67  # recorded
    assert m["int8_keep_fp32_suggestion"] == int8["fallback"]["kept_fp32"]


@pytest.mark.parametrize("spec", [None, "ascnet"])
def test_the_bundled_checkpoints_folder_is_an_input_even_by_name(session_checkpoint, tmp_path, capsys, monkeypatch,
                                                                 spec):
    """`-o` onto the folder of the bundled checkpoints, with --force, had deleted them: a checkpoint named (or the
    default) is an input like a path is."""
    import shutil

    from ascsw import checkpoint

    package = tmp_path / "checkpoints"
    package.mkdir()
    shutil.copy(session_checkpoint, package / "ascnet.safetensors")
    monkeypatch.setattr(checkpoint, "BUNDLED_DIR", package)
    monkeypatch.chdir(tmp_path)  # no file named ascnet here: the name is the bundled one
    rc, _, err = run(([spec] if spec else []) + ["-o", str(package), "--force", "-q"], capsys)
    assert rc == 1 and "holds or lies inside the input" in err and "ascnet.safetensors" in err
    assert (package / "ascnet.safetensors").read_bytes() == session_checkpoint.read_bytes()


@pytest.mark.parametrize("extra, named", [
    (["-o", "OUT", "--formats", "onnx"], "--out, --formats belong to exporting"),
    (["--precision", "int8"], "--precision belongs to exporting: drop it"),
    (["ascnet"], "CHECKPOINT belongs to exporting"),
])
def test_verify_refuses_the_exports_options_instead_of_ignoring_them(tmp_path, capsys, extra, named):
    # a CI job that meant to export and check would only have checked
    rc, _, err = run(["--verify", str(tmp_path / "bundle")] + [str(tmp_path / a) if a == "OUT" else a for a in extra],
                     capsys)
    assert rc == 1 and named in err and "Traceback" not in err, err
    assert not (tmp_path / "OUT").exists()
