"""What every command shares: user errors become one line and exit code 1, never a traceback."""
from __future__ import annotations

import sys
from typing import Callable, List, Optional

from ascsw.errors import AscswError


def run_cli(prog: str, body: Callable[[Optional[List[str]]], int], argv: Optional[List[str]] = None) -> int:
    """Run a command body; turn AscswError into ``prog: error: message`` on stderr and exit status 1."""
    try:
        return int(body(argv) or 0)
    except AscswError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return 1
    except BrokenPipeError:  # output piped into `head` and the like
        return 0
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; nothing was written", file=sys.stderr)
        return 130


def parse_hw(text: str, option: str) -> tuple:
    """Parse ``HxW`` (or a single number for a square) into (height, width)."""
    parts = text.lower().replace("*", "x").split("x")
    try:
        dims = tuple(int(p) for p in parts)
    except ValueError:
        dims = ()
    if len(dims) == 1:
        dims = dims * 2
    if len(dims) != 2 or min(dims) <= 0:
        raise AscswError(f"{option} {text!r} is not a size; write HEIGHTxWIDTH, e.g. 224x224")
    return dims
