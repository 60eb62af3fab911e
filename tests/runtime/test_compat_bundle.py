"""A bundle made by the current toolchain runs on an older robot stack (scripts/compat.sh sets the bundle)."""
import os
import sys

import numpy as np
import pytest

BUNDLE = os.environ.get("ASCSW_COMPAT_BUNDLE")


@pytest.mark.skipif(not BUNDLE, reason="run by scripts/compat.sh with ASCSW_COMPAT_BUNDLE set")
@pytest.mark.parametrize("precision", ["fp32", "int8"])
def test_pipeline_runs_on_this_stack(precision):
    import onnxruntime

    from ascsw.runtime import Pipeline

    pipe = Pipeline.from_bundle(BUNDLE, precision=precision, camera_info={"k": [380, 0, 320, 0, 380, 240, 0, 0, 1]})
    rgb = np.random.default_rng(0).integers(0, 256, (480, 640, 3), dtype=np.uint8)
    r = pipe.process(rgb, np.full((480, 640), 1000, np.uint16))
    assert r.filtered_mask.shape == (480, 640) and r.points.shape[1] == 3
    assert "torch" not in sys.modules
    print(f"numpy {np.__version__}, onnxruntime {onnxruntime.__version__}: {pipe.segmenter.describe()}")
