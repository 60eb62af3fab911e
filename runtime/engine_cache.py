"""The TensorRT engine cache, trusted only for what this runtime built itself.

A cached engine is code the GPU runs instead of the checked ONNX model, outside the bundle's hashes, at a path
anyone can compute from public inputs. So each file TensorRT leaves in the cache folder is recorded right after
the session that built it was made: its sha256, size and an HMAC-SHA256 under a per-user secret key
(``$ASCSW_CACHE/trt/.key``, made on first use, 0600) over the sha256 of the ONNX bytes the engine was built
from, the file's name and its sha256. Before the next session is made, every file is checked against the record:
a file that is not recorded, differs from its record, was recorded for other model bytes or under another key,
is a link, or is writable by others is removed (TensorRT then rebuilds it). The folders (``trt/`` and the
per-model one) must belong to this user and be writable by nobody else: loose permissions are tightened and the
folder's contents discarded; a folder owned by another user is refused, since it cannot be made safe from here.

Engines TensorRT builds later than the session (dynamic shapes, built at the first inference) are not recorded,
so they are rebuilt at the next start: slower, never unsafe. A writer with this user's rights could swap a file
between the check and TensorRT's read; that attacker could as well replace ascsw itself, so it is out of scope.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import os
import stat
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from ascsw.errors import AscswError

RECORD = "ascsw-engines.json"
KEY_FILE = ".key"
RECORD_FORMAT = 1


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _loose(st: os.stat_result) -> bool:
    return bool(st.st_mode & (stat.S_IWGRP | stat.S_IWOTH))


def _owned(st: os.stat_result) -> bool:
    return not hasattr(os, "geteuid") or st.st_uid == os.geteuid()


class EngineCache:
    """One model's engine folder. :meth:`prepare` before the session is made, :meth:`record` after."""

    def __init__(self, folder: Path, model_sha256: str, key_dir: Optional[Path] = None):
        from ascsw.fsutil import cache_root

        self.folder = Path(folder)
        self.model_sha256 = model_sha256
        self.key_dir = Path(key_dir) if key_dir is not None else cache_root() / "trt"
        self.kept: List[str] = []
        self.removed: List[Tuple[str, str]] = []  # (file, why)

    # ---- the folders and the key --------------------------------------------------------------------------
    def _own_folder(self, folder: Path) -> bool:
        """Make ``folder`` (0700) or check it; True when its contents must be discarded (it was open to others)."""
        folder.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(folder)
        if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
            raise AscswError(f"the engine cache {folder} is a link or not a folder; remove it (it is rebuilt)")
        if not _owned(st):
            raise AscswError(f"the engine cache {folder} is owned by uid {st.st_uid}, not by this user "
                             f"(uid {os.geteuid()}): its engines cannot be trusted; remove it, or point ASCSW_CACHE "
                             "to a folder of your own")
        if _loose(st):
            os.chmod(folder, 0o700)
            return True
        return False

    def _key(self) -> bytes:
        self._own_folder(self.key_dir)
        path = self.key_dir / KEY_FILE
        try:
            st = os.lstat(path)
            if stat.S_ISREG(st.st_mode) and _owned(st) and not st.st_mode & 0o077 and st.st_size == 32:
                return path.read_bytes()
            path.unlink()  # not a key this user alone can read: a new one (every record it signed is void)
        except FileNotFoundError:
            pass
        key = os.urandom(32)
        fd = os.open(str(path), os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0), 0o600)
        with os.fdopen(fd, "wb") as f:
            f.write(key)
        return key

    def _mac(self, key: bytes, name: str, digest: str) -> str:
        msg = "\n".join(("ascsw-trt-engine", self.model_sha256, name, digest)).encode()
        return hmac.new(key, msg, hashlib.sha256).hexdigest()

    def _read_record(self) -> Dict[str, Any]:
        path = self.folder / RECORD
        try:
            st = os.lstat(path)
        except FileNotFoundError:
            return {}
        if not stat.S_ISREG(st.st_mode) or not _owned(st) or _loose(st) or st.st_size > 1 << 20:
            return {}
        try:
            data = json.loads(path.read_text())
        except (ValueError, OSError, UnicodeDecodeError):
            return {}
        ok = isinstance(data, dict) and data.get("format") == RECORD_FORMAT and isinstance(data.get("files"), dict)
        return data["files"] if ok else {}

    # ---- before and after the build ----------------------------------------------------------------------
    def prepare(self) -> Path:
        """Check the folder and every file in it; remove what this runtime cannot vouch for. Returns the folder."""
        key = self._key()
        discard_all = self._own_folder(self.folder)
        record = {} if discard_all else self._read_record()
        for entry in sorted(os.listdir(self.folder)):
            path = self.folder / entry
            if entry == RECORD:
                continue
            why = self._distrust(path, entry, record.get(entry), key) if not discard_all else \
                "the folder was writable by others"
            if why is None:
                self.kept.append(entry)
            else:
                self._remove(path)
                self.removed.append((entry, why))
        if self.removed:
            self._write_record(key, self.kept)
        return self.folder

    def _distrust(self, path: Path, name: str, entry: Any, key: bytes):
        """Why a cache file cannot be loaded, or None when its record vouches for it."""
        st = os.lstat(path)
        if not stat.S_ISREG(st.st_mode):
            return "not a regular file (a link, a folder or a device)"
        if not _owned(st):
            return f"owned by uid {st.st_uid}"
        if _loose(st):
            return "writable by others"
        if not isinstance(entry, dict):
            return "not built by this runtime (no record)"
        if entry.get("size") != st.st_size:
            return "its size differs from the record"
        digest = _sha256_file(path)
        expected = self._mac(key, name, digest)
        if not isinstance(entry.get("hmac"), str) or not hmac.compare_digest(entry["hmac"], expected):
            return "its keyed digest does not match the record (changed, or recorded for other model bytes)"
        return None

    @staticmethod
    def _remove(path: Path) -> None:
        import shutil

        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path, ignore_errors=True)
        else:
            path.unlink()

    def record(self) -> None:
        """Record every file now in the folder (what the session just built, and what prepare() kept)."""
        key = self._key()
        names = []
        for entry in sorted(os.listdir(self.folder)):
            path = self.folder / entry
            if entry == RECORD or entry.startswith(f".{RECORD}."):
                continue
            st = os.lstat(path)
            if stat.S_ISREG(st.st_mode) and _owned(st):
                if _loose(st):
                    os.chmod(path, 0o600)
                names.append(entry)
        self._write_record(key, names)

    def _write_record(self, key: bytes, names: List[str]) -> None:
        files = {}
        for name in names:
            path = self.folder / name
            digest = _sha256_file(path)
            files[name] = {"size": os.lstat(path).st_size, "sha256": digest, "hmac": self._mac(key, name, digest)}
        tmp = self.folder / f".{RECORD}.{os.getpid()}.tmp"
        fd = os.open(str(tmp), os.O_WRONLY | os.O_CREAT | os.O_TRUNC | getattr(os, "O_NOFOLLOW", 0), 0o600)
        with os.fdopen(fd, "w") as f:
            json.dump({"format": RECORD_FORMAT, "model_sha256": self.model_sha256, "files": files}, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.folder / RECORD)
