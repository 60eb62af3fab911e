"""A bundle on disk: its manifest read through the contract, its files confined, hashed and read once.

What the runtime trusts is exactly what the manifest lists: every file is read into memory once, its size and
sha256 checked on those bytes, and those same bytes are what gets loaded (no second open that a swapped file
could slip into). Names must stay inside the bundle: absolute names, `..` and symlinks are refused. Pin a
bundle with ``expect_sha256`` (the manifest's own sha256, which a robot's config or a CI job keeps), and a
rewritten manifest is caught too. The TensorRT engine cache is not part of the bundle: it lives in the user's
cache folder (ascsw.runtime.segmenter), outside the trusted set.
"""
from __future__ import annotations

import hashlib
import os
import posixpath
import re
import stat
from pathlib import Path
from typing import Dict, List, Optional, Union

from ascsw.errors import AscswError
from ascsw.runtime.contract import ArtifactEntry, BundleFormatError, Manifest, safe_name
from ascsw.runtime.documents import MAX_MANIFEST_BYTES, load_json

MANIFEST = "manifest.json"


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


class Bundle:
    """A folder made by ascsw-export. ``manifest`` is the validated :class:`Manifest`."""

    def __init__(self, path: Union[Path, str], expect_sha256: Optional[str] = None):
        if expect_sha256 is not None and not re.fullmatch(r"[0-9a-f]{64}", expect_sha256.strip().lower()):
            # a mistyped pin would be reported as a rewritten bundle
            raise AscswError(f"the expected manifest sha256 (--expect-sha256) {expect_sha256!r} is not 64 hex "
                             f"digits; get it with `sha256sum {Path(path) / MANIFEST}`")
        self.path = Path(path)
        if not self.path.is_dir():
            raise AscswError(f"bundle {self.path} is not a folder; make one with `ascsw-export -o {self.path}`")
        self.root = self.path.resolve()
        if not (self.path / MANIFEST).exists() and not (self.path / MANIFEST).is_symlink():
            raise AscswError(f"{self.path} has no {MANIFEST}: not a bundle, or an incomplete copy")
        raw = self._read_confined(MANIFEST, MAX_MANIFEST_BYTES)
        self.manifest_sha256 = sha256_bytes(raw)
        if expect_sha256 is not None and self.manifest_sha256 != expect_sha256.strip().lower():
            raise AscswError(f"{self.path}/{MANIFEST} has sha256 {self.manifest_sha256}, not the expected "
                             f"{expect_sha256}: the bundle was rewritten or is another one; refusing it")
        data = load_json(raw, f"{self.path}/{MANIFEST}", MAX_MANIFEST_BYTES, "the bundle is damaged")
        self.manifest: Manifest = Manifest.from_dict(data, f"{self.path}/{MANIFEST}")

    @property
    def artifacts(self):
        return self.manifest.artifacts

    @property
    def files(self):
        return self.manifest.files

    def _read_confined(self, name: str, max_bytes: Optional[int] = None) -> bytes:
        """Bytes of a bundle file, refusing names and links that lead outside the bundle; at most ``max_bytes``
        + 1 of them are read (a file larger than its manifest entry says is never read whole)."""
        safe_name(name, str(self.path))
        probe = self.root
        for part in Path(name).parts:
            probe = probe / part
            if probe.is_symlink():
                raise AscswError(f"{self.path}: {name} is (or lies under) a symbolic link; a bundle must hold its "
                                 "files itself (copy the bundle with its files, not links)")
        if not probe.exists():
            raise AscswError(f"{self.path}: incomplete bundle, {name} is missing; copy the whole bundle again")
        # O_NONBLOCK: opening a FIFO planted under a listed name must not wait for a writer (it is refused
        # below as not a regular file); for regular files the flag changes nothing
        flags = os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_BINARY", 0) | getattr(os, "O_NONBLOCK", 0)
        try:
            fd = os.open(str(probe), flags)
        except OSError as exc:
            raise AscswError(f"{self.path}: cannot read {name}: {exc.strerror}") from None
        try:
            st = os.fstat(fd)
            if not stat.S_ISREG(st.st_mode):
                raise AscswError(f"{self.path}: {name} is not a regular file")
            if name == MANIFEST and max_bytes is not None and st.st_size > max_bytes:
                raise AscswError(f"{self.path}/{name} is {st.st_size} bytes, larger than the {max_bytes} a manifest "
                                 "may be; the bundle is damaged")
            chunks, left = [], (max_bytes + 1) if max_bytes is not None else None
            while left is None or left > 0:
                block = os.read(fd, 1 << 22 if left is None else min(1 << 22, left))
                if not block:
                    break
                chunks.append(block)
                left = None if left is None else left - len(block)
        finally:
            os.close(fd)
        return b"".join(chunks)

    def read(self, name: str) -> bytes:
        """A listed file's bytes, after checking that those very bytes have the manifest's size and sha256."""
        entry = self.files.get(name)
        if entry is None:
            raise AscswError(f"{self.path}: {name} is not listed in {MANIFEST}; refusing an unlisted file")
        data = self._read_confined(name, entry.size)
        if len(data) != entry.size or sha256_bytes(data) != entry.sha256:
            raise AscswError(f"{self.path}: {name} does not match its sha256 in {MANIFEST}: the file was changed "
                             "or damaged; re-export or copy the bundle again")
        return data

    def read_artifact(self, artifact: ArtifactEntry):
        """(model bytes, {external-data location: bytes}), every one of them checked. A location is the file's
        name relative to the model's folder; the file must lie in that folder or below it (onnxruntime and
        OpenVINO load nothing else, and a ``../`` name would be joined to a private folder by the session)."""
        external = {}
        folder = posixpath.dirname(artifact.file)
        for name in artifact.external_data:
            rel = posixpath.relpath(name, folder or ".")
            if rel == ".." or rel.startswith("../"):
                raise AscswError(f"{self.path}: {artifact.file} lists external data {name}, outside its own folder "
                                 f"{folder or '.'}/; keep a model's weight files beside it (re-export the bundle)")
            external[rel] = self.read(name)
        return self.read(artifact.file), external

    def snapshot(self) -> Dict[str, bytes]:
        """Every file of the bundle, checked, manifest included: what a remote worker needs to rebuild it (and
        re-check it against ``manifest_sha256``)."""
        files = {name: self.read(name) for name in self.files}
        files[MANIFEST] = self._read_confined(MANIFEST)
        if sha256_bytes(files[MANIFEST]) != self.manifest_sha256:
            raise AscswError(f"{self.path}/{MANIFEST} changed while the bundle was being read; try again")
        return files

    def check_all(self) -> List[str]:
        """Problems with any listed file (missing, link, size or hash), as messages; empty when all is well."""
        problems = []
        for name in self.files:
            try:
                self.read(name)
            except AscswError as exc:
                problems.append(str(exc))
        return problems

    def artifact(self, fmt: str = "onnx", precision: Optional[str] = None) -> ArtifactEntry:
        try:
            return self.manifest.artifact(fmt, precision)
        except AscswError as exc:
            raise AscswError(f"{self.path}: {exc}") from None

    def precisions(self, fmt: str = "onnx") -> List[str]:
        return self.manifest.precisions(fmt)

    def reference(self) -> Dict[str, object]:
        """The stored PyTorch reference (frames, x, logits, gt), from checked bytes."""
        import io

        import numpy as np

        from ascsw.runtime.documents import check_npz
        from ascsw.runtime.limits import MAX_REFERENCE_BYTES

        data = self.read(self.manifest.reference)
        check_npz(data, f"{self.path}/{self.manifest.reference}", MAX_REFERENCE_BYTES, "re-export the bundle")
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                return {k: z[k] for k in ("frames", "x", "logits", "gt")}
        except (ValueError, KeyError, OSError) as exc:
            raise BundleFormatError(f"{self.path}: {self.manifest.reference} is not a parity reference ({exc})") from None
