import numpy as np
import pytest

from ascsw.errors import AscswError
from ascsw.runtime import DepthProjector
from ascsw.runtime.geometry import extrinsic_from_height_pitch
from ascsw.runtime.io.ros_messages import pointcloud2_fields, points_from_pointcloud2
from ascsw.runtime.projector import voxel_centroids


def scene(seed=0, shape=(48, 64)):
    rng = np.random.default_rng(seed)
    depth = rng.integers(50, 12000, shape).astype(np.uint16)  # 5 cm .. 12 m, some out of range
    depth[rng.random(shape) < 0.1] = 0
    mask = (rng.random(shape) < 0.3).astype(np.uint8) * 255
    return mask, depth


def pinhole(mask, depth_m, fx, fy, cx, cy, zmin, zmax):
    pts = []
    for v in range(mask.shape[0]):
        for u in range(mask.shape[1]):
            z = depth_m[v, u]
            if mask[v, u] and np.isfinite(z) and zmin <= z <= zmax:
                pts.append(((u - cx) * z / fx, (v - cy) * z / fy, z))
    return np.array(pts, np.float64).reshape(-1, 3)


def test_voxel_off_equals_pinhole_backprojection_of_valid_pixels():
    mask, depth = scene()
    p = DepthProjector(380.0, 381.5, 31.2, 23.7, depth_scale=0.001, z_range=(0.1, 10.0), voxel_size=0)
    got = p.project(mask, depth)
    want = pinhole(mask, depth * 0.001, 380.0, 381.5, 31.2, 23.7, 0.1, 10.0)
    assert got.dtype == np.float32 and got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)


def test_float_metres_with_nan_and_bool_mask():
    mask, depth = scene(1)
    metres = depth.astype(np.float32) * 0.001
    metres[::7, ::5] = np.nan
    p = DepthProjector(300, 300, 32, 24, voxel_size=0, z_range=(0.5, 4.0))
    got = p.project(mask > 0, metres)
    np.testing.assert_allclose(got, pinhole(mask, metres, 300, 300, 32, 24, 0.5, 4.0), rtol=1e-5, atol=1e-6)


def test_extrinsic_from_height_and_pitch_puts_floor_at_zero():
    h, pitch = 0.35, 40.0
    t = extrinsic_from_height_pitch(h, pitch)
    # a floor point seen along the optical axis: distance h / sin(pitch)
    d = h / np.sin(np.deg2rad(pitch))
    depth = np.zeros((3, 3), np.float32)
    depth[1, 1] = d
    mask = np.zeros((3, 3), bool)
    mask[1, 1] = True
    p = DepthProjector(100, 100, 1, 1, voxel_size=0, height=h, pitch_deg=pitch)
    (x, y, z), = p.project(mask, depth)
    assert z == pytest.approx(0, abs=1e-6) and x == pytest.approx(h / np.tan(np.deg2rad(pitch)), rel=1e-5)
    assert y == pytest.approx(0, abs=1e-6)
    np.testing.assert_allclose(t[:3, 3], [0, 0, h])


def test_voxel_grid_keeps_one_centroid_per_voxel():
    pts = np.array([[0.001, 0.001, 0.001], [0.009, 0.009, 0.009], [0.011, 0.0, 0.0], [0.5, 0.5, 0.5]], np.float32)
    out = voxel_centroids(pts, 0.01)
    assert len(out) == 3
    assert any(np.allclose(o, [0.005, 0.005, 0.005]) for o in out)


def test_constant_z_and_camera_info():
    info = {"k": [380, 0, 320, 0, 380, 240, 0, 0, 1]}
    p = DepthProjector.from_camera_info(info, voxel_size=0.05, height=0.3, pitch_deg=45, constant_z=0.05)
    depth = np.full((480, 640), 800, np.uint16)
    mask = np.zeros((480, 640), np.uint8)
    mask[300:320, 100:500] = 255
    pts = p.project(mask, depth)
    assert len(pts) > 1 and np.all(pts[:, 2] == np.float32(0.05))
    assert DepthProjector.from_camera_info(type("Info", (), {"K": info["k"]})()).fx == 380


def test_mask_of_another_size_is_resized_only_onto_the_grid_the_intrinsics_describe():
    mask = np.zeros((24, 32), np.uint8)
    mask[10:12, 10:12] = 255
    depth = np.full((48, 64), 1000, np.uint16)
    pts = DepthProjector(100, 100, 32, 24, voxel_size=0, image_size=(48, 64)).project(mask, depth)
    assert len(pts) == 16
    with pytest.raises(AscswError, match="differ in size"):
        DepthProjector(100, 100, 32, 24, resize_mask="refuse", image_size=(48, 64)).project(mask, depth)
    # issue 21.3: without the intrinsics' image size nothing says which grid they describe: refused, not guessed
    with pytest.raises(AscswError, match="do not say which image they describe"):
        DepthProjector(100, 100, 32, 24, voxel_size=0).project(mask, depth)


@pytest.mark.parametrize("depth_hw, mask_hw, image_size, words", [
    ((60, 80), (120, 160), (120, 160), "depth is 80x60 but the intrinsics are for 160x120"),
    ((60, 80), (120, 160), None, "differ in size"),
    ((120, 160), (120, 160), None, "principal point (320, 240) lies outside the 160x120 depth image"),
    ((480, 640), (480, 480), (480, 640), "differ in aspect ratio"),
])
def test_colour_depth_and_intrinsics_that_disagree_are_refused(depth_hw, mask_hw, image_size, words):
    k = (380.0, 380.0, 320.0, 240.0) if image_size != (120, 160) else (95.0, 95.0, 80.0, 60.0)
    p = DepthProjector(*k, voxel_size=0, image_size=image_size)
    assert words in p.geometry_error(depth_hw, mask_hw)
    with pytest.raises(AscswError, match=words.replace("(", r"\(").replace(")", r"\)")):
        p.project(np.full(mask_hw, 255, np.uint8), np.full(depth_hw, 1000, np.uint16))


def test_camera_info_size_is_taken_and_checked():
    info = {"k": [380, 0, 320, 0, 380, 240, 0, 0, 1], "height": 480, "width": 640}
    assert DepthProjector.from_camera_info(info).image_size == (480, 640)
    assert DepthProjector.from_camera_info({**info, "height": 0, "width": 0}).image_size is None
    with pytest.raises(AscswError, match="principal point"):
        DepthProjector.from_camera_info({**info, "height": 120, "width": 160})
    p = DepthProjector.from_camera_info(info, voxel_size=0)
    assert p.geometry_error((480, 640), (960, 1280)) is None  # colour at twice the depth's size: resized
    assert len(p.project(np.full((960, 1280), 255, np.uint8), np.full((480, 640), 1000, np.uint16))) == 480 * 640


def test_pointcloud2_layout_round_trips():
    pts = np.random.default_rng(0).random((5, 3)).astype(np.float32)
    msg = pointcloud2_fields(pts)
    assert msg["point_step"] == 12 and msg["row_step"] == 60 and msg["width"] == 5 and len(msg["data"]) == 60
    assert [f[:3] for f in msg["fields"]] == [("x", 0, 7), ("y", 4, 7), ("z", 8, 7)] and msg["is_dense"]
    np.testing.assert_array_equal(points_from_pointcloud2(msg["data"]), pts)


@pytest.mark.parametrize("fx", [1e-300, 0.5, 1e9])
def test_a_focal_length_no_camera_has_is_refused_not_projected_to_nan(fx):
    from ascsw.errors import AscswError
    from ascsw.runtime import DepthProjector

    with pytest.raises(AscswError, match="focal lengths must be 1 to 1e\\+06 pixels"):
        DepthProjector(fx, fx, 80, 60)


def test_intrinsics_without_a_size_are_for_the_first_frame_they_are_used_with():
    # adv3 F1: camera_info width/height 0 (or --intrinsics) and a camera that changes mode mid-recording
    p = DepthProjector.from_camera_info({"k": [95, 0, 80, 0, 95, 60, 0, 0, 1], "height": 0, "width": 0}, voxel_size=0)
    assert p.geometry_error((120, 160), (120, 160)) is None
    problem = p.geometry_error((240, 320), (240, 320))
    assert "carry no image size" in problem and "first frame's 160x120" in problem and "--intrinsics" in problem
    with pytest.raises(AscswError, match="carry no image size"):
        p.project(np.full((240, 320), 255, np.uint8), np.full((240, 320), 1000, np.uint16))
    assert p.geometry_error((120, 160), (120, 160)) is None  # the first mode is still projected


@pytest.mark.parametrize("pixels, words", [
    (np.array([15, 16]), "outside the depth image's 16 pixels"),
    (np.array([10 ** 7]), "outside the depth image's 16 pixels"),
    (np.array([-1, 3]), "outside"),
    (np.array([0.9, 5.5]), "flat integer indices"),
    (np.ones(16, bool), "flat integer indices"),
    (np.array([[1, 2]]), "1-D array"),
])
def test_pixels_out_of_the_image_are_one_clear_error_on_every_path(monkeypatch, pixels, words):
    """The compiled path reads the depth at these indices without numpy's checks: an index past the image must be
    refused (it checks them as it reads), not read (or crash on) memory that is not the depth's."""
    mask, depth = np.ones((4, 4), np.uint8), np.full((4, 4), 1000, np.uint16)
    for switch in ("1", "0"):
        monkeypatch.setenv("ASCSW_SW_COMPILED", switch)
        with pytest.raises(AscswError, match=words):
            DepthProjector(100.0, 100.0, 2.0, 2.0).project(mask, depth, pixels=pixels)
    assert len(DepthProjector(100.0, 100.0, 2.0, 2.0, voxel_size=0).project(mask, depth, pixels=np.arange(16))) == 16


def test_a_far_bound_beyond_any_depth_camera_is_refused():
    """Beyond it float32 depths near their limit (inf at 1e39) would pass the range check."""
    with pytest.raises(AscswError, match="far <= 1000"):
        DepthProjector(100.0, 100.0, 2.0, 2.0, z_range=(0.0, 1e39))
    DepthProjector(100.0, 100.0, 2.0, 2.0, z_range=(0.0, 1000.0))
