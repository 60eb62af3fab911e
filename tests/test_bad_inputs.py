"""Each malformed input named in the hardening issue gets one message naming the file or field."""
import json
import struct

import numpy as np
import pytest

from ascsw.errors import AscswError


def write_safetensors(path, ascsw_meta):
    header = {"__metadata__": {"format": "ascsw-checkpoint", "ascsw": ascsw_meta},
              "w": {"dtype": "F32", "shape": [1], "data_offsets": [0, 4]}}
    h = json.dumps(header).encode()
    path.write_bytes(struct.pack("<Q", len(h)) + h + b"\x00" * 4)


@pytest.mark.parametrize("meta, words", [
    (json.dumps(["not", "an", "object"]), "is a list, not an object"),
    (json.dumps({"format": "ascsw-checkpoint", "format_version": 1}), "has no `config` object"),
    ("{not json", "not valid JSON"),
    # an adversarial pass: int() of these had been a ValueError / TypeError traceback in every command
    (json.dumps({"format": "ascsw-checkpoint", "format_version": "abc", "config": {}}), "'abc', not an integer"),
    (json.dumps({"format": "ascsw-checkpoint", "format_version": [1], "config": {}}), r"\[1\], not an integer"),
    # checked like a bundle's metadata, but named as the checkpoint's, with a checkpoint's fix
    (json.dumps({"format": "ascsw-checkpoint", "format_version": 1, "config": {"architecture": "ascnet", "mean": "x"}}),
     r"c\.safetensors: its config: `mean` must be 3 finite numbers, got 'x'; the file was edited or damaged: use the "
     r"checkpoint as ascsw-train"),
    (json.dumps({"format": "ascsw-checkpoint", "format_version": 1,
                 "config": {"architecture": "ascnet", "sw": {"kernel": [3, 3], "window": 0, "tolerance": 2}}}),
     r"its config\.sw: `window` must be .*; the file was edited or damaged"),
    (json.dumps({"format": "ascsw-checkpoint", "format_version": 1, "config": {"architecture": "ascnet", "sw": 5}}),
     r"its config\.sw: must be a JSON object, got int; the file was edited or damaged"),
])
def test_checkpoint_metadata_that_is_not_usable(tmp_path, meta, words):
    pytest.importorskip("safetensors")
    from ascsw import checkpoint

    path = tmp_path / "c.safetensors"
    write_safetensors(path, meta)
    with pytest.raises(AscswError, match=words) as refused:
        checkpoint.load(path)
    assert "re-export the bundle" not in str(refused.value)


@pytest.mark.parametrize("change, words", [
    (lambda t: t.replace("schema = 1", "schema = 99"), "schema 99 is not the one this ascsw reads (1); upgrade ascsw"),
    (lambda t: t.replace("peak_fp32_tflops = { value = 2.09", "peak_fp32_tflops = { value = -2.09"),
     "hardware.peak_fp32_tflops must be a finite number >= 0"),
    (lambda t: t.replace("max_onnx_opset = 20", "max_onnx_opset = 99"), "outside what the exporter can write (11..20)"),
    (lambda t: t.replace("budget_ms = 30.0", "budget_ms = 0"), "deployment.budget_ms"),
])
def test_profiles_that_would_fail_late_fail_first(tmp_path, change, words):
    from ascsw.profiles import PROFILE_DIR, load_profile

    path = tmp_path / "p.toml"
    path.write_text(change((PROFILE_DIR / "orin-nano.toml").read_text()))
    with pytest.raises(AscswError, match=words.replace("(", r"\(").replace(")", r"\)")):
        load_profile(str(path))


def test_filter_and_projector_refuse_what_they_cannot_use():
    from ascsw.runtime import DepthProjector, SlidingWindowFilter

    with pytest.raises(AscswError, match="non-empty 2-D mask"):
        SlidingWindowFilter().update(np.zeros((0, 0), np.uint8))
    proj = DepthProjector(100, 100, 8, 6)
    with pytest.raises(AscswError, match="the mask must be a non-empty 2-D image"):
        proj.project(np.zeros((12, 16, 3), np.uint8), np.zeros((12, 16), np.uint16))
    # a wrong depth dtype is refused even when the mask has no cable pixel (it used to pass silently then)
    with pytest.raises(AscswError, match="depth dtype int32 unsupported"):
        proj.project(np.zeros((12, 16), np.uint8), np.zeros((12, 16), np.int32))
    with pytest.raises(AscswError, match="match_distance must be a finite number"):
        SlidingWindowFilter(match_distance=float("nan"))


def test_sw_overrides_are_validated_like_a_file():
    from ascsw.runtime.contract import PAPER_SW

    with pytest.raises(AscswError, match="`window` must be an integer >= 1"):
        PAPER_SW.replace(window=0)
    assert PAPER_SW.replace(window=25).window == 25


@pytest.mark.parametrize("change, words", [
    (lambda t: t.replace("intra_op_threads = 6", "intra_op_threads = 100000"), "from 1 to 256"),
    (lambda t: t.replace("duration_s = 3.0", "duration_s = 1e9"), "protocol.duration_s must be at most 3600"),
    (lambda t: t.replace("min_iterations = 10", "min_iterations = 1e12"), "protocol.min_iterations must be at most"),
])
def test_profile_numbers_that_create_resources_are_bounded_above(tmp_path, change, words):
    """The same rule as the command-line options: a profile's threads and measurement lengths are resources."""
    from ascsw.profiles import PROFILE_DIR, load_profile

    path = tmp_path / "p.toml"
    text = (PROFILE_DIR / "orin-nano.toml").read_text()
    assert change(text) != text
    path.write_text(change(text))
    with pytest.raises(AscswError, match=words):
        load_profile(str(path))


@pytest.mark.parametrize("fps", [1e-300, 1e-9, 1e9, float("nan")])
def test_a_sequence_json_frame_rate_outside_camera_rates_is_one_message(tmp_path, fps):
    import json

    from ascsw.runtime.io.sources import read_sequence_json

    path = tmp_path / "sequence.json"
    path.write_text(json.dumps({"fps": fps}))
    with pytest.raises(AscswError, match="`fps` must be a number from 0.01 to 10000"):
        read_sequence_json(path)


@pytest.mark.parametrize("kind", ["fifo", "folder"])
def test_an_input_file_that_is_a_pipe_or_a_folder_is_said_for_what_it_is(tmp_path, kind, capsys):
    """The re-check: a FIFO checkpoint, profile or --eval-json was reported as "does not exist"."""
    import os

    from ascsw.cli import bench as bench_cli
    from ascsw.profiles import load_profile
    from ascsw.weights import read_state_dict

    def odd(name):
        path = tmp_path / name
        os.mkfifo(path) if kind == "fifo" else path.mkdir()
        return path

    words = "is a named pipe, not a regular file" if kind == "fifo" else "is a folder, not a regular file"
    with pytest.raises(AscswError, match=words) as err:
        read_state_dict(odd("c.safetensors"))
    assert "checkpoint" in str(err.value)
    with pytest.raises(AscswError, match=words) as err:
        load_profile(str(odd("p.toml")))
    assert "profile" in str(err.value)
    assert bench_cli.main(["--eval-json", str(odd("e.json")), "-o", str(tmp_path / "r"), "-q"]) == 1
    err = capsys.readouterr().err
    assert "--eval-json" in err and words in err and "does not exist" not in err, err


def test_a_sequence_json_larger_than_its_content_needs_is_refused_naming_it_and_the_cap(tmp_path):
    """The re-check: a 231 MB sequence.json (33M floats in an extra key) was accepted under the 256 MB cap of any
    JSON document and took 1.8 GB to parse; a sequence.json holds intrinsics and per-frame stamps and poses."""
    import json

    from ascsw.runtime.io.sources import read_sequence_json
    from ascsw.runtime.limits import MAX_SEQUENCE_JSON_BYTES

    assert MAX_SEQUENCE_JSON_BYTES <= 32 << 20
    path = tmp_path / "sequence.json"
    path.write_text(json.dumps({"fps": 30, "pad": "x" * (MAX_SEQUENCE_JSON_BYTES + 1)}))
    with pytest.raises(AscswError, match=f"{path}.*larger than the {MAX_SEQUENCE_JSON_BYTES >> 20} MiB a sequence.json"):
        read_sequence_json(path)
    # what ascsw-data writes for 70,000 frames (a stamp and a pose each) fits
    frame = {"file": "000000.png", "stamp": 0.0, "pose": {"position": [0.1] * 3, "rotation": [[0.123456789] * 3] * 3,
                                                          "height_m": 0.25025213242665656, "pitch_deg": 56.13751464747,
                                                          "yaw_deg": 29.036756808386066}}
    path.write_text(json.dumps({"fps": 30, "frames": [frame] * 70000}, indent=1))
    assert path.stat().st_size < MAX_SEQUENCE_JSON_BYTES and len(read_sequence_json(path)["frames"]) == 70000


def test_a_folder_named_like_an_image_is_one_message_not_a_traceback(tmp_path):
    """An adversarial pass: a folder `x.png` among a recording's frames raised IsADirectoryError from os.fdopen,
    before the regular-file check could name it; the frame now fails with the message, like a FIFO's."""
    from ascsw.runtime.io.images import read_image_file

    (tmp_path / "x.png").mkdir()
    with pytest.raises(AscswError, match="x.png is not a regular file"):
        read_image_file(tmp_path / "x.png")


@pytest.mark.parametrize("point, words", [
    ({"input_size": [7, 7], "sw": None}, r"profiles\.orin-nano: `input_size` must be"),
    ({"input_size": [224, 224], "sw": {"kernel": [3, 3], "window": 0, "tolerance": 2}},
     r"profiles\.orin-nano\.sw: `window`"),
])
def test_a_recorded_operating_point_that_is_not_usable_says_to_record_it_again(tmp_path, point, words):
    from ascsw.checkpoint import operating_points

    (tmp_path / "c.operating_points.json").write_text(json.dumps(
        {"profiles": {"orin-nano": {**point, "provenance": {}}}}))
    with pytest.raises(AscswError, match=words + ".*; re-run ascsw-frontier --record or remove it$"):
        operating_points(tmp_path / "c.safetensors")
