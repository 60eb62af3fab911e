"""Progress for long work: a tqdm bar on a terminal, a few plain lines otherwise.

In a non-interactive run (CI, output piped to a file) a carriage-return stream of bar updates floods the log,
so there the bar prints one line per quarter of the work (and at the end), each with the rate so far.
"""
from __future__ import annotations

import contextlib
import sys
import time
from typing import Iterator

from ascsw.fsutil import is_tty


class _Lines:
    def __init__(self, total: int, desc: str, disable: bool, steps: int = 4):
        self.total, self.desc, self.n, self.disable = total, desc, 0, disable
        self.t0, self.postfix, self.steps, self.next_mark = time.time(), "", steps, 1

    def update(self, k: int = 1) -> None:
        self.n += k
        if self.disable or not self.total:
            return
        if self.n * self.steps >= self.next_mark * self.total:
            self.next_mark = self.n * self.steps // self.total + 1
            self._line()

    def _line(self) -> None:
        elapsed = time.time() - self.t0
        rate = f", {self.n / elapsed:.1f}/s" if elapsed > 0 else ""
        total = f"/{self.total}" if self.total else ""
        print(f"{self.desc}: {self.n}{total} ({elapsed:.0f} s{rate}) {self.postfix}".rstrip(), file=sys.stderr,
              flush=True)

    def set_postfix_str(self, text: str) -> None:
        self.postfix = text

    def close(self) -> None:
        if not self.disable and self.n and (not self.total or self.n < self.total):
            self._line()  # unknown totals and early stops still get their last line


@contextlib.contextmanager
def progress_bar(total: int, desc: str, disable: bool = False) -> Iterator[object]:
    tqdm = None
    if is_tty(sys.stderr):
        try:
            from tqdm import tqdm
        except ImportError:
            tqdm = None
    if tqdm is None:
        bar = _Lines(total, desc, disable)
        try:
            yield bar
        finally:
            bar.close()
        return
    with tqdm(total=total, desc=desc, disable=disable, dynamic_ncols=True, file=sys.stderr) as bar:
        yield bar
