"""A .pt2 artifact is refused before torch.export.load could run code from it (export/torch_artifacts.py).

A bundle's hashes say only that the files are the ones its manifest lists; a manifest rewritten with the file
passes them, so loading must not be where a crafted file runs. Each crafted archive is first shown to run its
payload when torch.export.load opens it unguarded, so that the refusal is of a real attack."""
import io
import json
import re
import zipfile
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from ascsw.errors import AscswError  # noqa: E402
from ascsw.export.torch_artifacts import load  # noqa: E402
from tests.export.crafted import Touch, rewritten  # noqa: E402


def pickled_weight(marker: Path):
    def change(records):
        config = json.loads(records["data/weights/model_weights_config.json"])
        meta = next(iter(config["config"].values()))
        meta["use_pickle"] = True
        buf = io.BytesIO()
        torch.save(Touch(marker), buf)
        records["data/weights/" + meta["path_name"]] = buf.getvalue()
        records["data/weights/model_weights_config.json"] = json.dumps(config).encode()
    return change


def pickled_example_inputs(marker: Path):
    def change(records):
        buf = io.BytesIO()
        torch.save(Touch(marker), buf)
        records["data/sample_inputs/model.pt"] = buf.getvalue()
    return change


def symbolic_size(marker: Path):
    """A tensor size made a symbolic expression: torch.export.load hands it to sympy.sympify, an eval."""
    def change(records):
        program = json.loads(records["models/model.json"])
        value = next(iter(program["graph_module"]["graph"]["tensor_values"].values()))
        value["sizes"][0] = {"as_expr": {"expr_str": f"__import__('pathlib').Path({str(marker)!r}).touch() or 1",
                                         "hint": {"as_int": 1}}}
        records["models/model.json"] = json.dumps(program).encode()
    return change


def graph_edit(edit):
    def change(records):
        program = json.loads(records["models/model.json"])
        edit(program)
        records["models/model.json"] = json.dumps(program).encode()
    return change


def runs_when_opened_unguarded(data: bytes, marker: Path) -> bool:
    try:
        torch.export.load(io.BytesIO(data))
    except Exception:
        pass  # the payload runs before the archive fails to make a program
    ran = marker.exists()
    marker.unlink(missing_ok=True)
    return ran


@pytest.mark.parametrize("craft, says", [(pickled_weight, "stored as a pickle"),
                                         (pickled_example_inputs, "example inputs hold Python objects"),
                                         (symbolic_size, "its graph has symbolic values (as_expr)")])
def test_a_pt2_that_would_unpickle_code_is_refused_and_the_code_never_runs(tiny_bundle, tmp_path, craft, says):
    marker = tmp_path / "ran"
    data = rewritten((tiny_bundle / "model.pt2").read_bytes(), craft(marker), tmp_path / "model.pt2")
    assert runs_when_opened_unguarded(data, marker), "the crafted archive is not an attack: the test proves nothing"
    with pytest.raises(AscswError, match=re.escape(says)):
        load("torch_export", data, "model.pt2")
    assert not marker.exists()


def test_a_pt2_with_entries_an_export_never_writes_is_refused(tiny_bundle, tmp_path):
    data = rewritten((tiny_bundle / "model.pt2").read_bytes(),
                     lambda records: records.update({"data/aotinductor/model/model.so": b"\x7fELF"}),
                     tmp_path / "model.pt2")
    with pytest.raises(AscswError, match="data/aotinductor/model/model.so"):
        load("torch_export", data, "model.pt2")


@pytest.mark.parametrize("edit, says", [
    # resolved by attribute from the torch module and called on the forward pass
    (lambda p: p["graph_module"]["graph"]["nodes"][0].update(target="torch.serialization.os.system"),
     "its program calls 'torch.serialization.os.system', which is not one of the tensor operators"),
    (lambda p: p.update(guards_code=["__import__('os')"]), "symbolic shapes or guards"),
])
def test_a_pt2_whose_graph_torch_would_evaluate_is_refused(tiny_bundle, tmp_path, edit, says):
    data = rewritten((tiny_bundle / "model.pt2").read_bytes(), graph_edit(edit), tmp_path / "model.pt2")
    with pytest.raises(AscswError, match=re.escape(says)):
        load("torch_export", data, "model.pt2")


def test_a_pt2_with_a_duplicated_entry_is_refused(tiny_bundle, tmp_path):
    """Which copy torch's own archive reader takes need not be the one that was checked."""
    original = zipfile.ZipFile(io.BytesIO((tiny_bundle / "model.pt2").read_bytes()))
    graph = next(n for n in original.namelist() if n.endswith("models/model.json"))
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w") as archive, pytest.warns(UserWarning, match="Duplicate name"):
        for n in original.namelist():
            archive.writestr(n, original.read(n))
        archive.writestr(graph, original.read(graph))
    with pytest.raises(AscswError, match="duplicated"):
        load("torch_export", out.getvalue(), "model.pt2")


def test_the_rewriter_keeps_an_untouched_archive_loadable(tiny_bundle, tmp_path):
    """The crafted archives differ from the export's only in what each test changes."""
    original = (tiny_bundle / "model.pt2").read_bytes()
    data = rewritten(original, lambda records: None, tmp_path / "model.pt2")
    module, meta = load("torch_export", data)
    assert meta["architecture"] == "ascnet"
    x = torch.randn(1, 3, 224, 224)
    with torch.no_grad():
        torch.testing.assert_close(module(x), load("torch_export", original)[0](x), rtol=0, atol=0)


def test_a_damaged_pt2_is_one_message(tiny_bundle):
    with pytest.raises(AscswError, match="not a readable torch.export archive"):
        load("torch_export", (tiny_bundle / "model.pt2").read_bytes()[:1000], "model.pt2")
