"""The one rule for camera_info (ascsw.runtime.intrinsics): K a camera matrix, binning and ROI as ROS
image_geometry applies them, D of its model's length, non-zero distortion said (adv3 F4, F5)."""
import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.runtime.intrinsics import intrinsics_from_camera_info
from ascsw.runtime.projector import DepthProjector

K320 = [190.0, 0, 160.0, 0, 190.0, 120.0, 0, 0, 1]  # calibrated at 320x240


def info(**fields):
    return {"k": K320, "height": 240, "width": 320, "distortion_model": "plumb_bob", "d": [0.0] * 5, **fields}


def test_binning_scales_k_and_the_image_size_as_image_geometry_does():
    intr = intrinsics_from_camera_info(info(binning_x=2, binning_y=2))
    assert (intr.fx, intr.fy, intr.cx, intr.cy, intr.image_size) == (95.0, 95.0, 80.0, 60.0, (120, 160))
    p = DepthProjector.from_camera_info(info(binning_x=2, binning_y=2), voxel_size=0)
    assert p.geometry_error((120, 160), (120, 160)) is None
    assert intrinsics_from_camera_info(info(binning_x=0, binning_y=0)).image_size == (240, 320)  # 0 means 1


def test_roi_moves_the_principal_point_and_gives_the_image_size():
    roi = {"x_offset": 80, "y_offset": 60, "width": 160, "height": 120, "do_rectify": False}
    intr = intrinsics_from_camera_info(info(roi=roi))
    assert (intr.fx, intr.cx, intr.cy, intr.image_size) == (190.0, 80.0, 60.0, (120, 160))
    both = intrinsics_from_camera_info(info(roi=roi, binning_x=2, binning_y=2))
    assert (both.fx, both.cx, both.cy, both.image_size) == (95.0, 40.0, 30.0, (60, 80))
    zero = {"x_offset": 0, "y_offset": 0, "width": 0, "height": 0}
    assert intrinsics_from_camera_info(info(roi=zero)).image_size == (240, 320)  # all zero: the full image
    with pytest.raises(AscswError, match="does not fit"):
        intrinsics_from_camera_info(info(roi={**roi, "x_offset": 200}))


def test_points_of_a_binned_image_match_the_full_resolution_ones():
    full = DepthProjector.from_camera_info(info(), voxel_size=0)
    binned = DepthProjector.from_camera_info(info(binning_x=2, binning_y=2), voxel_size=0)
    mask = np.zeros((240, 320), np.uint8)
    mask[100, 40] = 255
    small = np.zeros((120, 160), np.uint8)
    small[50, 20] = 255
    # pixel 20 of the binned image covers full-resolution pixels 40-41: its ray is their mean
    a = full.project(mask, np.full((240, 320), 1000, np.uint16))[0]
    b = binned.project(small, np.full((120, 160), 1000, np.uint16))[0]
    np.testing.assert_allclose(b, a, atol=0.004)


@pytest.mark.parametrize("change, words", [
    ({"k": [190, 0, 160, 0, 190, 120, 0, 0, 0]}, "not a camera matrix"),
    ({"k": [190, 0, 160, 0, 190, 120, 0, 0, 2]}, "not a camera matrix"),
    ({"k": [190, 0, 160, 1, 190, 120, 0, 0, 1]}, "not a camera matrix"),
    ({"k": [190, 50, 160, 0, 190, 120, 0, 0, 1]}, "skew K[1] = 50"),
    ({"k": [190, 0, 160, 0, 190, 120, 0, 0, float("nan")]}, "finite"),
    ({"d": [0.1, 0.0, 0.0]}, "D has 3 values but its distortion_model plumb_bob needs 5"),
    ({"distortion_model": "equidistant", "d": [0.1] * 5}, "equidistant needs 4"),
    ({"binning_x": -1}, "binning"),
])
def test_a_malformed_k_or_d_is_refused_naming_the_camera_info(change, words):
    with pytest.raises(AscswError, match="camera_info") as exc:
        DepthProjector.from_camera_info(info(**change))
    assert words in str(exc.value)


def test_non_zero_distortion_is_noted_and_rectified_images_are_not():
    assert DepthProjector.from_camera_info(info()).notes == ()  # realsense aligned depth: plumb_bob, all zero
    assert DepthProjector.from_camera_info(info(d=[])).notes == ()
    notes = DepthProjector.from_camera_info(info(distortion_model="equidistant", d=[0.9, 0.5, 0.3, 0.2])).notes
    assert len(notes) == 1 and "equidistant" in notes[0] and "rectified" in notes[0]
