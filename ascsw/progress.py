"""Progress bars for long work (tqdm when installed, a plain stderr counter otherwise)."""
from __future__ import annotations

import contextlib
import sys
import time
from typing import Iterator


class _Plain:
    def __init__(self, total: int, desc: str, disable: bool):
        self.total, self.desc, self.n, self.disable, self.t0, self.last = total, desc, 0, disable, time.time(), 0.0
        self.postfix = ""

    def update(self, k: int = 1) -> None:
        self.n += k
        now = time.time()
        if not self.disable and (now - self.last > 1.0 or self.n >= self.total):
            self.last = now
            print(f"\r{self.desc}: {self.n}/{self.total} {self.postfix}", end="", file=sys.stderr, flush=True)

    def set_postfix_str(self, text: str) -> None:
        self.postfix = text


@contextlib.contextmanager
def progress_bar(total: int, desc: str, disable: bool = False) -> Iterator[object]:
    try:
        from tqdm import tqdm
    except ImportError:
        bar = _Plain(total, desc, disable)
        yield bar
        if not disable:
            print(file=sys.stderr)
        return
    with tqdm(total=total, desc=desc, disable=disable, dynamic_ncols=True, file=sys.stderr) as bar:
        yield bar
