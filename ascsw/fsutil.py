"""Atomic outputs: write into a staging sibling, rename into place at the end.

A failed or interrupted run leaves the previous output as it was and no half-written one; existing output is
replaced only when the caller passes ``force``, and never when it is (or holds, or lies inside) one of the
run's inputs. Staging names carry the writer's process id (``.NAME.PID.XXXX.tmp``): the CLIs turn SIGTERM into
a normal exit that removes them, and a run killed outright (SIGKILL, power loss) leaves one that the next run
writing the same output finds and removes, since its process is gone.
"""
from __future__ import annotations

import contextlib
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Iterable, Iterator, List, Optional, Union

from ascsw.errors import AscswError

PathLike = Union[Path, str]


def cache_root() -> Path:
    """Where generated data, default exports and engine caches live (``$ASCSW_CACHE``, else ~/.cache/ascsw)."""
    return Path(os.environ.get("ASCSW_CACHE", Path.home() / ".cache" / "ascsw"))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def remove_stale_staging(dest: Path) -> List[Path]:
    """Remove staging siblings of ``dest`` left by runs that no longer exist; returns what was removed."""
    parent = dest.parent if str(dest.parent) else Path(".")
    if not parent.is_dir():
        return []
    pattern = re.compile(re.escape(f".{dest.name}.") + r"(\d+)\.[^.]+\.tmp$")
    removed = []
    for p in parent.iterdir():
        m = pattern.match(p.name)
        if m and not _alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
            removed.append(p)
    return removed


def _inside(a: Path, b: Path) -> bool:
    """Whether a is b or lies inside it."""
    try:
        a.relative_to(b)
        return True
    except ValueError:
        return False


def check_not_input(dest: Path, inputs: Iterable[Optional[PathLike]], option: str = "-o") -> None:
    """Refuse an output that is, contains or lies inside an input: with --force it would delete that input."""
    d = Path(os.path.abspath(dest))
    for src in inputs:
        if src is None:
            continue
        s = Path(os.path.abspath(src))
        if _inside(d, s) or _inside(s, d) or (d.exists() and s.exists() and d.resolve() == s.resolve()):
            raise AscswError(f"{option} {dest} is, holds or lies inside the input {src}; writing there would "
                             "destroy it, even with --force: choose another output path")


def _check_target(dest: Path, force: bool, option: str, inputs: Iterable[Optional[PathLike]] = ()) -> None:
    check_not_input(dest, inputs)
    if dest.exists() and not force:
        raise AscswError(f"{dest} already exists; pass {option} to replace it")
    parent = dest.parent if str(dest.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AscswError(f"cannot create the output folder {parent}: {exc.strerror}") from None
    if not os.access(parent, os.W_OK):
        raise AscswError(f"cannot write into {parent}: permission denied; choose another output path")


def check_writable(dest: PathLike, force: bool = False, option: str = "--force",
                   inputs: Iterable[Optional[PathLike]] = ()) -> None:
    """Validate an output path before any work starts (exists without force, an input, unwritable parent)."""
    _check_target(Path(dest), force, option, inputs)


def staging_dir(dest: Path) -> Path:
    """A fresh staging folder beside ``dest``, after removing the stale ones of dead runs."""
    remove_stale_staging(dest)
    parent = dest.parent if str(dest.parent) else Path(".")
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.{os.getpid()}.", suffix=".tmp", dir=parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; outputs get the usual permissions
    return tmp


def replace_with(staged: Path, dest: Path) -> None:
    """Put a staged output in place of ``dest`` (file or folder), the old one removed only after the rename."""
    if dest.exists() or dest.is_symlink():
        old = dest.with_name(f".{dest.name}.{os.getpid()}.old.tmp")
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
        os.replace(dest, old)
        os.replace(staged, dest)
        shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink(missing_ok=True)
    else:
        os.replace(staged, dest)


@contextlib.contextmanager
def atomic_dir(dest: PathLike, force: bool = False, option: str = "--force",
               inputs: Iterable[Optional[PathLike]] = ()) -> Iterator[Path]:
    """Yield a staging folder beside ``dest``; on success it replaces ``dest``, on failure it vanishes."""
    dest = Path(dest)
    _check_target(dest, force, option, inputs)
    tmp = staging_dir(dest)
    try:
        yield tmp
        replace_with(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def atomic_file(dest: PathLike, force: bool = False, option: str = "--force",
                inputs: Iterable[Optional[PathLike]] = ()) -> Iterator[Path]:
    """Yield a temporary file path beside ``dest``; it is renamed onto ``dest`` only if the block succeeds."""
    dest = Path(dest)
    _check_target(dest, force, option, inputs)
    remove_stale_staging(dest)
    fd, name = tempfile.mkstemp(prefix=f".{dest.name}.{os.getpid()}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
        os.replace(tmp, dest)
    except BaseException:
        if tmp.exists():
            tmp.unlink()
        raise


def sha256_file(path: PathLike, chunk: int = 1 << 20) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


class Terminated(BaseException):
    """Raised in the main thread on SIGTERM, so that staging folders are removed on the way out."""


def exit_cleanly_on_sigterm() -> None:
    import signal

    def handler(signum, frame):  # noqa: ARG001
        raise Terminated()

    try:
        signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (an embedding application): leave its handlers alone
        pass


def is_tty(stream=None) -> bool:
    stream = stream or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())
