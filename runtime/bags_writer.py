"""Opening the mcap output lazily, so that the runtime imports without the [bags] extra."""
from __future__ import annotations

from pathlib import Path

from ascsw.errors import AscswError


def open_writer(path: Path):
    try:
        from ascsw.runtime.io.bags import McapWriter

        return McapWriter(path)
    except ImportError:
        raise AscswError("writing the output bag needs the [bags] extra (rosbags, Python 3.10+): "
                         "pip install 'ascsw[bags]'") from None
