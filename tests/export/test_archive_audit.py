"""TorchScript and torch.export archives are refused unless they hold what an ascsw export writes
(export/archive_audit.py). The two attacks through ATen's from_file are first shown to overwrite a file when the
archive is loaded and run unguarded, so that the refusal is of a real attack."""
import io
import json
import re

import pytest

torch = pytest.importorskip("torch")

from ascsw.errors import AscswError  # noqa: E402
from ascsw.export.archive_audit import TENSOR_OPERATORS, check_pt2_archive, check_torchscript_archive  # noqa: E402
from ascsw.export.torch_artifacts import load, save_torch_export, save_torchscript  # noqa: E402
from ascsw.models import create_model, list_models  # noqa: E402
from tests.conftest import TINY  # noqa: E402
from tests.export.crafted import rewritten  # noqa: E402

ORIGINAL = b"a file the model must not touch\n"


def operators_in(archive: bytes) -> set:
    """The ATen operators an archive's program calls, read without the checker: TorchScript code's torch.NAME
    calls, the exported graph's node targets."""
    import zipfile

    z = zipfile.ZipFile(io.BytesIO(archive))
    found = set()
    for entry in z.namelist():
        if entry.endswith(".py"):
            found |= set(re.findall(r"\btorch\.(\w+)\(", z.read(entry).decode()))
        if entry.endswith("models/model.json"):
            nodes = json.loads(z.read(entry))["graph_module"]["graph"]["nodes"]
            found |= {n["target"].split(".")[3] for n in nodes}
    return found


def test_every_architecture_passes_and_uses_every_allowed_operator(tmp_path):
    """TENSOR_OPERATORS is what the networks are made of: each architecture's two archives pass, and each allowed
    operator is used by one of them, so none is kept for nothing."""
    used = set()
    for name in list_models():
        torch.manual_seed(0)
        model = create_model(name, **TINY)
        ts, pt2 = tmp_path / f"{name}.ts", tmp_path / f"{name}.pt2"
        save_torchscript(model, ts, (64, 96), {})
        save_torch_export(model, pt2, (64, 96), {})
        check_torchscript_archive(ts.read_bytes(), str(ts))
        check_pt2_archive(pt2.read_bytes(), str(pt2))
        used |= operators_in(ts.read_bytes()) | operators_in(pt2.read_bytes())
    assert used == TENSOR_OPERATORS


def code_edit(edit):
    """A change to the TorchScript archive's code, its stale debug source ranges dropped (they are optional)."""
    def change(records):
        code = next(k for k in records if k.endswith(".py"))
        records[code] = edit(records[code].decode()).encode()
        del records[code + ".debug_pkl"]
    return change


def before_return(lines):
    """Statements added to forward just before it returns, and the returned value given to ``returned``."""
    def edit(source):
        m = re.search(r"\n( +)return (\w+)\n", source)
        indent, out = m.groups()
        body = "".join(f"\n{indent}{line}" for line in lines(out))
        return source[:m.start()] + body + "\n" + source[m.end():]
    return edit


def writes_through_from_file(victim):
    """from_file maps the victim shared; filling the tensor writes the file, and the output depends on it so that
    nothing is optimised away."""
    return code_edit(before_return(lambda out: [
        f"_v = torch.from_file({str(victim)!r}, True, 8, dtype=0)", "_w = torch.fill_(_v, 67)",
        f"return torch.add({out}, torch.sum(_w))"]))


def test_a_torchscript_that_writes_a_file_through_from_file_is_refused(tiny_bundle, tmp_path):
    victim = tmp_path / "victim"
    victim.write_bytes(ORIGINAL)
    data = rewritten((tiny_bundle / "model.ts").read_bytes(), writes_through_from_file(victim), tmp_path / "m.ts")
    torch.jit.load(io.BytesIO(data))(torch.zeros(1, 3, 224, 224))  # unguarded
    assert victim.read_bytes() != ORIGINAL, "the crafted archive is not an attack: the test proves nothing"
    victim.write_bytes(ORIGINAL)
    with pytest.raises(AscswError, match=re.escape("its program calls 'torch.from_file'")):
        load("torchscript", data, "model.ts")
    assert victim.read_bytes() == ORIGINAL


def test_a_pt2_that_writes_a_file_through_from_file_is_refused(tmp_path):
    victim, path = tmp_path / "victim", tmp_path / "m.pt2"
    victim.write_bytes(ORIGINAL)

    class Writes(torch.nn.Module):
        def forward(self, x):
            t = torch.from_file(str(victim), shared=True, size=8, dtype=torch.uint8)
            t.fill_(66)
            return x + t.sum()

    def meta(filename, shared=None, size=0, *, dtype=None, layout=None, device=None, pin_memory=None):
        return torch.empty(size, dtype=dtype, device="meta")

    tamperer = torch.library.Library("aten", "IMPL")  # a Meta kernel, so that torch.export can trace from_file
    try:
        tamperer.impl("from_file", meta, "Meta")
        torch.export.save(torch.export.export(Writes(), (torch.zeros(1),)), str(path))
    finally:
        tamperer._destroy()
    assert victim.read_bytes() == ORIGINAL  # tracing ran on meta tensors
    torch.export.load(str(path)).module()(torch.zeros(1))  # unguarded
    assert victim.read_bytes() != ORIGINAL, "the crafted archive is not an attack: the test proves nothing"
    victim.write_bytes(ORIGINAL)
    with pytest.raises(AscswError, match=re.escape("its program calls 'torch.ops.aten.from_file.default'")):
        load("torch_export", path.read_bytes(), "model.pt2")
    assert victim.read_bytes() == ORIGINAL


def replace_global(records):
    records["data.pkl"] = re.sub(rb"c__torch__[^\n]*\n[^\n]*\n", b"cos\nsystem\n", records["data.pkl"], count=1)


@pytest.mark.parametrize("change, says", [
    # a method on a tensor rather than an operator: as_strided and set_ address raw storage
    (code_edit(before_return(lambda out: [f"_v = {out}.as_strided([1], [1])", f"return {out}"])),
     re.compile(r"a call of \w+\.as_strided")),
    # TorchScript runs __setstate__ while loading
    (code_edit(lambda s: s + "  def __setstate__(self, state):\n    return None\n"), "a method '__setstate__'"),
    (code_edit(lambda s: "import os\n" + s), "Import syntax"),
    (code_edit(before_return(lambda out: ["_v = print", f"return {out}"])), "a name 'print' it does not define"),
    (code_edit(before_return(lambda out: ["_v = torch.ops", f"return {out}"])), "the attribute torch.ops"),
    (replace_global, "data.pkl names the global 'os system'"),
    (lambda records: records.update({"data/libpayload.so": b"\x7fELF"}), "it holds"),
])
def test_a_torchscript_with_what_a_frozen_trace_never_has_is_refused(tiny_bundle, tmp_path, change, says):
    data = rewritten((tiny_bundle / "model.ts").read_bytes(), change, tmp_path / "m.ts")
    with pytest.raises(AscswError, match=says if isinstance(says, re.Pattern) else re.escape(says)):
        load("torchscript", data, "model.ts")


def test_the_code_edits_keep_an_otherwise_untouched_archive_loadable(tiny_bundle, tmp_path):
    """The crafted archives differ from the export's only in what each test adds."""
    original = (tiny_bundle / "model.ts").read_bytes()
    data = rewritten(original, code_edit(before_return(lambda out: [f"return {out}"])), tmp_path / "m.ts")
    x = torch.randn(1, 3, 224, 224)
    with torch.no_grad():
        torch.testing.assert_close(load("torchscript", data)[0](x), load("torchscript", original)[0](x),
                                   rtol=0, atol=0)


def test_a_damaged_torchscript_is_one_message(tiny_bundle):
    with pytest.raises(AscswError, match="not a readable TorchScript archive"):
        load("torchscript", (tiny_bundle / "model.ts").read_bytes()[:1000], "model.ts")


def test_a_constant_record_shorter_than_its_storage_is_refused(tiny_bundle, tmp_path):
    """TorchScript maps the storage constants.pkl declares over the record without comparing sizes: the weights
    are then read (and can be written) past the record's end (a helper's adversarial pass read heap pointers
    out of them, and crashed the process)."""
    def cut(records):
        records["constants/0"] = records["constants/0"][:4]

    data = rewritten((tiny_bundle / "model.ts").read_bytes(), cut, tmp_path / "m.ts")
    torch.jit.load(io.BytesIO(data))  # unguarded, torch loads it without a word (its forward is not run here)
    with pytest.raises(AscswError, match=r"constants\.pkl declares a FloatStorage of \d+ elements in constants/0, "
                                         r"which holds 4 bytes"):
        load("torchscript", data, "model.ts")


def test_torch_never_reads_the_debug_source_ranges(tiny_bundle, tmp_path):
    """TorchScript reads them unchecked when a forward fails (a crafted index crashed the process); they serve only
    error messages, so the loader leaves them out of what torch opens."""
    import pickle

    def change(records):
        code = next(k for k in records if k.endswith(".py"))
        records[code] = before_return(lambda out: [f"return torch.add({out}, torch.size(x, 9))"])(
            records[code].decode()).encode()  # a forward that always fails
        records[code + ".debug_pkl"] = pickle.dumps((0, ((1, 2), 3, 4)), protocol=2)  # not source ranges

    data = rewritten((tiny_bundle / "model.ts").read_bytes(), change, tmp_path / "m.ts")
    with pytest.raises(RuntimeError, match="INTERNAL ASSERT FAILED"):  # unguarded: torch read the ranges
        torch.jit.load(io.BytesIO(data))(torch.zeros(1, 3, 224, 224))
    module, _ = load("torchscript", data, "model.ts")
    with pytest.raises(RuntimeError, match="Dimension out of range"):
        module(torch.zeros(1, 3, 224, 224))


def two_archives_in_one(front: bytes, back: bytes) -> bytes:
    """``front``'s entries, then ``back``'s (the same layout) and back's end record only. Python's zipfile takes
    the bytes before the entries its end record places as a prefix and reads ``back``; torch's reader does not
    shift, and reads ``front``'s entries at the same offsets."""
    assert len(front) == len(back)
    end = back.rindex(b"PK\x05\x06")
    return front[:end] + back[:end] + back[end:]


def test_two_archives_in_one_file_are_refused(tiny_bundle, tmp_path):
    """A helper's adversarial pass: zipfile checked a genuine archive while torch loaded another from the same
    file. Here the one torch loads overwrites a file through from_file."""
    import zipfile

    victim = tmp_path / "victim"
    victim.write_bytes(ORIGINAL)
    original = (tiny_bundle / "model.ts").read_bytes()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()  # one archive name (the writer names the root after the file), so one layout
    evil = rewritten(original, writes_through_from_file(victim), tmp_path / "a" / "m.ts")
    size = len(zipfile.ZipFile(io.BytesIO(evil)).read(next(n for n in zipfile.ZipFile(io.BytesIO(evil)).namelist()
                                                           if n.endswith(".py"))))

    def padded(records):  # the genuine code, padded with a comment to the evil code's length
        code = next(k for k in records if k.endswith(".py"))
        records[code] += b"\n#" + b"x" * (size - len(records[code]) - 2)
        del records[code + ".debug_pkl"]

    genuine = rewritten(original, padded, tmp_path / "b" / "m.ts")
    data = two_archives_in_one(evil, genuine)
    seen = zipfile.ZipFile(io.BytesIO(data))
    assert b"from_file" not in b"".join(seen.read(n) for n in seen.namelist() if n.endswith(".py"))
    torch.jit.load(io.BytesIO(data))(torch.zeros(1, 3, 224, 224))  # unguarded: torch reads the other archive
    assert victim.read_bytes() != ORIGINAL, "the crafted file is not an attack: the test proves nothing"
    victim.write_bytes(ORIGINAL)
    with pytest.raises(AscswError, match="bytes come before its first entry"):
        load("torchscript", data, "model.ts")
    assert victim.read_bytes() == ORIGINAL


def test_an_archive_that_would_inflate_far_past_its_size_is_refused():
    """Stored entries are bounded by the file; compressed ones (torch compresses only code) by a cap."""
    import zipfile

    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_DEFLATED) as archive:
        archive.writestr("m/code/__torch__/m.py", b"#" * (100 << 20))
    assert len(out.getvalue()) < 1 << 20
    for check in (check_torchscript_archive, check_pt2_archive):
        with pytest.raises(AscswError, match="would inflate to 100 MB"):
            check(out.getvalue(), "model")


class FloatStorage:
    """An archive's own class named like a storage type (a review's second route around the size check)."""


def storage_pickle(kind):
    """A pickle of one storage whose persistent id names ``kind`` as its type: torch reads any global there as an
    element type, so a non-storage global must not size the record as 0 bytes an element."""
    import pickle

    marker = object()

    class Pickler(pickle.Pickler):
        def persistent_id(self, obj):
            return ("storage", kind, "0", "cpu", 1 << 20) if obj is marker else None

    out = io.BytesIO()
    Pickler(out, protocol=2).dump((marker,))
    return out.getvalue()


@pytest.mark.parametrize("kind, classes", [(__import__("collections").OrderedDict, set()),
                                           (FloatStorage, {f"{__name__} FloatStorage"})])
def test_a_storage_typed_by_another_global_is_refused(kind, classes):
    from ascsw.export.archive_audit import _check_storages

    with pytest.raises(AscswError, match="a persistent id .* that is not a storage"):
        _check_storages(storage_pickle(kind), classes, {"constants/0": b""}, "constants", "model.ts", "constants.pkl")
    # the control: a real storage type passes at its size, and is refused on an empty record
    real = storage_pickle(torch.FloatStorage)
    _check_storages(real, set(), {"constants/0": bytes(4 << 20)}, "constants", "model.ts", "constants.pkl")
    with pytest.raises(AscswError, match="declares a FloatStorage of 1048576 elements in constants/0, which holds 0"):
        _check_storages(real, set(), {"constants/0": b""}, "constants", "model.ts", "constants.pkl")
