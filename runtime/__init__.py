"""ascsw.runtime: the torch-free robot runtime (numpy, OpenCV, onnxruntime).

Segmenter (bundle -> cable mask), SlidingWindowFilter (SW.md), DepthProjector (mask + depth -> obstacle
points), Pipeline (all three, per-stage timings). Python 3.8+; never imports torch.
"""
from ascsw.runtime.filter import SlidingWindowFilter
from ascsw.runtime.pipeline import Pipeline, PipelineResult
from ascsw.runtime.projector import DepthProjector
from ascsw.runtime.segmenter import Segmenter

__all__ = ["DepthProjector", "Pipeline", "PipelineResult", "Segmenter", "SlidingWindowFilter"]
