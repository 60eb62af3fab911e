"""Crafted TorchScript and torch.export archives: a bundle's artifact rewritten as a tamperer would."""
import io
import zipfile
from pathlib import Path
from typing import Callable, Dict

import torch


class Touch:
    """A pickle whose loading creates ``path``: a harmless stand-in for any code."""

    def __init__(self, path: Path):
        self.path = path

    def __reduce__(self):
        return (Path.touch, (self.path,))


def rewritten(archive: bytes, change: Callable[[Dict[str, bytes]], None], scratch: Path) -> bytes:
    """The archive with ``change(records)`` applied to its {name under the root: bytes}, written by torch's own
    archive writer (its readers need that writer's alignment) through ``scratch``."""
    old = zipfile.ZipFile(io.BytesIO(archive))
    root = old.namelist()[0].split("/")[0]
    records = {n[len(root) + 1:]: old.read(n) for n in old.namelist()}
    change(records)
    writer = torch._C.PyTorchFileWriter(str(scratch))
    for name, data in records.items():
        writer.write_record(name, data, len(data))
    writer.write_end_of_file()
    del writer
    return scratch.read_bytes()
