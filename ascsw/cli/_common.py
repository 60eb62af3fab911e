"""What every command shares: one way to turn user errors into a message and an exit code, and the bounds of
every number that creates resources (threads, processes, seconds, frames, pixels)."""
from __future__ import annotations

import dataclasses
import os
import sys
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

from ascsw.errors import AscswError

EXIT_USER_ERROR = 1  # a whole-run problem: one message, nothing written
EXIT_PARTIAL = 3  # the run finished and wrote its output, but some frames failed (listed in the summary)


def run_cli(prog: str, body: Callable[[Optional[List[str]]], int], argv: Optional[List[str]] = None) -> int:
    """Run a command body; turn AscswError into ``prog: error: message`` on stderr and exit status 1.
    SIGTERM ends the command like Ctrl-C does, so staging folders are removed on the way out."""
    from ascsw.fsutil import Terminated, exit_cleanly_on_sigterm, is_write_failure, write_failure_message

    exit_cleanly_on_sigterm()
    # FFmpeg's own error lines ("moov atom not found" for an empty .mp4) came before the command's one message; it
    # reads the level once, at OpenCV's first video, and a user's own setting is kept
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "8")  # AV_LOG_FATAL
    try:
        return int(body(argv) or 0)
    except AscswError as exc:
        print(f"{prog}: error: {exc}", file=sys.stderr)
        return EXIT_USER_ERROR
    except BrokenPipeError:  # output piped into `head` and the like
        return 0
    except OSError as exc:  # a full disk, a quota, a read-only filesystem: every write is checked, none is a bug
        if not is_write_failure(exc):
            raise
        print(f"{prog}: error: {write_failure_message(exc)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt as exc:
        print(f"{prog}: interrupted; {_kept(exc)}", file=sys.stderr)
        return 130
    except Terminated as exc:
        print(f"{prog}: terminated; {_kept(exc)}", file=sys.stderr)
        return 143


def _kept(stop: BaseException) -> str:
    """What an interrupted command leaves: nothing (its staging is removed on the way out), unless the command
    keeps finished work for a resume and said so on the way out (``stop.kept``, set by the corpus driver and by
    training)."""
    return getattr(stop, "kept", None) or "nothing was written"


@dataclasses.dataclass(frozen=True)
class Bound:
    """The range of one numeric option. ``high`` may be a callable (limits that scale with the machine);
    ``off``: one more accepted value meaning "disabled" (0 for --voxel); None values (not given) pass."""

    low: float
    high: Any
    integer: bool = True
    low_open: bool = False
    off: Optional[float] = None
    unit: str = ""
    why: str = ""


def check_bounds(args: Any, bounds: Dict[str, Bound]) -> None:
    """Check every bounded option of ``args`` (attribute names, dashes as underscores) before any work; the
    first out of range is one AscswError naming the option (as typed) and its range."""
    from ascsw.runtime.limits import check_count, check_number

    for name, b in bounds.items():
        value = getattr(args, name, None)
        if value is None:
            continue
        high = b.high() if callable(b.high) else b.high
        option = "--" + name.replace("_", "-")
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if b.integer:
                check_count(v, option, int(b.low), int(high), b.why)
            else:
                check_number(v, option, b.low, high, low_open=b.low_open, unit=b.unit, off=b.off)


def threads_bound() -> Bound:
    from ascsw.runtime.limits import cores, max_threads

    return Bound(1, max_threads, why=f"4 per core, but never below 16; this machine has {cores()} cores")


def workers_bound() -> Bound:
    from ascsw.runtime.limits import cores, max_workers

    return Bound(1, max_workers,
                 why=f"processes, 2 per core, but never below 8; this machine has {cores()} cores")


def seconds_bound(high: Optional[float] = None) -> Bound:
    from ascsw.runtime.limits import MAX_SECONDS

    return Bound(0.0, high or MAX_SECONDS, integer=False, low_open=True, unit="seconds")


def require_export_extra(what: str) -> None:
    """One message naming the extra, instead of a ModuleNotFoundError traceback, on a robot-side install."""
    try:
        import torch  # noqa: F401
    except ImportError:
        raise AscswError(f"{what} needs the [export] extra: pip install torch==2.13.0 first (pinned: an unpinned "
                         "torch pulls a multi-GB CUDA build), then pip install 'ascsw[export]'") from None


def report_stem(out: Optional[str], default_dir: str, name: str, suffixes: Sequence[str]) -> Path:
    """The stem reports are written under: -o without its suffix, else DEFAULT_DIR/NAME-DATE."""
    from ascsw.fsutil import dated_stem

    if out:
        stem = Path(out)
        return stem.with_suffix("") if stem.suffix in suffixes else stem
    return dated_stem(default_dir, name)
