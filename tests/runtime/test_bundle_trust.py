"""A bundle is what its manifest says: bytes checked are bytes loaded, names stay inside, parity cannot be loosened."""
import json
import os
import shutil

import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.fsutil import sha256_file
from ascsw.runtime import Pipeline, Segmenter
from ascsw.runtime.bundle import Bundle


def copy(tiny_bundle, tmp_path, name="b"):
    b = tmp_path / name
    shutil.copytree(tiny_bundle, b)
    return b


def edit_manifest(b, change):
    m = json.loads((b / "manifest.json").read_text())
    change(m)
    (b / "manifest.json").write_text(json.dumps(m))


def rehash(b, name):
    edit_manifest(b, lambda m: m["files"].update({name: {"sha256": sha256_file(b / name), "size": (b / name).stat().st_size}}))


def damaged_model(src):
    """The same graph with one weight changed: loads fine, gives other logits."""
    onnx = pytest.importorskip("onnx")
    from onnx import numpy_helper

    m = onnx.load(str(src))
    init = max(m.graph.initializer, key=lambda i: int(np.prod(i.dims)))
    w = numpy_helper.to_array(init).copy()
    w *= -3.0
    init.CopyFrom(numpy_helper.from_array(w, init.name))
    return m.SerializeToString()


def test_a_file_swapped_after_the_check_is_never_what_runs(tiny_bundle, tmp_path, monkeypatch):
    b = copy(tiny_bundle, tmp_path)
    rgb = np.random.default_rng(3).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    want = Segmenter(b, precision="fp32").score(rgb)
    bad = damaged_model(b / "model.onnx")
    real_read = Bundle._read_confined

    def read_then_swap(self, name, *limit):
        data = real_read(self, name, *limit)
        if name == "model.onnx":  # the attacker wins every race: the file changes right after our read
            (self.path / name).write_bytes(bad)
        return data

    monkeypatch.setattr(Bundle, "_read_confined", read_then_swap)
    got = Segmenter(b, precision="fp32").score(rgb)
    np.testing.assert_array_equal(got, want)
    monkeypatch.undo()
    with pytest.raises(AscswError, match="does not match its sha256"):  # and the next load sees the swap
        Segmenter(b, precision="fp32")


def test_external_data_is_hash_checked_and_never_read_from_the_working_directory(tiny_bundle, tmp_path, monkeypatch):
    onnx = pytest.importorskip("onnx")
    b = copy(tiny_bundle, tmp_path)
    m = onnx.load(str(b / "model.onnx"))
    onnx.save(m, str(b / "model.onnx"), save_as_external_data=True, all_tensors_to_one_file=True,
              location="model.onnx.data", size_threshold=4096)
    rehash(b, "model.onnx")
    # not listed for the artifact: refused, even though onnxruntime could find the file
    with pytest.raises(AscswError, match="loads weights from model.onnx.data, which the bundle's manifest does not list"):
        Segmenter(b, precision="fp32")
    monkeypatch.chdir(b)  # a model loaded from bytes would read ./model.onnx.data: it must not get that far
    with pytest.raises(AscswError, match="does not list"):
        Segmenter(b, precision="fp32")
    rehash(b, "model.onnx.data")
    edit_manifest(b, lambda m: next(a for a in m["artifacts"] if a["file"] == "model.onnx").update(
        external_data=["model.onnx.data"]))
    rgb = np.random.default_rng(4).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    np.testing.assert_array_equal(Segmenter(b, precision="fp32").score(rgb),
                                  Segmenter(tiny_bundle, precision="fp32").score(rgb))
    data = bytearray((b / "model.onnx.data").read_bytes())
    data[100] ^= 0xFF
    (b / "model.onnx.data").write_bytes(bytes(data))
    with pytest.raises(AscswError, match="model.onnx.data does not match its sha256"):
        Segmenter(b, precision="fp32")


@pytest.mark.parametrize("kind", ["file", "folder"])
def test_symlinks_are_refused(tiny_bundle, tmp_path, kind):
    b = copy(tiny_bundle, tmp_path)
    outside = tmp_path / "outside"
    outside.mkdir()
    if kind == "file":
        shutil.move(str(b / "model.int8.onnx"), outside / "model.int8.onnx")
        os.symlink(outside / "model.int8.onnx", b / "model.int8.onnx")
        name = "model.int8.onnx"
    else:
        shutil.move(str(b / "parity"), outside / "parity")
        os.symlink(outside / "parity", b / "parity")
        name = "parity"
    with pytest.raises(AscswError, match="symbolic link"):
        Bundle(b).read(name if kind == "file" else "parity/reference.npz")
    assert any("symbolic link" in p for p in Bundle(b).check_all())


def test_traversal_names_are_refused_before_any_read(tiny_bundle, tmp_path):
    b = copy(tiny_bundle, tmp_path)
    shutil.copy(b / "model.onnx", tmp_path / "x.onnx")
    for name in ("../x.onnx", str(tmp_path / "x.onnx")):
        def change(m, name=name):
            art = next(a for a in m["artifacts"] if a["file"] == "model.onnx")
            m["files"][name] = m["files"]["model.onnx"]
            art["file"] = name
        c = copy(tiny_bundle, tmp_path, name="c" + str(abs(hash(name))))
        edit_manifest(c, change)
        with pytest.raises(AscswError, match="points outside the bundle"):
            Segmenter(c, precision="fp32")


def test_a_pinned_manifest_catches_a_rewritten_one(tiny_bundle, tmp_path, capsys):
    from ascsw.cli import export as export_cli

    pin = sha256_file(tiny_bundle / "manifest.json")
    Pipeline.from_bundle(tiny_bundle, expect_sha256=pin)
    b = copy(tiny_bundle, tmp_path)
    edit_manifest(b, lambda m: m.update(command="edited"))
    with pytest.raises(AscswError, match="not the expected"):
        Pipeline.from_bundle(b, expect_sha256=pin)
    assert export_cli.main(["--verify", str(b), "--expect-sha256", pin]) == 1
    assert "not the expected" in capsys.readouterr().err
    assert export_cli.main(["--verify", str(tiny_bundle), "--expect-sha256", pin]) == 0
    assert export_cli.main(["--verify", str(tiny_bundle), "--expect-sha256", "abc"]) == 1
    assert "is not a sha256" in capsys.readouterr().err
    # the runtime's own pin too (ascsw-run --expect-sha256): a typo is named as one, not as a rewritten bundle
    with pytest.raises(AscswError, match="'deadbeef' is not 64 hex digits"):
        Pipeline.from_bundle(tiny_bundle, expect_sha256="deadbeef")


def test_verify_cannot_be_talked_out_of_failing(tiny_bundle, tmp_path, capsys):
    """A tampered model + loosened recorded tolerances + rehashed manifest still fails; so does no artifact."""
    from ascsw.cli import export as export_cli

    b = copy(tiny_bundle, tmp_path)
    (b / "model.onnx").write_bytes(damaged_model(b / "model.onnx"))
    rehash(b, "model.onnx")

    def loosen(m):
        for t in m["parity"]["tolerances"].values():
            for k in t:
                t[k] = 0.0 if k.endswith("_min") else 1e9
    edit_manifest(b, loosen)
    assert export_cli.main(["--verify", str(b)]) == 1
    out = capsys.readouterr()
    assert "model.onnx (fp32): logits_max_abs" in out.err and "looser than" in out.out
    # a command-line --tol is the only way to change a tolerance, and it is shown for what it is
    assert export_cli.main(["--verify", str(tiny_bundle), "--tol", "fp32.mask_agreement_min=1.01"]) == 1
    out = capsys.readouterr()
    assert "mask_agreement" in out.err and "fp32.mask_agreement_min = 1.01 (the project's 0.999; stricter)" in out.out
    assert export_cli.main(["--verify", str(tiny_bundle), "--tol", "fp32.logits_max_abs=1"]) == 0
    assert "fp32.logits_max_abs = 1.0 (the project's 0.01; looser)" in capsys.readouterr().out
    empty = copy(tiny_bundle, tmp_path, "empty")
    edit_manifest(empty, lambda m: m.update(artifacts=[]))
    assert export_cli.main(["--verify", str(empty)]) == 1
    assert "lists no artifact" in capsys.readouterr().err


def test_engine_cache_is_outside_the_bundle_and_keyed(tiny_bundle, monkeypatch, tmp_path):
    from ascsw.runtime import segmenter

    monkeypatch.setenv("ASCSW_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr("ascsw.runtime.gpu.tensorrt_key", lambda: "Orin-sm8.7-trt10.3.0")
    model = (tiny_bundle / "model.onnx").read_bytes()
    a = segmenter.engine_cache_dir(model, "fp16", (224, 224))
    assert str(a).startswith(str(tmp_path / "cache" / "trt")) and "fp16-224x224" in a.name and "trt10.3.0" in a.name
    assert segmenter.engine_cache_dir(model, "int8", (224, 224)) != a
    assert segmenter.engine_cache_dir(model, "fp16", (240, 320)) != a
    monkeypatch.setattr("ascsw.runtime.gpu.tensorrt_key", lambda: "Orin-sm8.7-trt8.5.2")
    assert segmenter.engine_cache_dir(model, "fp16", (224, 224)) != a  # another JetPack: another cache


def test_a_graph_that_disagrees_with_its_metadata_is_refused_at_load(tiny_bundle, tmp_path):
    onnx = pytest.importorskip("onnx")
    b = copy(tiny_bundle, tmp_path)
    m = onnx.load(str(b / "model.onnx"))
    prop = next(p for p in m.metadata_props if p.key == "ascsw")
    meta = json.loads(prop.value)
    meta["input_size"] = [256, 256]
    prop.value = json.dumps(meta)
    onnx.save(m, str(b / "model.onnx"))
    rehash(b, "model.onnx")
    with pytest.raises(AscswError, match=r"graph takes input \[1, 3, 224, 224\] but its metadata says input_size 256x256"):
        Segmenter(b, precision="fp32")


def _subfolder_artifact_with_external_data(tiny_bundle, tmp_path, location, data_name):
    """The fp32 artifact moved to a/b/c/model.onnx, its weights in the bundle file ``data_name``, the graph
    naming ``location``."""
    onnx = pytest.importorskip("onnx")
    b = copy(tiny_bundle, tmp_path)
    m = onnx.load(str(b / "model.onnx"))
    (b / "a" / "b" / "c").mkdir(parents=True)
    scratch = tmp_path / "scratch"
    scratch.mkdir(exist_ok=True)
    onnx.save(m, str(scratch / "tmp.onnx"), save_as_external_data=True, all_tensors_to_one_file=True,
              location="marker.bin", size_threshold=4096)
    m = onnx.load(str(scratch / "tmp.onnx"), load_external_data=False)
    (b / data_name).parent.mkdir(parents=True, exist_ok=True)
    shutil.move(str(scratch / "marker.bin"), b / data_name)
    for init in m.graph.initializer:
        for entry in init.external_data:
            if entry.key == "location":
                entry.value = location
    (b / "a" / "b" / "c" / "model.onnx").write_bytes(m.SerializeToString())

    def move(man):
        art = next(a for a in man["artifacts"] if a["file"] == "model.onnx")
        art.update(file="a/b/c/model.onnx", external_data=[data_name])
    edit_manifest(b, move)
    rehash(b, "a/b/c/model.onnx")
    rehash(b, data_name)
    return b


@pytest.fixture
def private_tmp(tmp_path, monkeypatch):
    """TMPDIR three folders deep, so that a `../../../` name from the private folder lands inside tmp_path."""
    import tempfile

    temp = tmp_path / "t" / "u" / "v"
    temp.mkdir(parents=True)
    monkeypatch.setenv("TMPDIR", str(temp))
    monkeypatch.setattr(tempfile, "tempdir", None)  # re-read TMPDIR
    return temp


def test_external_data_outside_the_artifacts_folder_is_refused_before_anything_is_written(tiny_bundle, tmp_path,
                                                                                           private_tmp):
    """Issue 21.1: a/b/c/model.onnx naming ../../../X/marker.bin once had its bytes written outside the private
    folder (to TMPDIR/../../../X/marker.bin) before onnxruntime refused the model."""
    b = _subfolder_artifact_with_external_data(tiny_bundle, tmp_path, "../../../X/marker.bin", "X/marker.bin")
    for backend in ("onnxruntime", "openvino"):
        with pytest.raises(AscswError, match="lists external data X/marker.bin, outside its own folder a/b/c/"):
            Segmenter(b, model_file="a/b/c/model.onnx", backend=backend)
    escaped = [p for p in tmp_path.rglob("marker.bin") if b not in p.parents]
    assert escaped == [], f"external data written outside the private folder: {escaped}"
    assert list(private_tmp.iterdir()) == []


def test_external_data_below_a_subfolder_artifact_loads(tiny_bundle, tmp_path, private_tmp):
    b = _subfolder_artifact_with_external_data(tiny_bundle, tmp_path, "weights/marker.bin",
                                               "a/b/c/weights/marker.bin")
    rgb = np.random.default_rng(5).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    want = Segmenter(tiny_bundle, precision="fp32", backend="onnxruntime").score(rgb)
    for backend in ("onnxruntime", "openvino"):
        got = Segmenter(b, model_file="a/b/c/model.onnx", backend=backend, inference_precision="f32"
                        if backend == "openvino" else "auto").score(rgb)
        np.testing.assert_allclose(got, want, atol=1e-3 if backend == "openvino" else 0)
    assert list(private_tmp.iterdir()) == []  # the private folder is removed once the session holds the model


@pytest.mark.parametrize("location", ["../../../../X/marker.bin", "/tmp/X/marker.bin", "..\\X\\marker.bin"])
def test_external_data_names_the_manifest_does_not_list_are_refused(tiny_bundle, tmp_path, private_tmp, location):
    b = _subfolder_artifact_with_external_data(tiny_bundle, tmp_path, location, "a/b/c/marker.bin")
    with pytest.raises(AscswError, match="does not list"):
        Segmenter(b, model_file="a/b/c/model.onnx")
    assert list(private_tmp.iterdir()) == []


@pytest.mark.parametrize("location", ["../x.bin", "w/../../x.bin", "/etc/x.bin", "C:/x.bin", "a\\..\\x.bin", "."])
def test_a_derived_name_never_lands_outside_the_private_folder(tmp_path, private_tmp, location):
    """The rule itself, fed a location that the caller did list: refused, and nothing written anywhere."""
    pytest.importorskip("onnx")
    from onnx import TensorProto, helper

    from ascsw.runtime.sessions import checked_model_file

    w = helper.make_tensor("w", TensorProto.FLOAT, [1], [0.0])
    w.data_location = TensorProto.EXTERNAL
    del w.float_data[:]
    w.external_data.add(key="location", value=location)
    graph = helper.make_graph([helper.make_node("Identity", ["w"], ["y"])], "g", [],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [1])], [w])
    model = helper.make_model(graph).SerializeToString()
    with pytest.raises(AscswError, match="climbs out|absolute|plain relative|the folder itself"):
        with checked_model_file(model, "m.onnx", {location: b"\0\0\0\0"}):
            pass
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_a_shipped_bundle_file_name_cannot_leave_the_workers_copy(tmp_path, monkeypatch):
    import tempfile

    from ascsw.corpus.units import Job, bundle_dir

    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path / "tmp"))
    (tmp_path / "tmp").mkdir()
    job = Job(kind="eval", manifest_sha256="f" * 64, bundle_path=str(tmp_path / "b"))
    with pytest.raises(AscswError, match="climbs out"):
        bundle_dir(job, {"manifest.json": b"{}", "../../escaped.bin": b"x"})
    assert not list(tmp_path.rglob("escaped.bin"))


def test_a_parity_reference_claiming_huge_arrays_is_refused_before_numpy_allocates_them(tiny_bundle, tmp_path, capsys):
    """A decoder class beside the images: np.load allocates what an .npy header claims (here 4 TB), then fills it
    from a zip stream that can be a bomb. The header is read first; --verify says so in one line."""
    import io
    import zipfile

    from ascsw.cli import export as export_cli

    b = copy(tiny_bundle, tmp_path)
    name = json.loads((b / "manifest.json").read_text())["reference"]
    header = np.lib.format.header_data_from_array_1_0(np.zeros(1, np.float32))
    header["shape"] = (100000, 100000, 100)
    raw = io.BytesIO()
    np.lib.format.write_array_header_1_0(raw, header)
    with zipfile.ZipFile(b / name, "w", zipfile.ZIP_DEFLATED) as z:
        for key in ("frames", "x", "logits", "gt"):
            z.writestr(f"{key}.npy", raw.getvalue() + bytes(64))
    rehash(b, name)
    with pytest.raises(AscswError, match="its arrays claim"):
        Bundle(b).reference()
    assert export_cli.main(["--verify", str(b)]) == 1
    err = capsys.readouterr().err
    assert "its arrays claim" in err and "Traceback" not in err


@pytest.mark.parametrize("name", ["manifest.json", "model.int8.onnx"])
def test_a_fifo_under_a_listed_name_is_refused_at_once(tiny_bundle, tmp_path, name):
    """Opening a FIFO for reading waits for a writer: a planted one must not hang the robot's start."""
    import subprocess
    import sys

    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    (b / name).unlink()
    os.mkfifo(b / name)
    code = ("from ascsw.runtime.bundle import Bundle\n"
            "b = Bundle(%r)\n"
            "[b.read_artifact(a) for a in b.artifacts]\n") % str(b)
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert proc.returncode != 0 and "not a regular file" in proc.stderr, proc.stderr[-500:]


def test_verify_lists_the_first_problems_and_counts_the_rest(tiny_bundle, tmp_path, capsys):
    """Issue 21 re-check NEW-11: a manifest listing 400,000 missing files printed all of them (32 MB, 41 s)."""
    from ascsw.cli import export as export_cli

    b = copy(tiny_bundle, tmp_path)
    edit_manifest(b, lambda m: m["files"].update({f"x/{i:05d}.bin": {"sha256": "0" * 64, "size": 1}
                                                  for i in range(500)}))
    assert export_cli.main(["--verify", str(b)]) == 1
    err = capsys.readouterr().err.splitlines()
    missing = [line for line in err if "is missing" in line]
    assert len(missing) == 20 and "x/00000.bin" in missing[0], len(missing)
    assert any("and 480 more problems (500 in all)" in line for line in err), err[-3:]
    assert len(err) <= 22


def test_a_manifest_listing_more_files_than_a_bundle_holds_is_refused_before_any_is_read(tiny_bundle, tmp_path, capsys,
                                                                                     monkeypatch):
    from ascsw.cli import export as export_cli
    from ascsw.runtime.limits import MAX_BUNDLE_FILES

    b = copy(tiny_bundle, tmp_path)
    edit_manifest(b, lambda m: m["files"].update({f"x/{i:06d}.bin": {"sha256": "0" * 64, "size": 1}
                                                  for i in range(MAX_BUNDLE_FILES)}))
    read = []
    monkeypatch.setattr(Bundle, "read", lambda self, name: read.append(name))
    assert export_cli.main(["--verify", str(b)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "manifest.json" in err[0] and str(MAX_BUNDLE_FILES) in err[0] and not read, err[:3]
    assert str(MAX_BUNDLE_FILES + len(json.loads((tiny_bundle / "manifest.json").read_text())["files"])) in err[0]


def test_an_emptied_model_file_is_named_as_truncated(tiny_bundle, tmp_path):
    """An empty protobuf parses as a model without metadata: it had been reported as 'carries no ascsw metadata'."""
    b = copy(tiny_bundle, tmp_path)
    (b / "model.onnx").write_bytes(b"")
    rehash(b, "model.onnx")
    with pytest.raises(AscswError, match="model.onnx is empty \\(0 bytes\\): the file was truncated"):
        Segmenter(b, precision="fp32", backend="onnxruntime")
