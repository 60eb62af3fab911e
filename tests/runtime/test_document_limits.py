"""Every JSON and TOML document is parsed with limits on nesting and size: a document nested 100,000 levels deep
(a RecursionError traceback in all four places the issue names) or larger than its kind may be is one message
naming the file, and a stored result that cannot be read is redone rather than crashing the run."""
import json
import shutil
import struct

import pytest

from ascsw.errors import AscswError

DEEP = 100_000


def deep_json(depth=DEEP):
    return "[" * depth + "]" * depth


def deep_object(depth=DEEP):
    return '{"a":' * depth + "1" + "}" * depth


def one_line_error(main, argv, capsys, rc=1):
    got = main(argv)
    err = capsys.readouterr().err
    assert got == rc and "Traceback" not in err and "RecursionError" not in err, err
    assert len(err.strip().splitlines()) == 1, err
    return err


def test_the_limited_parsers_directly():
    from ascsw.runtime.documents import MAX_DEPTH, load_json, load_toml

    assert load_json('{"a": [1, {"b": "[[[[[[[["}]}', "x") == {"a": [1, {"b": "[[[[[[[["}]}
    assert load_json("[" * MAX_DEPTH + "]" * MAX_DEPTH, "x") is not None  # the limit itself is allowed
    for text in (deep_json(), deep_object(), "[" * (MAX_DEPTH + 1) + "]" * (MAX_DEPTH + 1), "[" * DEEP):
        with pytest.raises(AscswError, match="nested"):
            load_json(text, "doc.json")
    with pytest.raises(AscswError, match="duplicate key 'a'"):
        load_json('{"a": 1, "a": 2}', "doc.json")
    with pytest.raises(AscswError, match="larger than"):
        load_json("[" + "0," * 600 + "0]", "doc.json", max_bytes=1000)
    assert load_toml('a = "[[[[[["\n[t]\nb = [[1], [2]]\n', "p.toml") == {"a": "[[[[[[", "t": {"b": [[1], [2]]}}
    for text in ("a = " + "[" * DEEP + "]" * DEEP, "a = " + "{b = " * DEEP + "1" + "}" * DEEP,
                 "a" + ".a" * DEEP + " = 1", "[" + ".".join(["t"] * DEEP) + "]\nx = 1"):
        with pytest.raises(AscswError, match="nested"):
            load_toml(text, "p.toml")


def test_a_deep_manifest_is_one_message_from_every_command(tiny_bundle, tmp_path, capsys):
    from ascsw.cli import bench as bench_cli
    from ascsw.cli import eval as eval_cli
    from ascsw.cli import export as export_cli
    from ascsw.cli import run as run_cli

    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    m = json.loads((b / "manifest.json").read_text())
    (b / "manifest.json").write_text(json.dumps(m)[:-1] + ', "x": ' + deep_json() + "}")
    from ascsw.data.io import write_oblique

    write_oblique(tmp_path / "seqs", 1, 1, seed=3, width=160, height=120)
    frames = tmp_path / "seqs" / "seq_000"
    for argv, main in ((["--verify", str(b)], export_cli.main),
                       (["--bundle", str(b), "--duration", "0.1", "-o", str(tmp_path / "r.md")], bench_cli.main),
                       (["--bundle", str(b), "--data", str(frames)], eval_cli.main),
                       ([str(frames), "--bundle", str(b), "-o", str(tmp_path / "o")], run_cli.main)):
        err = one_line_error(main, argv, capsys)
        assert "manifest.json" in err and "nested" in err


def test_an_oversized_manifest_is_refused_before_parsing(tiny_bundle, tmp_path):
    from ascsw.runtime.bundle import Bundle
    from ascsw.runtime.documents import MAX_MANIFEST_BYTES

    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    m = json.loads((b / "manifest.json").read_text())
    m["padding"] = "x" * (MAX_MANIFEST_BYTES + 10)
    (b / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(AscswError, match="manifest.json.*larger than"):
        Bundle(b)


def test_a_deep_sequence_json_is_one_message(tmp_path, tiny_bundle, capsys):
    from ascsw.cli import run as run_cli
    from ascsw.data.io import write_oblique

    seqs = tmp_path / "s"
    write_oblique(seqs, 1, 2, seed=3, width=160, height=120)
    meta = seqs / "seq_000" / "sequence.json"
    meta.write_text(meta.read_text()[:-2] + ', "x": ' + deep_object() + "}")
    err = one_line_error(run_cli.main, [str(seqs / "seq_000"), "--bundle", str(tiny_bundle), "-o",
                                        str(tmp_path / "o"), "-q"], capsys)
    assert "sequence.json" in err and "nested" in err and not (tmp_path / "o").exists()


def test_a_deep_profile_is_one_message(tmp_path, capsys):
    from ascsw.cli import bench as bench_cli
    from ascsw.profiles import PROFILE_DIR

    p = tmp_path / "deep.toml"
    p.write_text((PROFILE_DIR / "orin-nano.toml").read_text() + "\n[extra]\nx = " + "[" * DEEP + "]" * DEEP + "\n")
    err = one_line_error(bench_cli.main, ["--profile", str(p), "-o", str(tmp_path / "r.md")], capsys)
    assert "deep.toml" in err and "nested" in err


def test_a_deep_stored_corpus_result_is_redone_not_a_crash(tmp_path):
    from ascsw.corpus.jobs import _load_done

    d = tmp_path / "recordings"
    d.mkdir()
    (d / "a.json").write_text(deep_json())
    (d / "b.json").write_text(json.dumps({"job_key": "k", "ok": True, "recording": "/r/b"}))
    assert list(_load_done(d, "k")) == ["/r/b"]


def test_a_deep_eval_json_and_operating_points_and_onnx_metadata(tmp_path, capsys):
    from ascsw.checkpoint import operating_points
    from ascsw.cli import bench as bench_cli
    from ascsw.runtime.segmenter import read_onnx_metadata

    ev = tmp_path / "eval.json"
    ev.write_text(deep_json())
    err = one_line_error(bench_cli.main, ["--eval-json", str(ev), "--duration", "0.1", "-o", str(tmp_path / "r.md")],
                         capsys)
    assert "eval.json" in err and "nested" in err
    ckpt = tmp_path / "c.safetensors"
    (tmp_path / "c.operating_points.json").write_text(deep_object())
    with pytest.raises(AscswError, match="nested"):
        operating_points(ckpt)
    pytest.importorskip("onnx")
    from onnx import helper

    g = helper.make_graph([], "g", [], [])
    model = helper.make_model(g)
    helper.set_model_props(model, {"ascsw": deep_object()})
    with pytest.raises(AscswError, match="nested"):
        read_onnx_metadata(model.SerializeToString(), "m.onnx")


def test_a_deep_or_oversized_safetensors_header_is_one_message(tmp_path):
    pytest.importorskip("safetensors")
    from ascsw.weights import read_state_dict

    path = tmp_path / "c.safetensors"
    h = ('{"__metadata__": {"x": ' + deep_json() + '}}').encode()
    path.write_bytes(struct.pack("<Q", len(h)) + h)
    with pytest.raises(AscswError, match="nested"):
        read_state_dict(path)
    meta = {"__metadata__": {"format": "ascsw-checkpoint", "ascsw": deep_object()},
            "w": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}}
    h = json.dumps(meta).encode()
    path.write_bytes(struct.pack("<Q", len(h)) + h + b"\x00" * 4)
    with pytest.raises(AscswError, match="nested"):
        read_state_dict(path)
