"""Atomic outputs: write into a temporary sibling, rename into place at the end.

A failed or interrupted run leaves the previous output as it was and no half-written one; existing output is
replaced only when the caller passes ``force``.
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from ascsw.errors import AscswError


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _check_target(dest: Path, force: bool, option: str) -> None:
    if dest.exists() and not force:
        raise AscswError(f"{dest} already exists; pass {option} to replace it")
    parent = dest.parent if str(dest.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise AscswError(f"cannot create the output folder {parent}: {exc.strerror}") from None
    if not os.access(parent, os.W_OK):
        raise AscswError(f"cannot write into {parent}: permission denied; choose another output path")


def check_writable(dest: Path | str, force: bool = False, option: str = "--force") -> None:
    """Validate an output path before any work starts (exists without force, unwritable parent)."""
    _check_target(Path(dest), force, option)


@contextlib.contextmanager
def atomic_dir(dest: Path | str, force: bool = False, option: str = "--force") -> Iterator[Path]:
    """Yield a temporary folder beside ``dest``; on success it replaces ``dest``, on failure it vanishes."""
    dest = Path(dest)
    _check_target(dest, force, option)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent))
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; outputs get the usual permissions
    try:
        yield tmp
        if dest.exists():
            old = dest.with_name(f".{dest.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(dest, old) if dest.is_dir() else dest.unlink()
            os.replace(tmp, dest)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def atomic_file(dest: Path | str, force: bool = False, option: str = "--force") -> Iterator[Path]:
    """Yield a temporary file path beside ``dest``; it is renamed onto ``dest`` only if the block succeeds."""
    dest = Path(dest)
    _check_target(dest, force, option)
    fd, name = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".tmp", dir=dest.parent)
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


def sha256_file(path: Path | str, chunk: int = 1 << 20) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()
