import numpy as np
import pytest

pytest.importorskip("rosbags")

from ascsw.data.oblique import render_sequence  # noqa: E402
from ascsw.data.rosbag import write_realsense_bag  # noqa: E402
from ascsw.errors import AscswError  # noqa: E402
from ascsw.export.sources import load_frames  # noqa: E402


def test_calibration_frames_from_a_bag(tmp_path):
    seq = render_sequence(8, 0, frames=5, width=160, height=120, supersample=1)
    frames = list(seq)
    bag = tmp_path / "calib_bag"
    write_realsense_bag(bag, frames, seq.info["intrinsics"], ros=2)
    rgb, gt, desc = load_frames(str(bag), 3, seed=0, option="--calib")
    assert len(rgb) == 3 and gt is None and desc == str(bag)
    assert rgb[0].shape == (120, 160, 3) and np.array_equal(rgb[0], frames[0].rgb)
    with pytest.raises(AscswError, match="at least 16"):
        load_frames(str(bag), 16, seed=0, option="--parity-data", need=16)
