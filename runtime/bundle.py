"""Reading a bundle: manifest, hash checks, artifact choice. No torch, no onnx package."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Dict, List, Optional

from ascsw.errors import AscswError
from ascsw.fsutil import sha256_file

MANIFEST = "manifest.json"


class Bundle:
    """A directory made by ascsw-export: artifacts + manifest.json listing every file's sha256 and size."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        mf = self.path / MANIFEST
        if not self.path.is_dir():
            raise AscswError(f"bundle {self.path} is not a folder; make one with `ascsw-export -o {self.path}`")
        if not mf.is_file():
            raise AscswError(f"{self.path} has no {MANIFEST}: not a bundle, or an incomplete copy")
        try:
            self.manifest: Dict[str, Any] = json.loads(mf.read_text())
        except ValueError as exc:
            raise AscswError(f"{mf} is not valid JSON ({exc}); the bundle is damaged") from None
        self.files: Dict[str, Dict[str, Any]] = self.manifest.get("files", {})
        self.artifacts: List[Dict[str, Any]] = self.manifest.get("artifacts", [])

    def check_file(self, name: str) -> Path:
        """Path of a listed file after checking its size and sha256 against the manifest."""
        entry = self.files.get(name)
        if entry is None:
            raise AscswError(f"{self.path}: {name} is not listed in {MANIFEST}; refusing an unlisted file")
        path = self.path / name
        if not path.is_file():
            raise AscswError(f"{self.path}: incomplete bundle, {name} is missing; copy the whole bundle again")
        if path.stat().st_size != entry["size"] or sha256_file(path) != entry["sha256"]:
            raise AscswError(f"{self.path}: {name} does not match its sha256 in {MANIFEST}: the file was changed "
                             "or damaged; re-export or copy the bundle again")
        return path

    def check_all(self) -> List[str]:
        """Problems with any listed file (missing, size or hash), as messages; empty when all is well."""
        problems = []
        for name in self.files:
            try:
                self.check_file(name)
            except AscswError as exc:
                problems.append(str(exc))
        return problems

    def artifact(self, fmt: str = "onnx", precision: Optional[str] = None) -> Dict[str, Any]:
        for a in self.artifacts:
            if a["format"] == fmt and (precision is None or a["precision"] == precision):
                return a
        have = ", ".join(f"{a['format']}/{a['precision']}" for a in self.artifacts)
        raise AscswError(f"{self.path} has no {fmt} artifact in {precision or 'any precision'}; it has: {have}")

    def precisions(self, fmt: str = "onnx") -> List[str]:
        return [a["precision"] for a in self.artifacts if a["format"] == fmt]
