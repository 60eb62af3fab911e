"""ascsw: the ASC-SW cable detector from research checkpoint to robot.

`import ascsw` stays light (no torch): the runtime side (`ascsw.runtime`, `ascsw-bench`) runs on robots that
have only numpy, OpenCV and onnxruntime. torch-backed parts (`ascsw.models`, `ascsw.checkpoint`,
`ascsw.export`, training) are imported on demand.
"""
from ascsw.errors import AscswError

__version__ = "0.1.0"
__all__ = ["AscswError", "__version__"]
