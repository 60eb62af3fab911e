"""Atomic outputs: write into a staging sibling, rename into place at the end.

A failed or interrupted run leaves the previous output as it was and no half-written one; existing output is
replaced only when the caller passes ``force``, and never when it is (or holds, or lies inside) one of the
run's inputs. Without ``force`` the rename itself refuses to replace anything: two runs writing one output that
both found it absent at the start do not both succeed (the later one to finish refuses, its staging removed).

Each staging entry ``.NAME.PID.XXXX.tmp`` has a lock file beside it, ``.NAME.PID.XXXX.lock``, which its writer
holds locked (flock) for as long as it writes. A run writing the same output removes the staging entries whose
lock it can take: their writer is gone, whatever namespace it ran in (a lock is held by an open file, not a
pid, so a writer in a container beside the host, whose pid means nothing here, keeps its staging folder). The
pid in the name is for people. An entry without its lock (an older ascsw, or a writer between making the entry
and taking its lock) is removed only once it is older than ``UNLOCKED_STALE_AFTER_S``. The CLIs turn SIGTERM
into a normal exit that removes staging and lock; a run killed outright (SIGKILL, power loss) leaves both, and
the next run removes them. Where flock is unavailable (not POSIX) liveness falls back to the pid.

Writes are checked: a file is fsynced before it is renamed into place, so an error a filesystem reports late
(NFS, quotas) fails the run instead of leaving an empty output; ENOSPC and the like reach the CLI, which prints
one line and exits 1.
"""
from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, Iterable, Iterator, List, Optional, Union

from ascsw.errors import AscswError

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None  # type: ignore[assignment]

PathLike = Union[Path, str]
UNLOCKED_STALE_AFTER_S = 24 * 3600.0
_HELD: Dict[str, int] = {}  # staging path -> the fd of its held lock (this process's own writers)


def cache_root() -> Path:
    """Where generated data, default exports and engine caches live (``$ASCSW_CACHE``, else ~/.cache/ascsw)."""
    return Path(os.environ.get("ASCSW_CACHE", Path.home() / ".cache" / "ascsw"))


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _pid_alive(pid: int) -> bool:
    """Only where flock is unavailable: a pid says nothing about a process in another PID namespace."""
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _lock_path(staged: Path) -> Path:
    return staged.with_name(staged.name[: -len(".tmp")] + ".lock")


def _take_lock(path: Path, create: bool) -> Optional[int]:
    """An fd holding an exclusive flock on ``path``, or None when another process holds it (or it is gone)."""
    flags = os.O_RDWR | (os.O_CREAT if create else 0) | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(str(path), flags, 0o600)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        os.close(fd)
        return None
    return fd


def _remove(p: Path) -> None:
    if p.is_dir() and not p.is_symlink():
        shutil.rmtree(p, ignore_errors=True)
    else:
        try:
            p.unlink()
        except FileNotFoundError:
            pass


def _hold(staged: Path) -> None:
    """Take the lock that says ``staged`` is being written (before anything is written into it)."""
    if fcntl is None:
        return
    fd = _take_lock(_lock_path(staged), create=True)
    if fd is None:  # cannot happen for a fresh unique name, unless the filesystem refuses locks
        raise AscswError(f"cannot lock {_lock_path(staged)}; the filesystem may not support locks")
    _HELD[str(staged)] = fd


def _release(staged: Path) -> None:
    """After ``staged`` was renamed into place or removed: drop its lock file, then the lock."""
    fd = _HELD.pop(str(staged), None)
    if fd is not None:
        try:
            _lock_path(staged).unlink()
        except FileNotFoundError:
            pass
        os.close(fd)


def remove_stale_staging(dest: Path) -> List[Path]:
    """Remove staging siblings of ``dest`` whose writer is gone (its lock can be taken); returns what was
    removed. Live writers, in this PID namespace or any other, are left alone."""
    parent = dest.parent if str(dest.parent) else Path(".")
    if not parent.is_dir():
        return []
    pattern = re.compile(re.escape(f".{dest.name}.") + r"(\d+)\.([^.]+)\.(tmp|lock)$")
    entries = {}
    for p in parent.iterdir():
        m = pattern.match(p.name)
        if m:
            entries.setdefault((m.group(1), m.group(2)), {})[m.group(3)] = p
    removed = []
    for (pid, _), found in sorted(entries.items()):
        staged, lock = found.get("tmp"), found.get("lock")
        if str(staged) in _HELD:
            continue  # this process is writing it
        if fcntl is None:
            stale = not _pid_alive(int(pid))
        elif lock is not None:
            fd = _take_lock(lock, create=False)
            stale = fd is not None
            if stale:
                if staged is not None:
                    _remove(staged)
                    removed.append(staged)
                _remove(lock)  # removed while locked: nobody else can take it and believe the writer alive
                os.close(fd)
            continue
        else:
            try:
                age = time.time() - staged.lstat().st_mtime
            except FileNotFoundError:
                continue
            stale = age > UNLOCKED_STALE_AFTER_S
        if stale and staged is not None:
            _remove(staged)
            removed.append(staged)
    return removed


def _inside(a: Path, b: Path) -> bool:
    """Whether a is b or lies inside it."""
    try:
        a.relative_to(b)
        return True
    except ValueError:
        return False


def check_not_input(dest: Path, inputs: Iterable[Optional[PathLike]], option: str = "-o") -> None:
    """Refuse an output that is, contains or lies inside an input: with --force it would delete that input.
    Paths are compared with their symlinks resolved (an output under a linked parent folder is where the link
    points); the output's own last component is kept as given, since replacing a link replaces the link."""
    d = Path(os.path.realpath(Path(dest).parent)) / Path(dest).name
    for src in inputs:
        if src is None:
            continue
        s = Path(os.path.realpath(src))
        if _inside(d, s) or _inside(s, d) or (d.exists() and s.exists() and d.resolve() == s.resolve()):
            raise AscswError(f"{option} {dest} is, holds or lies inside the input {src}; writing there would "
                             "destroy it, even with --force: choose another output path")


# what staging adds around an output's name at most: ".NAME.PID.RANDOM8.lock" (a pid has at most 7 digits)
STAGING_NAME_EXTRA = 23


def _check_target(dest: Path, force: bool, option: str, inputs: Iterable[Optional[PathLike]] = ()) -> None:
    if dest.name in ("", ".", ".."):  # "." and ".." would be staged as their own parent's child, then replaced
        raise AscswError(f"the output {dest} names a folder by its relation, not by a name; give the output's own "
                         "name (e.g. out/run1)")
    if len(os.fsencode(dest.name)) + STAGING_NAME_EXTRA > 255:  # NAME_MAX of the usual file systems
        raise AscswError(f"the output's name {dest.name[:40]}... is {len(os.fsencode(dest.name))} bytes; "
                         f"at most {255 - STAGING_NAME_EXTRA} can be staged beside it: choose a shorter name")
    check_not_input(dest, inputs)
    if dest.is_symlink() and not dest.exists() and not force:  # exists() follows the link; the rename would not
        raise AscswError(f"{dest} already exists (a link to the missing {os.readlink(dest)}); pass {option} to "
                         "replace the link")
    if dest.exists() and not force:
        raise AscswError(f"{dest} already exists; pass {option} to replace it")
    parent = dest.parent if str(dest.parent) else Path(".")
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        blocking = next((p for p in [parent, *parent.parents] if p.exists() and not p.is_dir()), None)
        if blocking is not None:  # mkdir says only "File exists"
            raise AscswError(f"cannot create the output folder {parent}: {blocking} is a file, not a folder; "
                             "choose another output path") from None
        raise AscswError(f"cannot create the output folder {parent}: {exc.strerror}") from None
    if not os.access(parent, os.W_OK):
        why = "a read-only file system" if _read_only(parent) else "permission denied"
        raise AscswError(f"cannot write into {parent}: {why}; choose another output path")


def _read_only(folder: Path) -> bool:
    """Whether ``folder`` lies on a file system mounted read-only (os.access says only "no" for both)."""
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except (OSError, AttributeError):  # AttributeError: no statvfs (not POSIX)
        return False


@contextlib.contextmanager
def _naming(dest: Path) -> Iterator[None]:
    """A write error without a file name (write() on a full disk sets none) named by the output being written,
    so that the one-line message says where: "cannot write OUT: No space left on device"."""
    try:
        yield
    except OSError as exc:
        if exc.filename is None:
            exc.filename = str(dest)
        raise


def check_writable(dest: PathLike, force: bool = False, option: str = "--force",
                   inputs: Iterable[Optional[PathLike]] = ()) -> None:
    """Validate an output path before any work starts (exists without force, an input, unwritable parent)."""
    _check_target(Path(dest), force, option, inputs)


def staging_dir(dest: Path) -> Path:
    """A fresh staging folder beside ``dest``, locked as this run's, after removing the stale ones of dead runs.
    Give it back with :func:`release_staging` (or use :func:`staging`)."""
    remove_stale_staging(dest)
    parent = dest.parent if str(dest.parent) else Path(".")
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.{os.getpid()}.", suffix=".tmp", dir=parent))
    _hold(tmp)
    os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp makes 0700; outputs get the usual permissions
    return tmp


def release_staging(tmp: Path) -> None:
    """Remove a staging folder (whatever is left in it) and its lock."""
    shutil.rmtree(tmp, ignore_errors=True)
    _release(tmp)


@contextlib.contextmanager
def staging(dest: PathLike) -> Iterator[Path]:
    """A staging folder beside ``dest`` for the block; removed with its lock afterwards, whatever happens (what
    the caller renamed out of it is kept)."""
    tmp = staging_dir(Path(dest))
    try:
        with _naming(Path(dest)):
            yield tmp
    finally:
        release_staging(tmp)


def _appeared(dest: Path, option: str) -> AscswError:
    return AscswError(f"{dest} appeared while this run was writing it (another run wrote it meanwhile); this run's "
                      f"output was not kept and {dest} was left as it is; pass {option} to replace it")


def replace_with(staged: Path, dest: Path, force: bool = True, option: str = "--force") -> None:
    """Put a staged output in place of ``dest`` (file or folder), the old one removed only after the rename.
    Without ``force`` nothing is replaced, even what appeared since the run started: the rename itself refuses."""
    if not force:
        if dest.exists() or dest.is_symlink():
            raise _appeared(dest, option)
        try:
            if staged.is_dir():
                os.rename(staged, dest)  # fails on a non-empty folder or a file that appeared meanwhile
            else:
                os.link(staged, dest)  # fails if anything appeared meanwhile; rename would replace it
                staged.unlink()
        except FileExistsError:
            raise _appeared(dest, option) from None
        except OSError as exc:
            if exc.errno in (errno.ENOTEMPTY, errno.EEXIST, errno.ENOTDIR, errno.EISDIR):
                raise _appeared(dest, option) from None
            if exc.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOSYS) or staged.is_dir():
                raise
            os.replace(staged, dest)  # a filesystem without hard links: the check above is all there is
        return
    if dest.exists() or dest.is_symlink():
        old = dest.with_name(f".{dest.name}.{os.getpid()}.old.tmp")
        if old.exists():
            shutil.rmtree(old, ignore_errors=True)
        os.replace(dest, old)
        os.replace(staged, dest)
        shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink(missing_ok=True)
    else:
        os.replace(staged, dest)


def fsync_file(path: PathLike) -> None:
    """Flush a written file to the device: errors a filesystem reports late (NFS, quotas) are raised here."""
    fd = os.open(str(path), os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_dir(dest: PathLike, force: bool = False, option: str = "--force",
               inputs: Iterable[Optional[PathLike]] = ()) -> Iterator[Path]:
    """Yield a staging folder beside ``dest``; on success it replaces ``dest``, on failure it vanishes."""
    dest = Path(dest)
    _check_target(dest, force, option, inputs)
    tmp = staging_dir(dest)
    try:
        with _naming(dest):
            yield tmp
            replace_with(tmp, dest, force, option)
    finally:
        release_staging(tmp)  # after a successful rename there is nothing left to remove but the lock


@contextlib.contextmanager
def atomic_file(dest: PathLike, force: bool = False, option: str = "--force",
                inputs: Iterable[Optional[PathLike]] = ()) -> Iterator[Path]:
    """Yield a temporary file path beside ``dest``; it is synced and renamed onto ``dest`` only if the block
    succeeds."""
    dest = Path(dest)
    _check_target(dest, force, option, inputs)
    remove_stale_staging(dest)
    fd, name = tempfile.mkstemp(prefix=f".{dest.name}.{os.getpid()}.", suffix=".tmp", dir=dest.parent)
    os.close(fd)
    tmp = Path(name)
    _hold(tmp)
    try:
        with _naming(dest):
            yield tmp
            fsync_file(tmp)
            os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; outputs get the usual permissions
            replace_with(tmp, dest, force, option)
    finally:
        if tmp.exists():
            tmp.unlink()
        _release(tmp)


def dated_stem(folder: PathLike, name: str) -> Path:
    """FOLDER/NAME-DATE: where a command's reports go when no -o names them."""
    import datetime

    return Path(folder) / f"{name}-{datetime.datetime.now().strftime('%Y%m%d-%H%M%S')}"


def save_figure(fig: Any, dest: PathLike, dpi: int, force: bool = False) -> str:
    """A matplotlib figure written the way :func:`atomic_file` writes (a run stopped mid-write leaves the old
    picture, not half a new one), in the format ``dest``'s suffix names. Check ``dest`` with :func:`check_writable`
    before the work that makes the figure; without ``force`` a picture that appeared since (a run beside this one)
    is still not replaced."""
    with atomic_file(dest, force=force) as tmp:
        fig.savefig(tmp, format=Path(dest).suffix.lstrip(".").lower() or "png", dpi=dpi)
    return str(dest)


class OutputLock:
    """An exclusive lock on an output folder that runs add to over time (a corpus's -o), held while writing."""

    def __init__(self, fd: Optional[int], path: Path):
        self.fd, self.path = fd, path

    def release(self) -> None:
        if self.fd is not None:
            try:
                self.path.unlink()
            except FileNotFoundError:
                pass
            os.close(self.fd)
            self.fd = None

    def __enter__(self) -> "OutputLock":
        return self

    def __exit__(self, *exc) -> None:
        self.release()


def hold_output_lock(folder: PathLike, option: str = "-o") -> OutputLock:
    """Lock ``folder`` (made if missing) for this run; a second run refuses instead of interleaving its writes."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / ".ascsw-run.lock"
    if fcntl is None:
        return OutputLock(None, path)
    fd = _take_lock(path, create=True)
    if fd is None:
        raise AscswError(f"another run is writing {folder} (it holds {path}); wait for it to finish or choose "
                         f"another {option}")
    return OutputLock(fd, path)


def sha256_file(path: PathLike, chunk: int = 1 << 20) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(chunk), b""):
            h.update(block)
    return h.hexdigest()


WRITE_ERRNOS = {errno.ENOSPC: "free some space or write elsewhere", errno.EDQUOT: "raise the quota or write elsewhere",
                errno.EFBIG: "the file is larger than the filesystem allows; write elsewhere",
                errno.EROFS: "the file system is read-only; write elsewhere",
                errno.EIO: "the device reported an I/O error; check it or write elsewhere",
                errno.EACCES: "permission denied; write elsewhere"}


_STAGING_NAME = re.compile(r"^\..+\.\d+\..+\.tmp$")  # staging_dir's names: .NAME.PID.RANDOM.tmp


def vanished_staging(exc: BaseException) -> Optional[Path]:
    """The staging folder a failed write was inside, when that folder is gone (removed from under the run by
    someone else: ``rm -rf`` of the output's parent, a cleaner), else None."""
    if not isinstance(exc, OSError) or exc.errno not in (errno.ENOENT, errno.ESTALE) or not exc.filename:
        return None
    parts = Path(os.fsdecode(exc.filename)).parts
    for i, part in enumerate(parts):
        if _STAGING_NAME.match(part):
            folder = Path(*parts[:i + 1])
            return None if folder.exists() else folder
    return None


def is_write_failure(exc: BaseException) -> bool:
    """An OSError of the storage (full disk, quota, read-only, I/O error, the output's staging folder removed
    from under the run): the run's problem, not a bug."""
    return isinstance(exc, OSError) and (exc.errno in WRITE_ERRNOS or vanished_staging(exc) is not None)


def write_failure_message(exc: OSError) -> str:
    """One line: what failed, why, that nothing partial was left, what to do."""
    gone = vanished_staging(exc)
    if gone is not None:
        return (f"the output's staging folder {gone} disappeared while the run wrote into it (removed by another "
                "program or user?); nothing was kept and finished outputs are as they were; run it again")
    what = f"cannot write {exc.filename}" if exc.filename else "a write failed"
    return (f"{what}: {exc.strerror or os.strerror(exc.errno)}; the run stopped and its staged output was removed "
            f"(finished outputs are as they were); {WRITE_ERRNOS[exc.errno]}")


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


def quiet_worker() -> None:
    """Initializer of worker processes (process pools): SIGINT and SIGTERM end a worker silently, as the kernel's
    default does, instead of raising in it (each worker used to print a KeyboardInterrupt or Terminated
    traceback). The parent, which got the same signal, reports once and removes the staging folders."""
    import signal

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, signal.SIG_DFL)


def is_tty(stream=None) -> bool:
    stream = stream or sys.stderr
    return bool(getattr(stream, "isatty", lambda: False)())
