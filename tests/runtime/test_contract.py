"""The bundle contract: malformed manifests and metadata get one clear message; versions are checked."""
import json
import math
import shutil

import pytest

from ascsw.errors import AscswError
from ascsw.runtime.bundle import Bundle
from ascsw.runtime.contract import (
    FORMAT_VERSION,
    BundleFormatError,
    Manifest,
    ModelMetadata,
    SWSettings,
    parse_version,
    safe_name,
)


@pytest.fixture
def manifest(tiny_bundle):
    return json.loads((tiny_bundle / "manifest.json").read_text())


def rewritten(tiny_bundle, tmp_path, change):
    b = tmp_path / "b"
    shutil.copytree(tiny_bundle, b)
    m = json.loads((b / "manifest.json").read_text())
    result = change(m)  # most changes edit in place; one replaces the whole manifest by a list
    m = result if isinstance(result, list) else m
    (b / "manifest.json").write_text(json.dumps(m))
    return b


def test_the_written_manifest_round_trips(manifest):
    parsed = Manifest.from_dict(manifest)
    assert parsed.format_version == FORMAT_VERSION
    again = Manifest.from_dict(json.loads(json.dumps(parsed.to_dict())))
    assert again == parsed
    assert parsed.metadata.sw_settings == parsed.metadata.sw or parsed.metadata.sw is None


@pytest.mark.parametrize("change, words", [
    (lambda m: [m], "must be a JSON object, got list"),
    (lambda m: m.update(files=list(m["files"])), "`files` must be an object"),
    (lambda m: m["files"]["model.onnx"].pop("size"), "`size` is missing"),
    (lambda m: m["files"]["model.onnx"].update(sha256="xyz"), "`sha256` must be 64 lowercase hex digits"),
    (lambda m: m.update(format_version="3.0"), "format version 3.0 is newer than this ascsw reads (up to 2.x)"),
    (lambda m: m.update(format_version="banana"), "format_version must be"),
    (lambda m: m.update(format="something-else"), "not an ascsw bundle manifest"),
    (lambda m: m.pop("metadata"), "`metadata` is missing"),
    (lambda m: m["metadata"].update(input_size=[0, 224]), "`input_size` must be [height, width], positive multiples of 16"),
    (lambda m: m["metadata"].update(input_size=[100, 100]), "multiples of 16"),
    (lambda m: m["metadata"].update(input_size=[65536, 65536]), "multiples of 16 up to 4096"),
    (lambda m: m["metadata"].update(cable_channel=2), "`cable_channel` must be a channel index below 2"),
    (lambda m: m["metadata"].update(mean=[0.5, 0.5]), "`mean` must be 3 finite numbers"),
    (lambda m: m["metadata"].update(std=[0.2, 0.0, 0.2]), "`std` must be 3 finite numbers > 0"),
    (lambda m: m["metadata"].update(threshold=-1), "`threshold` must be a number in (0, 1)"),
    (lambda m: m["metadata"].update(threshold=float("nan")), "`threshold` must be a number in (0, 1)"),
    (lambda m: m["metadata"].update(mean=[0.4, float("inf"), 0.4]), "`mean` must be 3 finite numbers"),
    (lambda m: m["metadata"].update(colour_order="grb"), "`colour_order` must be one of rgb, bgr"),
    (lambda m: m["metadata"].update(sw={"kernel": [0, 1], "window": 5}), "`kernel` must be [rows, columns]"),
    (lambda m: m["metadata"].update(sw={"window": 0}), "`window` must be an integer >= 1"),
    (lambda m: m["artifacts"][0].update(precision="int4"), "`precision` must be one of fp32, fp16, int8"),
    (lambda m: m["artifacts"][0].update(file="../../x.onnx"), "points outside the bundle"),
    (lambda m: m["artifacts"][0].update(file="/etc/passwd"), "points outside the bundle"),
    (lambda m: m.update(artifacts={"a": 1}), "`artifacts` must be a list"),
    (lambda m: m["artifacts"][0].update(external_data=["weights.bin"]), "uses weights.bin, which is not listed"),
    (lambda m: m.update(graph_cost=[{"flops": "many"}]), "`graph_cost` must be a list of nodes"),
    (lambda m: m.update(profile="tx1"), "profile is 'tx1' in the manifest but 'host' in its metadata"),
    (lambda m: m["source_checkpoint"].update(sha256="0" * 64), "source_checkpoint.sha256 is '000"),
])
def test_malformed_manifests_get_one_message_naming_the_field(tiny_bundle, tmp_path, change, words):
    b = rewritten(tiny_bundle, tmp_path, change)
    with pytest.raises(BundleFormatError) as err:
        Bundle(b)
    assert words in str(err.value) and "manifest.json" in str(err.value)


def test_malformed_manifest_is_one_line_from_every_command(tiny_bundle, tmp_path, capsys):
    from ascsw.cli import bench as bench_cli
    from ascsw.cli import eval as eval_cli
    from ascsw.cli import export as export_cli
    from ascsw.cli import run as run_cli

    b = rewritten(tiny_bundle, tmp_path, lambda m: m["metadata"].update(std=[0, 0, 0]))
    frames = tmp_path / "frames"
    frames.mkdir()
    for argv, main in ((["--verify", str(b)], export_cli.main),
                       (["--bundle", str(b), "--duration", "0.1", "-o", str(tmp_path / "r.md")], bench_cli.main),
                       (["--bundle", str(b), "--data", str(frames)], eval_cli.main),
                       ([str(frames), "--bundle", str(b), "-o", str(tmp_path / "o")], run_cli.main)):
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err


def test_version_rule():
    assert parse_version("2.0", "x") == (2, 0) and parse_version("2.7", "x") == (2, 7)  # newer minor: read
    assert parse_version(1, "x") == (1, 0)  # the first format, an integer: read
    with pytest.raises(BundleFormatError, match="newer than this ascsw reads"):
        parse_version("3.1", "x")
    with pytest.raises(BundleFormatError, match="not one this ascsw can read"):
        parse_version("0.9", "x")


def test_an_older_bundle_is_read(tiny_bundle, tmp_path):
    b = rewritten(tiny_bundle, tmp_path, lambda m: m.update(format_version=1))
    assert Bundle(b).manifest.format_version == (1, 0)


def test_unknown_fields_of_a_newer_minor_are_kept_not_refused(manifest):
    manifest["format_version"] = "2.3"
    manifest["a_field_from_the_future"] = {"x": 1}
    manifest["metadata"]["another"] = 5
    parsed = Manifest.from_dict(manifest)
    assert parsed.extra["a_field_from_the_future"] == {"x": 1} and parsed.metadata.extra["another"] == 5


def test_metadata_validation_directly():
    good = {"architecture": "ascnet", "input_size": [240, 320], "mean": [0.4, 0.4, 0.4], "std": [0.2, 0.2, 0.2],
            "classes": ["background", "cable"], "cable_channel": 1, "threshold": 0.5, "format_version": "2.0"}
    meta = ModelMetadata.from_dict(good)
    assert meta.input_size == (240, 320) and meta.sw is None and meta.sw_settings.window == 55
    assert ModelMetadata.from_dict(meta.to_dict()) == meta
    for bad in ({**good, "classes": []}, {**good, "input_size": [240]}, {**good, "resize": "crop"},
                {**good, "input_size": [240.0, 320]}, {**good, "cable_channel": True}):
        with pytest.raises(BundleFormatError):
            ModelMetadata.from_dict(bad)


def test_sw_settings_validate_and_override():
    s = SWSettings.from_dict({"kernel": [2, 1], "window": 15, "tolerance": 10, "match_distance": 160.0})
    assert s.replace(window=25).window == 25 and s.replace(window=25).kernel == (2, 1)
    for bad in ({"match_distance": -1}, {"match_distance": math.nan}, {"connectivity": 6}, {"morph": "open"},
                {"tolerance": -1}, {"window": 2.5}):
        with pytest.raises(BundleFormatError):
            SWSettings.from_dict(bad)
    with pytest.raises(BundleFormatError):
        s.replace(window=0)


@pytest.mark.parametrize("name", ["../x", "/abs", "a/../../b", "C:\\x", "a\\b", "", "./a"])
def test_unsafe_names_are_refused(name):
    with pytest.raises(BundleFormatError):
        safe_name(name, "test")


def test_checkpoint_config_is_validated_like_bundle_metadata():
    from ascsw.models.config import ModelConfig

    ok = ModelConfig.from_dict({"architecture": "ascnet"})
    assert ok.input_size == (224, 224) and ok.std == (0.229, 0.224, 0.225)
    with pytest.raises(AscswError, match="std"):
        ModelConfig.from_dict({"architecture": "ascnet", "std": [0, 0, 0]})
    with pytest.raises(AscswError, match="needs an object with `architecture`"):
        ModelConfig.from_dict(["ascnet"])


@pytest.mark.parametrize("change, words", [
    # the case: the fp32 file listed a second time, labelled int8 (describe() said "model.onnx (int8)")
    (lambda m: m["artifacts"].append({**m["artifacts"][0], "precision": "int8"}), "lists model.onnx as 2 artifacts"),
    (lambda m: m["artifacts"].append({**m["artifacts"][0]}), "lists model.onnx as 2 artifacts"),
    (lambda m: m["artifacts"].append({**next(a for a in m["artifacts"] if a["precision"] == "int8"),
                                      "file": "model.onnx.copy"}) or m["files"].update(
        {"model.onnx.copy": m["files"]["model.onnx"]}), "two onnx/int8 artifacts"),
    (lambda m: m["artifacts"][0].update(external_data=["model.int8.onnx"]), "is also an artifact"),
    (lambda m: m["artifacts"][0].update(external_data=["parity/reference.npz", "parity/reference.npz"]),
     "twice"),
])
def test_one_file_is_one_artifact(tiny_bundle, tmp_path, change, words):
    b = rewritten(tiny_bundle, tmp_path, change)
    with pytest.raises(BundleFormatError) as err:
        Bundle(b)
    assert words in str(err.value) and "manifest.json" in str(err.value)


def test_an_artifact_whose_embedded_precision_disagrees_with_its_label_is_refused(tiny_bundle, tmp_path, capsys):
    """Relabelling alone (the fp32 file as the only int8 entry) is caught by what the file itself says."""
    from ascsw.cli import export as export_cli
    from ascsw.runtime import Segmenter

    def relabel(m):
        m["artifacts"] = [a for a in m["artifacts"] if a["precision"] != "int8"]
        next(a for a in m["artifacts"] if a["file"] == "model.onnx")["precision"] = "int8"

    b = rewritten(tiny_bundle, tmp_path, relabel)
    with pytest.raises(AscswError, match="says fp32"):
        Segmenter(b, precision="int8", backend="onnxruntime")
    assert export_cli.main(["--verify", str(b)]) == 1
    assert "says fp32" in capsys.readouterr().err
