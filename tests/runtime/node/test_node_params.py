"""One parameter table for both ROS generations: flag > ROS parameter > default, validated with one message."""
import math

import pytest

from ascsw.errors import AscswError
from ascsw.runtime.node.params import MAX_THREADS, PARAMS, resolve, validate


def no_ros(name, default):
    return default


def test_defaults_follow_each_generations_realsense_topics():
    s1 = resolve(1, {"bundle": "b"}, no_ros)
    s2 = resolve(2, {"bundle": "b"}, no_ros)
    assert s1.colour_topic == "/camera/color/image_raw" and s2.colour_topic == "/camera/camera/color/image_raw"
    assert s1.depth_topic == "/camera/aligned_depth_to_color/image_raw"
    assert s2.info_topic == "/camera/camera/aligned_depth_to_color/camera_info"
    assert s1.mask_topic == s2.mask_topic == "/ascsw/cable_mask" and s1.voxel == 0.02 and s1.sw is True
    assert s1.threads is None and s1.height is None and s1.constant_z is None and s1.expect_sha256 is None


def test_a_flag_wins_over_a_ros_parameter_which_wins_over_the_default():
    ros = {"bundle": "from-ros", "pair_tolerance": 0.05, "overlay": True, "threads": 3}
    s = resolve(1, {"bundle": "from-flag", "pair_tolerance": None}, lambda name, default: ros.get(name, default))
    assert s.bundle == "from-flag" and s.pair_tolerance == 0.05 and s.overlay is True and s.threads == 3


def test_ros_parameters_given_as_strings_are_typed():
    s = validate({"bundle": "b", "overlay": "true", "threads": "2", "voxel": "0.05", "sw": "false"})
    assert s.overlay is True and s.threads == 2 and s.voxel == 0.05 and s.sw is False


@pytest.mark.parametrize("given, words", [
    ({}, "--bundle / bundle: give the bundle folder"),
    ({"precision": "int4"}, "--precision / precision: 'int4' is not one of auto"),
    ({"backend": "tensorrt"}, "--backend / backend: 'tensorrt' is not one of auto, onnxruntime, openvino"),
    ({"threads": 100000}, f"--threads / threads: 100000 must be between 0 (the backend's default) and {MAX_THREADS}"),
    ({"threads": -1}, "must be between 0"),
    ({"threads": 1.5}, "--threads / threads: must be an integer"),
    ({"pair_tolerance": -1}, "--pair-tolerance / pair_tolerance: -1.0 must be a positive number of seconds"),
    ({"pair_tolerance": float("nan")}, "--pair-tolerance / pair_tolerance: nan"),
    ({"voxel": float("inf")}, "--voxel / voxel: inf must be 0 (off) or between"),
    ({"pitch": 200}, "--pitch / pitch: 200.0 must be between -90 and 90"),
    ({"height": -0.3}, "--height / height"),
    ({"extrinsic": "1 2 3"}, "--extrinsic / extrinsic: must be 16 finite numbers"),
    ({"extrinsic": " ".join(["1"] * 16), "height": 0.3}, "either parameter extrinsic or height"),
    ({"constant_z": 0.05}, "--constant-z / constant_z: is a height in output_frame"),
    ({"voxel": 1e-300}, "--voxel / voxel: 1e-300 must be 0 (off) or between 0.001"),  # had divided by zero per frame
    ({"pitch": 30}, "--pitch / pitch: is the camera's pitch above the floor: give height"),  # had been ignored
    ({"pitch": 30, "extrinsic": " ".join(["1"] * 16)}, "--pitch / pitch: goes with height; with an extrinsic"),
    ({"colour_topic": "camera color"}, "--colour-topic / colour_topic: 'camera color' is not a ROS topic name"),
    ({"mask_topic": "/camera/color/image_raw", "colour_topic": "/camera/color/image_raw"}, "must differ"),
    ({"expect_sha256": "abc"}, "is not a sha256"),
    ({"overlay": "maybe"}, "--overlay / overlay: must be true or false"),
])
def test_bad_values_are_one_message_naming_the_parameter_both_ways(given, words):
    with pytest.raises(AscswError) as err:
        validate({"bundle": "b", **given} if given else {})
    assert words in str(err.value)


def test_a_height_and_an_extrinsic_give_points_in_the_output_frame():
    s = validate({"bundle": "b", "height": 0.3, "pitch": 30, "constant_z": 0.05})
    assert s.in_output_frame and s.projector_options()["pitch_deg"] == 30 and s.projector_options()["constant_z"] == 0.05
    e = validate({"bundle": "b", "extrinsic": ",".join(str(float(i == j)) for i in range(4) for j in range(4))})
    assert e.in_output_frame and e.projector_options()["extrinsic"].shape == (4, 4)
    assert not validate({"bundle": "b"}).in_output_frame and math.isnan(dict((p.name, p.default) for p in PARAMS)["constant_z"])


def test_every_parameter_is_a_flag_of_ascsw_node():
    from ascsw.cli.node import build_parser

    text = build_parser().format_help()
    for p in PARAMS:
        assert p.flag in text, p.flag


def test_ros_arguments_are_passed_through():
    from ascsw.cli.node import split_ros_args

    assert split_ros_args(["--bundle", "b", "_pair_tolerance:=0.05", "__name:=cam"]) == (["--bundle", "b"], ["_pair_tolerance:=0.05", "__name:=cam"])
    assert split_ros_args(["--bundle", "b", "--ros-args", "-p", "pair_tolerance:=0.05"]) == (["--bundle", "b"], ["-p", "pair_tolerance:=0.05"])


def test_without_a_ros_client_library_the_node_says_so(monkeypatch, capsys):
    import importlib.util

    from ascsw.cli import node

    monkeypatch.delenv("ROS_VERSION", raising=False)
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name in ("rospy", "rclpy") else real(name, *a))
    assert node.main(["--bundle", "b"]) == 1
    assert "no ROS client library found" in capsys.readouterr().err
    monkeypatch.setenv("ROS_VERSION", "2")
    assert node.ros_generation(None) == 2 and node.ros_generation(1) == 1


def test_a_summary_path_that_cannot_take_the_summary_is_refused_at_start(tmp_path, capsys):
    """--summary-json is written when the node stops: a folder there had been replaced by the file, and the
    bundle's own manifest overwritten. Refused before the node starts (here: before looking for ROS at all)."""
    from ascsw.cli import node

    bundle = tmp_path / "bundle"
    bundle.mkdir()
    (bundle / "manifest.json").write_text("{}")
    logs = tmp_path / "logs"
    logs.mkdir()
    for path, words in ((logs, "is a folder; give a file name"), (bundle / "manifest.json", "lies inside the input"),
                        (bundle, "is a folder")):
        assert node.main(["--bundle", str(bundle), "--summary-json", str(path), "--ros", "1"]) == 1
        err = capsys.readouterr().err
        assert words in err and "Traceback" not in err, err
    assert logs.is_dir() and (bundle / "manifest.json").read_text() == "{}"
    from ascsw.runtime.node.run import check_summary_path

    check_summary_path(str(tmp_path / "summary.json"), str(bundle))  # a new file, or the last run's: fine
