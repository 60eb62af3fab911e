"""fp16 ONNX for GPU targets, with onnxruntime's converter; inputs and outputs stay fp32 unless asked."""
from __future__ import annotations

import io
import warnings
from contextlib import redirect_stdout


def to_fp16(model, keep_io_types: bool = True):
    from onnxruntime.transformers.float16 import convert_float_to_float16

    with warnings.catch_warnings(), redirect_stdout(io.StringIO()):
        warnings.simplefilter("ignore")
        # Resize's scales/roi inputs must stay fp32 for many backends
        return convert_float_to_float16(model, keep_io_types=keep_io_types, op_block_list=["Resize"])
